"""Distributed training with ``torch.distributed``: one process per rank, launched by torchrun.

The ranks share each step's batch (the single-process run's batch, in its order): rank r
plans its contiguous part of it (``Ranks.part``), DDP all-reduces the gradient, and the
scale of the backward pass (``train_step``) makes the all-reduced gradient that of the whole
batch, so every rank takes the single-process run's update. Rank 0 alone reads and writes
the run folder (checkpoints, metrics.jsonl, config.json, best.pt) and validates; the others
receive what it read (config, checkpoint) by broadcast, so only rank 0 needs the folder.

Every point where the ranks meet carries errors: a rank that fails (a scene it cannot plan,
a checkpoint rank 0 cannot write) tells the others, which raise too, instead of waiting in a
collective; a rank that dies is caught by torchrun or, at the latest, by the process group's
timeout. ``SOLO`` is the one-process ranks: it does no communication.
"""

from __future__ import annotations

import datetime
import inspect
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np
import torch

from offroad_data.errors import OffroadDataError
from offroad_irl.errors import DivergedError, OffroadIrlError, PlanningError

T = TypeVar("T")
ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")  # set by torchrun
TIMEOUT_S = 1800.0  # how long a rank waits for the others at any meeting point
# errors re-raised under their own type on the ranks that did not fail (others: the root)
_ERRORS = {cls.__name__: cls for cls in (OffroadIrlError, PlanningError, DivergedError,
                                        OffroadDataError)}


class Ranks:
    """The processes that train one run: this one's ``rank`` of ``size``, its ``device``."""

    def __init__(self, rank: int = 0, size: int = 1, device: torch.device | None = None
                 ) -> None:
        self.rank, self.size = rank, size
        self.device = device or torch.device("cpu")

    @property
    def main(self) -> bool:
        """Rank 0: the one that reads and writes the run folder."""
        return self.rank == 0

    def part(self, pick: Sequence[int]) -> list[int]:
        """This rank's part of a step's batch: contiguous, the first ``len % size`` ranks one
        scene more than the others (none when the batch has fewer scenes than ranks)."""
        return [int(k) for k in np.array_split(np.asarray(pick, dtype=np.int64),
                                               self.size)[self.rank]]

    def seed(self, base: int) -> int:
        """A seed of this rank's own: ``base`` on rank 0 (the single-process run's)."""
        if self.rank == 0:
            return base
        return int(np.random.SeedSequence([base % 2**64, self.rank]).generate_state(1)[0])

    def wrap(self, net: torch.nn.Module) -> torch.nn.Module:
        """``net`` under DistributedDataParallel (it broadcasts rank 0's weights); as it is
        in one process. The statistics buffers are the same on every rank: not broadcast."""
        if self.size == 1:
            return net
        from torch.nn.parallel import DistributedDataParallel

        ids = [self.device.index] if self.device.type == "cuda" else None
        # torch 2.13 renamed the option (and warns on the old name); torch 2.1 knows only it
        name = ("forward_sync_buffers" if "forward_sync_buffers" in
                inspect.signature(DistributedDataParallel).parameters else "broadcast_buffers")
        return DistributedDataParallel(net, device_ids=ids, **{name: False})

    def together(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` on every rank; if it raises on any, it raises on all (the failed rank
        its own error, the others one naming that rank) instead of leaving them waiting."""
        if self.size == 1:
            return fn(*args)
        import torch.distributed as dist

        err: BaseException | None = None
        result: Any = None
        try:
            result = fn(*args)
        except Exception as e:  # handed to every rank, then re-raised
            err = e
        told: list[Any] = [None] * self.size
        dist.all_gather_object(told, None if err is None else self._describe(err))
        if err is not None:
            raise err
        _raise_first(told)
        return result

    def on_main(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` on rank 0 and give its result (or its error) to every rank; the others
        wait here meanwhile."""
        if self.size == 1:
            return fn(*args)
        import torch.distributed as dist

        box: list[Any] = [None]
        err: BaseException | None = None
        if self.main:
            try:
                box = [("ok", fn(*args))]
            except Exception as e:  # handed to every rank, then re-raised
                err = e
                box = [("error", self._describe(e))]
        dist.broadcast_object_list(box, src=0, device=self._object_device())
        if err is not None:
            raise err
        status, value = box[0]
        if status == "error":
            _raise_first([value])
        return value

    def same(self, value: Any, what: str) -> None:
        """Check that every rank holds rank 0's ``value`` (``what`` names it in the error)."""
        if self.size == 1:
            return
        theirs = self.on_main(lambda: value)

        def check() -> None:
            if value != theirs:
                raise OffroadIrlError(f"{what} differ from rank 0's; every node must see the "
                                      "same datasets at the same path")
        self.together(check)

    def sum(self, values: dict[str, float]) -> dict[str, float]:
        """The values summed over the ranks (float64)."""
        if self.size == 1:
            return values
        import torch.distributed as dist

        keys = sorted(values)
        t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64,
                         device=self.device)
        dist.all_reduce(t)
        return dict(zip(keys, t.tolist(), strict=True))

    def barrier(self) -> None:
        """Wait until every rank is here."""
        if self.size > 1:
            import torch.distributed as dist

            dist.barrier()

    def _describe(self, err: BaseException) -> tuple[int, str, str]:
        return self.rank, type(err).__name__, str(err)

    def _object_device(self) -> torch.device | None:
        return self.device if self.device.type == "cuda" else None


