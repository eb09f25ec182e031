"""Deep MaxEnt IRL training: the loop (``train``), in one process or as one rank of a
torchrun job (``train_distributed``; the ranks' primitives are ``distributed``).

Batches are drawn in a seeded order (a permutation an epoch, ``_pick``), each step is
``maxentstep.train_step``, the validation Hausdorff distance picks ``best.pt``, metrics.jsonl gets
a line a step, and checkpoints (``checkpoints``) make a run resumable to the same steps,
batches and samples as an uninterrupted one. The config is ``trainconfig.TrainConfig``.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from collections.abc import Callable
from contextlib import ExitStack, closing, nullcontext
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from offroad_data.atomic import atomic_write, locked, staged
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice
from offroad_irl import __version__
from offroad_irl.checkpoints import (
    BEST,
    CHECKPOINT,
    CKPT_FORMAT,
    CKPT_VERSION,
    CONFIG,
    METRICS,
    build_net,
    check_compatible,
    load_checkpoint,
    save_checkpoint,
)
from offroad_irl.data import SceneSet, load_scenes
from offroad_irl.distributed import SOLO, TIMEOUT_S, Ranks, process_group
from offroad_irl.errors import DivergedError, OffroadIrlError, PlanningError
from offroad_irl.events import EventLog, remove_events
from offroad_irl.maxentstep import hausdorff_of, make_batch, planning_demos, train_step
from offroad_irl.shardreader import reading_ahead
from offroad_irl.trainconfig import TrainConfig, planning_lattice, resolve_device


def _order(seed: int, epoch: int, n: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch]).permutation(n)


def _pick(train_idx: list[int], cfg: TrainConfig, step: int) -> list[int]:
    """The scenes of step ``step`` (from 0): its slice of its epoch's permutation."""
    epoch, k = divmod(step, math.ceil(len(train_idx) / cfg.batch_size))
    order = _order(cfg.seed, epoch, len(train_idx))
    return [train_idx[i] for i in order[k * cfg.batch_size:(k + 1) * cfg.batch_size]]


def _validation(scenes: SceneSet, cfg: TrainConfig) -> SceneSet | None:
    """The first ``val_scenes`` scenes of the data's ``val`` split; None without one (then no
    validation figures are reported: training scenes are never reported as validation)."""
    if "val" not in scenes.split:
        return None
    val = scenes.select_split("val")
    return val.subset(range(min(cfg.val_scenes, len(val))))


def train(data: list[str | Path], out: str | Path, cfg: TrainConfig, *, device: str = "auto",
          resume: bool = False, overwrite: bool = False, progress: bool = True,
          ranks: Ranks = SOLO) -> dict[str, Any]:
    """Train a cost network on the datasets; writes checkpoint, metrics and config to ``out``.

    ``resume`` continues the run in ``out`` from its checkpoint (the same steps, batches and
    samples as an uninterrupted run); ``overwrite`` replaces a run there: the new run is
    trained in a folder beside it and swapped in when it is complete, so a run that fails
    leaves the old one as it was. ``out`` is locked while training runs. With ``ranks`` (one
    rank of a distributed run, ``offroad_irl.distributed``) rank 0 alone locks, reads and
    writes ``out``.
    """
    out = Path(out)
    with ExitStack() as stack:
        def claim() -> tuple[Path, bool]:  # the lock, and the folder an overwrite trains in
            stack.enter_context(locked(out))
            if overwrite and not resume and (out / CHECKPOINT).exists():
                (new,) = stack.enter_context(staged([out]))
                return new, False
            return out, overwrite

        into, wipe = ranks.on_main(claim)
        try:
            return _train(data, into, cfg, device=device, resume=resume, overwrite=wipe,
                          progress=progress, ranks=ranks)
        except (OffroadIrlError, OffroadDataError) as err:
            if into == out or str(into) not in str(err):
                raise
            # an overwrite trains in a folder beside ``out``: the user knows only ``out``
            raise type(err)(str(err).replace(str(into), str(out))) from err


def _training_scenes(data: list[str | Path], cfg: TrainConfig
                     ) -> tuple[SceneSet, list[int], Lattice, list[np.ndarray | None] | None,
                                list[str]]:
    """The scenes, the indices of those to train on, the planning lattice, the demonstrations
    on it (None: the stored ones) and the ids of training scenes left out (no path on it)."""
    scenes = load_scenes(data).with_label_channels(cfg.label_channels)
    train_idx = [k for k, s in enumerate(scenes.split) if s == "train"]
    if not train_idx:
        counts = {s: scenes.split.count(s) for s in sorted(set(scenes.split))}
        raise OffroadIrlError(f"{', '.join(map(str, data))}: no scenes in split 'train' "
                              f"({counts})")
    if cfg.train_scenes:
        if cfg.train_scenes > len(train_idx):
            raise OffroadIrlError(f"{', '.join(map(str, data))}: train_scenes = "
                                  f"{cfg.train_scenes}, but split 'train' holds "
                                  f"{len(train_idx)} scenes")
        order = np.random.default_rng([cfg.seed, 7]).permutation(len(train_idx))
        train_idx = sorted(train_idx[i] for i in order[:cfg.train_scenes])
    lattice = planning_lattice(cfg, scenes.lattice, scenes.resolution)
    demos, left_out = None, []
    if lattice.sweeps:  # the demonstrations on the planning lattice (planning_demos)
        demos = [None] * len(scenes)
        for k, p in zip(train_idx, planning_demos(scenes.subset(train_idx), lattice),
                        strict=True):
            demos[k] = p
        left_out = [scenes.ids[k] for k in train_idx if demos[k] is None]
        train_idx = [k for k in train_idx if demos[k] is not None]
        if not train_idx:
            raise OffroadIrlError(f"{', '.join(map(str, data))}: no training scene's "
                                  f"demonstration has a path on the {lattice.name} lattice")
    return scenes, train_idx, lattice, demos, left_out


