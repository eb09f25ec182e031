"""The ``[train]`` section (``TrainConfig``): the model, the planner's lattice and the
optimisation, with their defaults (the paper's) and checks; the planning lattice and the
device they name."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from offroad_data.config import from_dict, load_section
from offroad_data.lattice import Lattice
from offroad_irl.choices import DEVICES, MODELS, PLANNING_LATTICES, check_choice
from offroad_irl.errors import OffroadIrlError
from offroad_irl.planning import MOVE_REWARDS


@dataclass(frozen=True)
class TrainConfig:
    """The ``[train]`` section of a config file; defaults are the paper's."""

    model: str = "kinematic"  # kinematic (this paper) or wulfmeier (no kinematics)
    iterations: int = 300  # gradient steps
    batch_size: int = 5
    lr: float = 1e-4
    lr_decay: float = 0.99  # multiplied into the learning rate after every epoch
    n_iter: int = 150  # K, value iterations (the cap)
    # value iteration stops once an iteration changes no value by more than this: at 0 once
    # V stops changing bit for bit (the result of all K iterations exactly: after 108-124 of
    # 150 on the study's scenes with a trained model, 139 on average in its trainings);
    # negative: always K
    vi_tolerance: float = 0.0
    n_steps: int = 120  # T, visitation steps
    discount: float = 1.0
    hidden: int = 32
    init_cost: float = 3.0
    seed: int = 0
    samples: int = 30  # paths sampled for the policy's reward and the Hausdorff distance
    eval_every: int = 25  # steps between validation Hausdorff figures
    val_scenes: int = 10
    # 0: every scene of split train; N: N of them, the first N of a permutation drawn from
    # ``seed`` (the subsets of one seed are nested: its 25 scenes lie in its 50)
    train_scenes: int = 0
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
        if int(self.train_scenes) < 0:
            raise OffroadIrlError(f"train_scenes must be 0 (all) or more, got "
                                  f"{self.train_scenes}")
        if not math.isfinite(self.vi_tolerance):
            raise OffroadIrlError(f"vi_tolerance must be finite, got {self.vi_tolerance}")
        if not 0.5 < self.discount <= 1:
            raise OffroadIrlError(f"discount must be in (0.5, 1], got {self.discount}")
        if not (math.isfinite(self.lr) and self.lr > 0) or not 0 < self.lr_decay <= 1:
            raise OffroadIrlError(f"lr must be finite and > 0 and lr_decay in (0, 1], got "
                                  f"{self.lr} and {self.lr_decay}")
        check_choice("lattice", self.lattice, PLANNING_LATTICES)
        check_choice("move_reward", self.move_reward, MOVE_REWARDS)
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