SOLO = Ranks()


def _raise_first(told: list[Any]) -> None:
    for item in told:
        if item is not None:
            rank, kind, message = item
            raise _ERRORS.get(kind, OffroadIrlError)(
                f"rank {rank}: {message}" if kind in _ERRORS else
                f"rank {rank} failed: {kind}: {message}")


def environment() -> tuple[int, int, int]:
    """(rank, ranks size, local rank) from the variables torchrun sets; a clear error when
    they are missing (the command was not launched by torchrun)."""
    missing = [k for k in ENV if not os.environ.get(k)]
    if missing:
        raise OffroadIrlError(
            f"--distributed: {', '.join(missing)} not set; launch the command with torchrun, "
            "e.g. torchrun --standalone --nproc-per-node 2 -m cli.irl train --distributed "
            "DATA --out RUN (docs/irl.md, Distributed training)")
    try:
        rank, size, local = (int(os.environ[k]) for k in ENV[:3])
    except ValueError as err:
        raise OffroadIrlError(f"--distributed: RANK, WORLD_SIZE and LOCAL_RANK must be "
                              f"integers: {err}") from err
    if not (size >= 1 and 0 <= rank < size and local >= 0):
        raise OffroadIrlError(f"--distributed: RANK {rank} and LOCAL_RANK {local} of "
                              f"WORLD_SIZE {size} are inconsistent")
    return rank, size, local


def rank_device(device: str, local_rank: int) -> torch.device:
    """The device of a rank: cuda:LOCAL_RANK for cuda (and auto where there is one), else cpu."""
    from offroad_irl.trainconfig import resolve_device

    dev = resolve_device(device)
    if dev.type != "cuda":
        return dev
    if local_rank >= torch.cuda.device_count():
        raise OffroadIrlError(f"LOCAL_RANK {local_rank}: this node has "
                              f"{torch.cuda.device_count()} CUDA devices; start at most that "
                              "many processes per node (--nproc-per-node)")
    return torch.device("cuda", local_rank)


@contextmanager
def process_group(device: str = "auto", *, timeout_s: float = TIMEOUT_S) -> Iterator[Ranks]:
    """The process group of torchrun's environment (gloo on CPU, nccl on CUDA), destroyed on
    leaving; every collective (and the joining) gives up after ``timeout_s``."""
    import torch.distributed as dist

    rank, size, local = environment()
    dev = rank_device(device, local)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    try:
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo",
                                timeout=datetime.timedelta(seconds=timeout_s))
    except (RuntimeError, ValueError) as err:  # DistStoreError (a timeout) is a RuntimeError
        raise OffroadIrlError(f"rank {rank} of {size} could not join the others at "
                              f"{os.environ['MASTER_ADDR']}:{os.environ['MASTER_PORT']} within "
                              f"{timeout_s:g} s: {err}") from err
    try:
        yield Ranks(rank, size, dev)
    finally:
        dist.destroy_process_group()