def _open_run(out: Path, cfg: TrainConfig, scenes: SceneSet, data: list[str | Path],
              dev: torch.device, resume: bool, overwrite: bool, left_out: list[str],
              ranks: Ranks) -> tuple[dict[str, Any] | None, float]:
    """Check and prepare the run folder (rank 0's work): the checkpoint's model, optimizer
    and step to resume from (None for a new run), and the best validation figure so far."""
    state = None
    if resume:
        state = load_checkpoint(out)
        check_compatible(state, scenes, ", ".join(map(str, data)))
        saved = TrainConfig.from_dict(state["config"])
        if replace(saved, iterations=cfg.iterations) != cfg:
            raise OffroadIrlError(f"{out}: --resume with a config that differs from the run's "
                                  "(only --iterations may change); drop the options or start a "
                                  "new run")
        if state.get("optimizer") is None:
            raise OffroadIrlError(f"{out}: an exported cost function (no optimizer state); "
                                  "it plans and evaluates but does not resume training")
        state = {k: state[k] for k in ("model", "optimizer", "step")}
        _truncate_metrics(out / METRICS, int(state["step"]))
    elif (out / CHECKPOINT).exists() and not overwrite:
        raise OffroadIrlError(f"{out} already holds a run; pass --resume to continue it, "
                              "--overwrite to replace it, or choose another folder")
    elif overwrite:
        for name in (CHECKPOINT, BEST, METRICS, CONFIG):
            (out / name).unlink(missing_ok=True)
        remove_events(out)
    out.mkdir(parents=True, exist_ok=True)
    spread = {"ranks": ranks.size, "backend": "nccl" if dev.type == "cuda" else "gloo"}
    atomic_write(out / CONFIG, json.dumps({"train": cfg.to_dict(), "data": [str(d) for d in data],
                                           "device": str(dev), "tool": f"offroad-irl {__version__}",
                                           "left_out": left_out,
                                           **({"distributed": spread} if ranks.size > 1 else {})},
                                          indent=2) + "\n")
    best_hd = min((json.loads(ln).get("val_hd_cells", math.inf)  # a resumed run's best so far
                   for ln in (out / METRICS).read_text().splitlines() if ln.strip()),
                  default=math.inf) if (out / METRICS).exists() else math.inf
    return state, best_hd


