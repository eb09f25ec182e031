"""TensorBoard event files of a training run, beside its metrics.jsonl.

Every number of a metrics.jsonl line becomes a scalar at that line's step: ``train/<key>``
(loss, the rewards, the learning rate, ...) and ``val/<key>`` for the validation figures
(``val_hd_cells`` as ``val/hd_cells``). The files (``events.out.tfevents.*``) lie in the run
folder itself, so ``tensorboard --logdir runs/`` shows every run under its folder's name. A
resumed run opens a new file that purges the steps after its checkpoint (TensorBoard's
``purge_step``), so the curves hold each step once, as metrics.jsonl does.

They are written where the ``tensorboard`` package is installed (the set-up installs the
``tensorboard`` extra; ``pip install -e ".[tensorboard]"``); without it training writes
metrics.jsonl alone. Writing them changes nothing that is trained.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

EVENTS_GLOB = "events.out.tfevents.*"


def tag(key: str) -> str:
    """The TensorBoard tag of a metrics.jsonl key."""
    return f"val/{key[4:]}" if key.startswith("val_") else f"train/{key}"


class EventLog:
    """A run's TensorBoard writer (no-op without the tensorboard package)."""

    def __init__(self, run: Path, resumed_from: int) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # torch raises it when the tensorboard package is missing
            self._writer = None
            return
        # events of steps after the checkpoint (a killed run wrote them) are dropped
        self._writer = SummaryWriter(log_dir=str(run),
                                     purge_step=resumed_from + 1 if resumed_from else None)

    @property
    def enabled(self) -> bool:
        return self._writer is not None

    def add(self, rec: dict[str, Any]) -> None:
        """One metrics.jsonl record: each of its numbers at its step."""
        if self._writer is None:
            return
        for key, value in rec.items():
            if key != "step" and isinstance(value, (int, float)) and not isinstance(value, bool):
                self._writer.add_scalar(tag(key), float(value), int(rec["step"]))
        self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


def remove_events(run: Path) -> None:
    """Delete a run folder's event files (a run replaced in place)."""
    for path in Path(run).glob(EVENTS_GLOB):
        path.unlink()
