"""Deep MaxEnt IRL training: the cost network learns from the demonstrations' visitation.

One step (``train_step``): cost = f_theta(features); reward = -cost; soft value iteration
(RL ConvNet) gives the policy, visitation (Svf ConvNet) gives mu_E; the demonstrations give
mu_D; the gradient of the negative log-likelihood with respect to the cost map,
mu_D - mu_E (the paper's Eq. 4 with the sign of a loss), is back-propagated into the
network. No gradient flows through value iteration. The goal cell is left out of both
visitations: its reward is not part of any path's value (V(goal) = 0).
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle  # for its error type only: checkpoints are read with weights_only=True
import sys
from contextlib import ExitStack, nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from offroad_data.atomic import atomic_path, atomic_write, locked, staged
from offroad_data.config import from_dict, load_section
from offroad_data.lattice import Lattice
from offroad_irl import __version__
from offroad_irl.choices import DEVICES, MODELS, PLANNING_LATTICES
from offroad_irl.data import SceneSet, load_scenes
from offroad_irl.distributed import SOLO, World
from offroad_irl.errors import DivergedError, OffroadIrlError, PlanningError
from offroad_irl.lazy import reading_ahead
from offroad_irl.metrics import expert_visitation, hausdorff, path_reward
from offroad_irl.model import CostNet
from offroad_irl.paths import sample_paths
from offroad_irl.planning import (
    MOVE_REWARDS,
    check_reachable,
    expected_move_length,
    soft_value_iteration,
    state_visitation,
)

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


@dataclass(frozen=True)
class TrainConfig:
    """The ``[train]`` section of a config file; defaults are the paper's."""

    model: str = "kinematic"  # kinematic (this paper) or wulfmeier (no kinematics)
    iterations: int = 300  # gradient steps
    batch_size: int = 5
    lr: float = 1e-4
    lr_decay: float = 0.99  # multiplied into the learning rate after every epoch
    n_iter: int = 150  # K, value iterations
    n_steps: int = 120  # T, visitation steps
    discount: float = 1.0
    hidden: int = 32
    init_cost: float = 3.0
    seed: int = 0
    samples: int = 30  # paths sampled for the policy's reward and the Hausdorff distance
    eval_every: int = 25  # steps between validation Hausdorff figures
    val_scenes: int = 10
    checkpoint_every: int = 50
    # ablation only: labels given to the network as input channels (e.g. the truth masks, an
    # oracle that shows whether a gap is in the features or in the learning)
    label_channels: list[str] = field(default_factory=list)
    # the kinematic model's planning lattice: "dataset" (that of the data's paths, the
    # paper's 8 orientations x 6 actions by default) or "turning" (16 orientations, forward
    # moves no tighter than turn_radius_m: Lattice.turning)
    lattice: str = "dataset"
    turn_radius_m: float = 4.5
    # what a move earns: "state" (the paper's Eq. 1: R of the state it leaves, whatever its
    # length) or "length" (R times the move's length in cells: a reward per metre, so that a
    # diagonal zig-zag costs more than a straight line of as many steps; lattices whose moves
    # do not sweep cells only)
    move_reward: str = "state"

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise OffroadIrlError(f"model must be one of {MODELS}, got {self.model!r}")
        for name in ("iterations", "batch_size", "n_iter", "n_steps", "hidden", "samples",
                     "eval_every", "val_scenes", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise OffroadIrlError(f"{name} must be at least 1, got "
                                      f"{getattr(self, name)}")
        if not 0.5 < self.discount <= 1:
            raise OffroadIrlError(f"discount must be in (0.5, 1], got {self.discount}")
        if not (math.isfinite(self.lr) and self.lr > 0) or not 0 < self.lr_decay <= 1:
            raise OffroadIrlError(f"lr must be finite and > 0 and lr_decay in (0, 1], got "
                                  f"{self.lr} and {self.lr_decay}")
        if self.lattice not in PLANNING_LATTICES:
            raise OffroadIrlError(f"lattice must be one of {', '.join(PLANNING_LATTICES)}, got "
                                  f"{self.lattice!r}")
        if self.move_reward not in MOVE_REWARDS:
            raise OffroadIrlError(f"move_reward must be one of {', '.join(MOVE_REWARDS)}, got "
                                  f"{self.move_reward!r}")
        if self.move_reward == "length" and self.lattice == "turning" and self.model == \
                "kinematic":
            raise OffroadIrlError("move_reward 'length' needs a lattice whose moves do not "
                                  "sweep cells; the turning lattice's swept cells already pay "
                                  "for a move's length")
        if not self.turn_radius_m > 0:
            raise OffroadIrlError(f"turn_radius_m must be > 0, got {self.turn_radius_m}")
        if not self.init_cost > 0:
            raise OffroadIrlError(f"init_cost must be > 0 (the cost is positive), got "
                                  f"{self.init_cost}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (written into config.json and the checkpoint)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str = "config") -> TrainConfig:
        """Build from a mapping (a ``[train]`` section, a checkpoint's config), strictly."""
        return from_dict(cls, data, where=where, section="train", error=OffroadIrlError)


def load_train_config(path: str | Path | None, **overrides: Any) -> TrainConfig:
    """Defaults, then the file's ``[train]`` section, then the command line's options."""
    return load_section(path, "train", TrainConfig, error=OffroadIrlError, overrides=overrides)


def resume_config(run: str | Path, iterations: int | None = None) -> TrainConfig:
    """The config a run was trained with (its checkpoint's), to go on to ``iterations``."""
    saved = load_checkpoint(run)["config"]
    if iterations is not None:
        saved = {**saved, "iterations": iterations}
    return TrainConfig.from_dict(saved, where=f"{Path(run)} (checkpoint)")


def planning_lattice(cfg: TrainConfig, dataset_lattice: Lattice, resolution: float) -> Lattice:
    """The lattice the planner runs on: position-only for the baseline; for the kinematic
    model the dataset's, or the turning-radius lattice of ``turn_radius_m``."""
    if cfg.model != "kinematic":
        return Lattice.holonomic()
    if cfg.lattice == "turning":
        return Lattice.turning(max(1.0, cfg.turn_radius_m / resolution))
    return dataset_lattice


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise OffroadIrlError("--device cuda: no CUDA device is available (torch "
                              f"{torch.__version__})")
    if device not in DEVICES:
        raise OffroadIrlError(f"--device must be one of {', '.join(DEVICES)}, got {device!r}")
    return torch.device(device)


@dataclass
class Batch:
    """Scenes of one step on the device: features (B, C, H, W), starts, goals, mu_D."""

    ids: list[str]
    features: torch.Tensor
    start: torch.Tensor  # (B, 3) on the planning lattice
    goal: torch.Tensor  # (B, 2)
    mu_d: torch.Tensor  # (B, H, W), goal cell zero
    paths: list[np.ndarray]  # the demonstrations as stored (the dataset's lattice)
    demos: list[np.ndarray]  # the cells they cover on the planning lattice (give mu_d)


def start_states(scenes: SceneSet, lattice: Lattice) -> np.ndarray:
    """(S, 3) the scenes' start states on the planning lattice: the stored cell, and the
    planning lattice's orientation nearest the stored start heading."""
    start = scenes.start.copy()
    if lattice.n_orientations == 1:
        start[:, 2] = 0
    elif not lattice.same_as(scenes.lattice):
        heads = scenes.lattice.headings[start[:, 2]]
        start[:, 2] = [lattice.heading_orientation(-np.sin(a), np.cos(a)) for a in heads]
    return start


def planning_demos(scenes: SceneSet, lattice: Lattice) -> list[np.ndarray | None]:
    """Each scene's demonstration on the planning lattice, as the cells its moves cover.

    A stored demonstration is a path of the dataset's lattice (one-cell moves), which the
    position-only grid can drive as it is. A lattice whose moves sweep several cells (the
    turning lattice) cannot: mu_D from such a path lies outside what any of its paths
    visits, and the likelihood has no maximum (training diverges). There the demonstration
    is projected onto the planning lattice (``project_to_lattice`` of its cell centres, from
    the scene's start state, ``margin`` 24 cells), and the projection's covered cells give
    mu_D. None for a scene whose start cannot reach its goal on that lattice.
    """
    if not lattice.sweeps:
        return list(scenes.paths)
    from offroad_data.errors import OffroadDataError
    from offroad_data.projection import project_to_lattice

    h, w = scenes.features.shape[-2:]
    starts = start_states(scenes, lattice)
    out: list[np.ndarray | None] = []
    for path, start in zip(scenes.paths, starts, strict=True):
        centres = path[:, [1, 0]].astype(np.float64) + 0.5
        try:
            p = project_to_lattice(centres, (h, w), lattice, margin=24,
                                   start_orientation=int(start[2]))
        except OffroadDataError:
            out.append(None)
            continue
        out.append(lattice.expand(p))
    return out


def make_batch(scenes: SceneSet, index: list[int], lattice: Lattice,
               device: torch.device, move_reward: str = "state",
               demos: list[np.ndarray | None] | None = None) -> Batch:
    """Scenes ``index`` on the planning lattice; ``mu_d`` their demonstrations' visits, each
    weighted by the length of the move that leaves it where ``move_reward`` is "length".
    ``demos`` (aligned with ``scenes``, from ``planning_demos``) gives the demonstrations on
    the planning lattice; without it, the stored paths."""
    sub = scenes.subset(index)
    h, w = sub.features.shape[-2:]
    start = start_states(sub, lattice)
    own = list(sub.paths) if demos is None else [demos[k] for k in index]
    if any(p is None for p in own):
        bad = [sub.ids[k] for k, p in enumerate(own) if p is None]
        raise OffroadIrlError(f"scene {bad[0]}: its demonstration has no path on the "
                              f"{lattice.name} lattice")
    mu = np.stack([expert_visitation(p, (h, w), weighted=move_reward == "length")
                   for p in own]) if own else np.zeros((0, h, w))  # a rank's empty part
    mu[np.arange(len(sub)), sub.goal[:, 0], sub.goal[:, 1]] = 0.0
    features = np.asarray(sub.features)  # reads these scenes only (a SceneArray's rows)
    return Batch(sub.ids, torch.from_numpy(features).to(device),
                 torch.from_numpy(start).to(device), torch.from_numpy(sub.goal).to(device),
                 torch.from_numpy(mu).float().to(device), sub.paths, own)


def plan(net: CostNet, batch: Batch, lattice: Lattice, cfg: TrainConfig
         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """cost (B, H, W) with autograd, soft values V and log-policy (no autograd)."""
    cost = net(batch.features)
    bad = ~torch.isfinite(cost.detach()).flatten(1).all(1)
    if bad.any():
        raise DivergedError(f"scene {batch.ids[int(bad.nonzero()[0, 0])]}: the cost network "
                            "gives NaN or inf costs")
    v, _, log_policy = soft_value_iteration(-cost.detach(), batch.goal, lattice,
                                            n_iter=cfg.n_iter, discount=cfg.discount,
                                            move_reward=cfg.move_reward)
    check_reachable(v, batch.start, scene_ids=batch.ids)
    return cost, v, log_policy


def policy_visitation(log_policy: torch.Tensor, batch: Batch, lattice: Lattice,
                      cfg: TrainConfig) -> torch.Tensor:
    """E[mu] of the policy, (B, H, W): the gradient of log Z in R, so weighted by the expected
    move length where ``move_reward`` is "length" (as ``mu_d`` is)."""
    if cfg.move_reward == "state":
        return state_visitation(log_policy, batch.start, batch.goal, lattice,
                                n_steps=cfg.n_steps, scene_ids=batch.ids)
    d = state_visitation(log_policy, batch.start, batch.goal, lattice, n_steps=cfg.n_steps,
                         per_orientation=True, scene_ids=batch.ids)
    return (d * expected_move_length(log_policy, lattice)).sum(1)


FIGURES = ("loss", "expert_reward", "policy_reward", "mu_mass_expert", "mu_mass_policy")


def train_step(net: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: Batch,
               lattice: Lattice, cfg: TrainConfig, generator: torch.Generator, *,
               world: World = SOLO) -> dict[str, float]:
    """One MaxEnt gradient step on a batch; returns the step's figures (means over its scenes).

    In a distributed run ``batch`` is this rank's part of the step's batch (maybe empty) and
    ``net`` is under DDP, which averages the ranks' gradients: each rank scales its backward
    pass by ranks / B (B: the whole batch's scenes), so that the average is the whole
    batch's sum_k (mu_D - mu_E)_k / B, the single-process gradient. The figures are summed
    over the ranks; an error on any rank raises on every rank before the gradients meet.
    """
    net.train()
    mine: dict[str, torch.Tensor] = {}

    def local() -> dict[str, float]:
        mine["cost"], mine["mu_e"], sums = _step_figures(net, batch, lattice, cfg, generator)
        return sums

    total = world.sum(world.together(local))
    optimizer.zero_grad(set_to_none=True)
    mine["cost"].backward((batch.mu_d - mine["mu_e"]) / (total["scenes"] / world.size))
    optimizer.step()
    return {k: total[k] / total["scenes"] for k in FIGURES}


def _step_figures(net: torch.nn.Module, batch: Batch, lattice: Lattice, cfg: TrainConfig,
                  generator: torch.Generator
                  ) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """The cost map (with autograd), mu_E (goal cells zero) and the figures summed over the
    batch's scenes (``scenes``: how many)."""
    b = len(batch.ids)
    if b == 0:  # a rank without a scene this step still joins the gradients' all-reduce
        cost = net(batch.features)
        return cost, torch.zeros_like(cost.detach()), dict.fromkeys((*FIGURES, "scenes"), 0.0)
    cost, v, log_policy = plan(net, batch, lattice, cfg)
    mu_e = policy_visitation(log_policy, batch, lattice, cfg)
    bi = torch.arange(b, device=mu_e.device)
    mu_e[bi, batch.goal[:, 0], batch.goal[:, 1]] = 0.0
    with torch.no_grad():
        c = cost.detach()
        v0 = v[bi, batch.start[:, 2], batch.start[:, 0], batch.start[:, 1]]
        # -log p(demonstration) = sum of its costs + log Z, with log Z = V(start)
        nll = (batch.mu_d * c).sum((1, 2)) + v0
    reward = (-c).cpu().numpy()
    sampled = sample_paths(log_policy, batch.start, batch.goal, lattice, n=cfg.samples,
                           max_steps=cfg.n_steps, generator=generator)
    expert_r = [path_reward(reward[k], batch.demos[k], cfg.discount) for k in range(b)]
    policy_r = [np.mean([path_reward(reward[k], p, cfg.discount) for p in sampled[k]])
                for k in range(b)]
    return cost, mu_e, {"loss": float(nll.double().sum()), "expert_reward": float(np.sum(expert_r)),
                        "policy_reward": float(np.sum(policy_r)),
                        "mu_mass_expert": float(batch.mu_d.double().sum()),
                        "mu_mass_policy": float(mu_e.double().sum()), "scenes": float(b)}


@torch.no_grad()
def hausdorff_of(net: CostNet, scenes: SceneSet, lattice: Lattice, cfg: TrainConfig,
                 device: torch.device, generator: torch.Generator) -> dict[str, Any]:
    """Per scene: mean Hausdorff distance (cells) between the expert and sampled paths, and
    the share of samples that reach the goal."""
    net.eval()
    out: dict[str, Any] = {"scene": [], "hd_cells": [], "reached": []}
    for k0 in range(0, len(scenes), cfg.batch_size):
        batch = make_batch(scenes, list(range(k0, min(k0 + cfg.batch_size, len(scenes)))),
                           lattice, device)
        _, _, log_policy = plan(net, batch, lattice, cfg)
        sampled = sample_paths(log_policy, batch.start, batch.goal, lattice, n=cfg.samples,
                               max_steps=cfg.n_steps, generator=generator)
        for k, sid in enumerate(batch.ids):
            g = tuple(batch.goal[k].tolist())
            out["scene"].append(sid)
            out["hd_cells"].append(float(np.mean([hausdorff(batch.paths[k], p)
                                                  for p in sampled[k]])))
            out["reached"].append(float(np.mean([tuple(p[-1, :2]) == g for p in sampled[k]])))
    return out


# ---- checkpoints ----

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
        raise OffroadIrlError(f"{path}: no checkpoint (train a run first)")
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


# ---- the loop ----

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
          world: World = SOLO) -> dict[str, Any]:
    """Train a cost network on the datasets; writes checkpoint, metrics and config to ``out``.

    ``resume`` continues the run in ``out`` from its checkpoint (the same steps, batches and
    samples as an uninterrupted run); ``overwrite`` replaces a run there: the new run is
    trained in a folder beside it and swapped in when it is complete, so a run that fails
    leaves the old one as it was. ``out`` is locked while training runs. With ``world`` (one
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

        into, wipe = world.on_main(claim)
        return _train(data, into, cfg, device=device, resume=resume, overwrite=wipe,
                      progress=progress, world=world)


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
              world: World) -> tuple[dict[str, Any] | None, float]:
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
    out.mkdir(parents=True, exist_ok=True)
    ranks = {"ranks": world.size, "backend": "nccl" if dev.type == "cuda" else "gloo"}
    atomic_write(out / CONFIG, json.dumps({"train": cfg.to_dict(), "data": [str(d) for d in data],
                                           "device": str(dev), "tool": f"offroad-irl {__version__}",
                                           "left_out": left_out,
                                           **({"distributed": ranks} if world.size > 1 else {})},
                                          indent=2) + "\n")
    best_hd = min((json.loads(ln).get("val_hd_cells", math.inf)  # a resumed run's best so far
                   for ln in (out / METRICS).read_text().splitlines() if ln.strip()),
                  default=math.inf) if (out / METRICS).exists() else math.inf
    return state, best_hd


def _train(data: list[str | Path], out: Path, cfg: TrainConfig, *, device: str, resume: bool,
           overwrite: bool, progress: bool, world: World) -> dict[str, Any]:
    from tqdm import tqdm

    dev = resolve_device(device) if world.size == 1 else world.device
    scenes, train_idx, lattice, demos, left_out = world.together(_training_scenes, data, cfg)
    if left_out and world.main:
        print(f"train: {len(left_out)} training scenes have no path on the {lattice.name} "
              f"lattice and are left out (first: {left_out[0]})", file=sys.stderr)
    world.same(hashlib.sha256("\n".join(scenes.ids[k] for k in train_idx).encode()).hexdigest(),
               f"{', '.join(map(str, data))}: the training scenes")
    state, best_hd = world.on_main(_open_run, out, cfg, scenes, data, dev, resume, overwrite,
                                   left_out, world)
    torch.manual_seed(cfg.seed)
    net = build_net(cfg, len(scenes.channels), scenes.stats).to(dev)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    step = 0
    if state is not None:
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        step = int(state["step"])
    model = world.wrap(net)  # DDP in a distributed run (rank 0's weights, then averaged grads)
    val = _validation(scenes, cfg) if world.main else None
    per_epoch = math.ceil(len(train_idx) / cfg.batch_size)

    def checkpoint(path: Path | None = None) -> None:
        save_checkpoint(path or out / CHECKPOINT, {
            "format": CKPT_FORMAT, "version": CKPT_VERSION, "tool": f"offroad-irl {__version__}",
            "model": net.state_dict(), "optimizer": optimizer.state_dict(),
            "config": cfg.to_dict(), "lattice": lattice.to_dict(),
            "dataset_lattice": scenes.lattice.to_dict(), "channels": list(scenes.channels),
            "schema": scenes.schema, "stats": scenes.stats, "step": step,
            "resolution": scenes.resolution})

    bar = tqdm(total=cfg.iterations, initial=step, disable=not (progress and world.main),
               unit="step", desc="train")
    last: dict[str, Any] = {}
    with open(out / METRICS, "a") if world.main else nullcontext() as log:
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
            if step % cfg.checkpoint_every == 0 or step == cfg.iterations:
                checkpoint()
            return rec

        while step < cfg.iterations:
            epoch = step // per_epoch
            for group in optimizer.param_groups:  # the learning rate decays once per epoch
                group["lr"] = cfg.lr * cfg.lr_decay ** epoch
            gen = torch.Generator().manual_seed(world.seed(cfg.seed * 1_000_003 + step))
            batch = world.together(make_batch, scenes, world.part(_pick(train_idx, cfg, step)),
                                   lattice, dev, cfg.move_reward, demos)
            coming = world.part(_pick(train_idx, cfg, step + 1)) \
                if step + 1 < cfg.iterations else []
            try:  # the next batch's scenes are decoded while this step computes
                with reading_ahead(scenes.subset(coming).features):
                    rec: dict[str, Any] = train_step(model, optimizer, batch, lattice, cfg,
                                                     gen, world=world)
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
            last = world.on_main(record, rec)
            bar.update(1)
            bar.set_postfix(loss=f"{rec['loss']:.2f}",
                            **({"val_hd": f"{last['val_hd_cells']:.2f}"}
                               if "val_hd_cells" in last else {}))
    bar.close()
    if not last:  # resumed a finished run
        world.on_main(checkpoint)
    return last


def export_model(run: str | Path, out: str | Path, *, overwrite: bool = False
                 ) -> dict[str, Any]:
    """A trained cost function to ship: the run's chosen checkpoint (best.pt, the lowest
    validation Hausdorff distance, else the last) without the optimizer state, as
    ``out/checkpoint.pt``, with ``out/config.json`` (its training config, step and where it
    came from). ``offroad-irl plan`` and ``eval`` read the folder as they read a run."""
    run, out = Path(run), Path(out)
    src = run / BEST if (run / BEST).exists() else run / CHECKPOINT
    state = load_checkpoint(src)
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