def _train(data: list[str | Path], out: Path, cfg: TrainConfig, *, device: str, resume: bool,
           overwrite: bool, progress: bool, ranks: Ranks) -> dict[str, Any]:
    from tqdm import tqdm

    dev = resolve_device(device) if ranks.size == 1 else ranks.device
    scenes, train_idx, lattice, demos, left_out = ranks.together(_training_scenes, data, cfg)
    if left_out and ranks.main:
        print(f"train: {len(left_out)} training scenes have no path on the {lattice.name} "
              f"lattice and are left out (first: {left_out[0]})", file=sys.stderr)
    ranks.same(hashlib.sha256("\n".join(scenes.ids[k] for k in train_idx).encode()).hexdigest(),
               f"{', '.join(map(str, data))}: the training scenes")
    state, best_hd = ranks.on_main(_open_run, out, cfg, scenes, data, dev, resume, overwrite,
                                   left_out, ranks)
    torch.manual_seed(cfg.seed)
    net = build_net(cfg, len(scenes.channels), scenes.stats).to(dev)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    step = 0
    if state is not None:
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        step = int(state["step"])
    model = ranks.wrap(net)  # DDP in a distributed run (rank 0's weights, then averaged grads)
    val = _validation(scenes, cfg) if ranks.main else None
    per_epoch = math.ceil(len(train_idx) / cfg.batch_size)

    def checkpoint(path: Path | None = None) -> None:
        save_checkpoint(path or out / CHECKPOINT, {
            "format": CKPT_FORMAT, "version": CKPT_VERSION, "tool": f"offroad-irl {__version__}",
            "model": net.state_dict(), "optimizer": optimizer.state_dict(),
            "config": cfg.to_dict(), "lattice": lattice.to_dict(),
            "dataset_lattice": scenes.lattice.to_dict(), "channels": list(scenes.channels),
            "schema": scenes.schema, "stats": scenes.stats, "step": step,
            "resolution": scenes.resolution})

    bar = tqdm(total=cfg.iterations, initial=step, disable=not (progress and ranks.main),
               unit="step", desc="train")
    last: dict[str, Any] = {}
    events = EventLog(out, step) if ranks.main else None
    with open(out / METRICS, "a") if ranks.main else nullcontext() as log, \
            closing(events) if events is not None else nullcontext():
        def record(rec: dict[str, Any]) -> dict[str, Any]:  # rank 0: validate, log, save
            nonlocal best_hd
            if val is not None and (step % cfg.eval_every == 0 or step == cfg.iterations):
                hd = hausdorff_of(net, val, lattice, cfg, dev,
                                  torch.Generator().manual_seed(cfg.seed))
                rec["val_hd_cells"] = float(np.mean(hd["hd_cells"]))
                rec["val_hd_m"] = rec["val_hd_cells"] * scenes.resolution
                rec["val_reached"] = float(np.mean(hd["reached"]))
                if rec["val_hd_cells"] < best_hd:  # the training length the val curve picks
                    best_hd = rec["val_hd_cells"]
                    checkpoint(out / BEST)
            log.write(json.dumps(rec) + "\n")
            log.flush()
            events.add(rec)
            if step % cfg.checkpoint_every == 0 or step == cfg.iterations:
                checkpoint()
            return rec

        while step < cfg.iterations:
            epoch = step // per_epoch
            for group in optimizer.param_groups:  # the learning rate decays once per epoch
                group["lr"] = cfg.lr * cfg.lr_decay ** epoch
            gen = torch.Generator().manual_seed(ranks.seed(cfg.seed * 1_000_003 + step))
            batch = ranks.together(make_batch, scenes, ranks.part(_pick(train_idx, cfg, step)),
                                   lattice, dev, cfg.move_reward, demos)
            coming = ranks.part(_pick(train_idx, cfg, step + 1)) \
                if step + 1 < cfg.iterations else []
            try:  # the next batch's scenes are decoded while this step computes
                with reading_ahead(scenes.subset(coming).features):
                    rec: dict[str, Any] = train_step(model, optimizer, batch, lattice, cfg,
                                                     gen, ranks=ranks)
            except DivergedError as err:
                raise DivergedError(f"{out}: training diverged at step {step + 1}: {err}; lower "
                                    f"train.lr (now {cfg.lr:g})") from err
            except PlanningError as err:
                raise PlanningError(f"{err}; raise train.n_iter / train.n_steps") from err
            if not math.isfinite(rec["loss"]):
                raise DivergedError(f"{out}: training diverged at step {step + 1}: the loss is "
                                    f"{rec['loss']}; lower train.lr (now {cfg.lr:g})")
            step += 1
            rec = {"step": step, "epoch": epoch, "lr": optimizer.param_groups[0]["lr"], **rec}
            last = ranks.on_main(record, rec)
            bar.update(1)
            bar.set_postfix(loss=f"{rec['loss']:.2f}",
                            **({"val_hd": f"{last['val_hd_cells']:.2f}"}
                               if "val_hd_cells" in last else {}))
    bar.close()
    if not last:  # resumed a finished run
        ranks.on_main(checkpoint)
    return last


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop lines past the checkpoint's step (a run killed between checkpoints wrote them,
    the last perhaps cut short)."""
    if not path.exists():
        return
    keep = []
    for ln in path.read_text().splitlines():
        try:
            if json.loads(ln)["step"] <= step:
                keep.append(ln)
        except json.JSONDecodeError:  # an empty line, or one cut short by the kill
            continue
    atomic_write(path, "".join(ln + "\n" for ln in keep))


def train_distributed(data: list[str | Path], out: str | Path,
                      config: Callable[[], TrainConfig] | TrainConfig, *, device: str = "auto",
                      resume: bool = False, overwrite: bool = False, progress: bool = True,
                      timeout_s: float = TIMEOUT_S) -> dict[str, Any] | None:
    """``train`` as one rank of a torchrun job: ``config`` (a TrainConfig, or a function that
    makes one: it runs on rank 0 only, so a ``--resume`` may read the checkpoint there) is
    rank 0's for every rank. Returns the last step's figures on rank 0, None on the others."""
    with process_group(device, timeout_s=timeout_s) as ranks:
        cfg = TrainConfig.from_dict(ranks.on_main(
            lambda: (config() if callable(config) else config).to_dict()))
        if cfg.batch_size < ranks.size:
            raise OffroadIrlError(f"batch_size {cfg.batch_size} is smaller than the "
                                  f"{ranks.size} ranks: some would never have a scene; raise "
                                  "train.batch_size or start fewer processes")
        last = train(data, out, cfg, device=device, resume=resume, overwrite=overwrite,
                     progress=progress, ranks=ranks)
        ranks.barrier()  # no rank leaves while another still reads its last message
        return last if ranks.main else None
