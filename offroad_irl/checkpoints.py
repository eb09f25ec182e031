"""A run's files and its checkpoints: written atomically with a sha256 of their content,
read with ``torch.load(weights_only=True)`` and checked (format, version, digest), checked
against the data they are used on, and exported without the optimizer state."""

from __future__ import annotations

import hashlib
import json
import pickle  # for its error type only: checkpoints are read with weights_only=True
from pathlib import Path
from typing import Any

import torch

from offroad_data.atomic import atomic_path, atomic_write
from offroad_data.dataset.shards import refuse_uri
from offroad_data.errors import OffroadDataError
from offroad_data.files import check_input
from offroad_data.lattice import Lattice
from offroad_irl import __version__
from offroad_irl.data import SceneSet
from offroad_irl.errors import OffroadIrlError
from offroad_irl.model import CostNet
from offroad_irl.trainconfig import TrainConfig

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"  # the checkpoint of the lowest validation Hausdorff distance so far
METRICS = "metrics.jsonl"
CONFIG = "config.json"
CKPT_FORMAT = "offroad-irl-checkpoint"
CKPT_VERSION = 3  # 2: the network pads by replication; 3: carries a sha256 of its content
# What torch.load(weights_only=True) raises on a damaged or foreign file (measured on
# truncated, zeroed, bit-flipped and non-torch files); anything else is a bug.
CHECKPOINT_ERRORS = (RuntimeError, OSError, EOFError, ValueError, KeyError,
                     pickle.UnpicklingError)


def state_digest(state: Any) -> str:
    """sha256 of a checkpoint's content: every key, value and tensor (dtype, shape, bytes),
    in a fixed order. torch.load checks no checksum: a flipped byte in a tensor or a config
    value loads without complaint, so the checkpoint carries this digest of itself."""
    h = hashlib.sha256()

    def feed(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        elif isinstance(x, dict):
            h.update(f"D{len(x)}".encode())
            for k in sorted(x, key=repr):
                feed(k)
                feed(x[k])
        elif isinstance(x, (list, tuple)):
            h.update(f"L{len(x)}".encode())
            for v in x:
                feed(v)
        else:
            h.update(f"V{type(x).__name__}:{x!r};".encode())

    feed({k: v for k, v in state.items() if k != "sha256"})
    return h.hexdigest()


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write atomically (a temporary file in the same folder, then rename), with the
    state's sha256 (``state_digest``) inside."""
    state = {**state, "sha256": state_digest(state)}
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint written by ``train``, loaded with ``weights_only=True``; checked."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    if not path.exists():
        try:
            refuse_uri(path)
        except OffroadDataError as err:
            raise OffroadIrlError(str(err)) from err
        raise OffroadIrlError(f"{path}: no checkpoint (train a run first)")
    try:
        check_input(path, "checkpoint")
    except OffroadDataError as err:
        raise OffroadIrlError(str(err)) from None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except CHECKPOINT_ERRORS as err:
        raise OffroadIrlError(f"{path}: not a readable checkpoint: {err}") from err
    if not isinstance(state, dict) or state.get("format") != CKPT_FORMAT:
        raise OffroadIrlError(f"{path}: not an offroad-irl checkpoint")
    if state.get("version") != CKPT_VERSION:
        raise OffroadIrlError(f"{path}: checkpoint version {state.get('version')}; this "
                              f"toolkit reads {CKPT_VERSION}")
    try:
        digest = state_digest(state)
    except (TypeError, RuntimeError, ValueError) as err:
        raise OffroadIrlError(f"{path}: damaged checkpoint ({err})") from err
    if state.get("sha256") != digest:
        raise OffroadIrlError(f"{path}: damaged checkpoint: its content does not match the "
                              "sha256 it was saved with")
    return state


def check_compatible(state: dict[str, Any], scenes: SceneSet, where: str) -> None:
    """Refuse data whose lattice, channels or schema differ from the checkpoint's."""
    if list(state["channels"]) != list(scenes.channels):
        raise OffroadIrlError(f"{where}: channels {scenes.channels} differ from the "
                              f"checkpoint's {state['channels']}")
    if not Lattice.from_dict(state["dataset_lattice"]).same_as(scenes.lattice):
        raise OffroadIrlError(f"{where}: its lattice differs from the one the checkpoint was "
                              "trained with")
    mine = {k: scenes.schema[k] for k in ("format", "version")}
    theirs = {k: state["schema"][k] for k in ("format", "version")}
    if mine != theirs:
        raise OffroadIrlError(f"{where}: dataset schema {mine} differs from the checkpoint's "
                              f"{theirs}")


def build_net(state_or_cfg: dict[str, Any] | TrainConfig, channels: int,
              stats: dict[str, dict[str, float]] | None = None) -> CostNet:
    cfg = (state_or_cfg if isinstance(state_or_cfg, TrainConfig)
           else TrainConfig.from_dict(state_or_cfg["config"]))
    mean = std = None
    if stats is not None:
        mean = torch.tensor([s["mean"] for s in stats.values()])
        std = torch.tensor([s["std"] for s in stats.values()])
    return CostNet(channels, hidden=cfg.hidden, init_cost=cfg.init_cost, mean=mean, std=std)


def net_from_checkpoint(state: dict[str, Any], device: torch.device) -> CostNet:
    net = build_net(state, len(state["channels"]))
    net.load_state_dict(state["model"])
    return net.to(device).eval()


def resume_config(run: str | Path, iterations: int | None = None) -> TrainConfig:
    """The config a run was trained with (its checkpoint's), to go on to ``iterations``."""
    saved = load_checkpoint(run)["config"]
    if iterations is not None:
        saved = {**saved, "iterations": iterations}
    return TrainConfig.from_dict(saved, where=f"{Path(run)} (checkpoint)")


def chosen_checkpoint(run: str | Path) -> tuple[Path, dict[str, Any]]:
    """The checkpoint a run ships (best.pt, the lowest validation Hausdorff distance, else
    the last; an exported cost function's checkpoint.pt; a checkpoint file itself) and its
    loaded state."""
    run = Path(run)
    if run.is_file():  # a checkpoint named by its file
        return run, load_checkpoint(run)
    src = run / BEST if (run / BEST).exists() else run / CHECKPOINT
    return src, load_checkpoint(src)


def export_model(run: str | Path, out: str | Path, *, overwrite: bool = False
                 ) -> dict[str, Any]:
    """A trained cost function to ship: the run's chosen checkpoint (best.pt, the lowest
    validation Hausdorff distance, else the last) without the optimizer state, as
    ``out/checkpoint.pt``, with ``out/config.json`` (its training config, step and where it
    came from). ``offroad-irl plan`` and ``eval`` read the folder as they read a run."""
    out = Path(out)
    src, state = chosen_checkpoint(run)
    if (out / CHECKPOINT).exists() and not overwrite:
        raise OffroadIrlError(f"{out} already holds a cost function; pass --overwrite to "
                              "replace it")
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out / CHECKPOINT, {**state, "optimizer": None})
    meta = {"train": state["config"], "step": int(state["step"]), "from": str(src),
            "channels": list(state["channels"]), "lattice": state["lattice"]["name"],
            "tool": f"offroad-irl {__version__}"}
    atomic_write(out / CONFIG, json.dumps(meta, indent=2) + "\n")
    return meta
