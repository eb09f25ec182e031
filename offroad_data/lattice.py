"""The kinematic lattice: orientations, actions, g(kappa, a) and the cell offset of each.

The single source of truth for the state space of planning (DESIGN.md). Default: 8
orientations 45 degrees apart; orientation k points along (drow, dcol) = k * 45 degrees
counter-clockwise from (0, +1) as seen on the picture (row 0 at the top, so k = 2 points up,
drow = -1). Six actions: steer {-45, 0, +45} degrees x {forward, backward}. Action (steer s,
direction d) from orientation j leads to orientation g = j + s (s = +1 turns left,
counter-clockwise) and moves one step of d * dir(g), the new heading's direction: a car that
turns while it moves. The no-kinematics baseline is the same object with one orientation and
the 8 neighbour moves.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

LATTICE_VERSION = 1


def direction(k: int, m: int = 8) -> tuple[int, int]:
    """(drow, dcol) of orientation k of m, counter-clockwise from (0, +1) on the picture."""
    a = 2 * np.pi * k / m
    return int(round(-np.sin(a))), int(round(np.cos(a)))


@dataclass(frozen=True, eq=False)
class Lattice:
    """offsets[j, i] = (drow, dcol) of action i from orientation j; next_orientation[j, i]."""

    name: str
    offsets: np.ndarray  # (M, N, 2) int
    next_orientation: np.ndarray  # (M, N) int
    action_names: tuple[str, ...]
    version: int = LATTICE_VERSION
    backward: np.ndarray = field(default=None)  # (N,) bool: the action drives backwards

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, dtype=np.int64)
        nxt = np.asarray(self.next_orientation, dtype=np.int64)
        if off.ndim != 3 or off.shape[2] != 2:
            raise ValueError(f"offsets must be (M, N, 2), got {off.shape}")
        if nxt.shape != off.shape[:2]:
            raise ValueError(f"next_orientation must be {off.shape[:2]}, got {nxt.shape}")
        if nxt.min() < 0 or nxt.max() >= off.shape[0]:
            raise ValueError(f"next_orientation values must be in [0, {off.shape[0]})")
        if len(self.action_names) != off.shape[1]:
            raise ValueError(f"{off.shape[1]} actions need as many names, got "
                             f"{len(self.action_names)}")
        back = (np.zeros(off.shape[1], bool) if self.backward is None
                else np.asarray(self.backward, dtype=bool))
        object.__setattr__(self, "offsets", off)
        object.__setattr__(self, "next_orientation", nxt)
        object.__setattr__(self, "backward", back)

    @property
    def n_orientations(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.offsets.shape[1])

    @classmethod
    def kinematic(cls, n_orientations: int = 8) -> Lattice:
        """The default car-like lattice: 8 orientations x 6 actions."""
        steers = (-1, 0, 1)
        offsets = np.zeros((n_orientations, 6, 2), np.int64)
        nxt = np.zeros((n_orientations, 6), np.int64)
        names, back = [], []
        for i, (d, s) in enumerate((d, s) for d in (1, -1) for s in steers):
            names.append(f"{'forward' if d > 0 else 'backward'}_{['right', 'straight', 'left'][s + 1]}")
            back.append(d < 0)
            for j in range(n_orientations):
                g = (j + s) % n_orientations
                dr, dc = direction(g, n_orientations)
                offsets[j, i] = (d * dr, d * dc)
                nxt[j, i] = g
        return cls("kinematic", offsets, nxt, tuple(names), backward=np.array(back))

    @classmethod
    def holonomic(cls) -> Lattice:
        """The no-kinematics baseline: position-only states, 8 neighbour moves."""
        moves = [direction(k) for k in range(8)]
        offsets = np.array([moves], np.int64)
        names = tuple(f"move_{k * 45}" for k in range(8))
        return cls("holonomic", offsets, np.zeros((1, 8), np.int64), names)

    def step(self, state: tuple[int, int, int], action: int) -> tuple[int, int, int]:
        """The state (row, col, orientation) reached by one action."""
        r, c, j = state
        dr, dc = self.offsets[j, action]
        return int(r + dr), int(c + dc), int(self.next_orientation[j, action])

    def is_feasible(self, path: np.ndarray) -> bool:
        """True when every state of (K, 3) [row, col, orientation] follows from the previous."""
        path = np.asarray(path)
        for a, b in zip(path[:-1], path[1:], strict=True):
            j = int(a[2])
            ok = ((self.offsets[j, :, 0] == b[0] - a[0]) & (self.offsets[j, :, 1] == b[1] - a[1])
                  & (self.next_orientation[j] == b[2]))
            if not ok.any():
                return False
        return True

    def heading_orientation(self, drow: float, dcol: float) -> int:
        """The orientation nearest to a heading given as a picture-space vector."""
        a = np.arctan2(-drow, dcol)
        m = self.n_orientations
        return int(np.round(a / (2 * np.pi / m))) % m if m > 1 else 0

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "version": self.version,
                "offsets": self.offsets.tolist(),
                "next_orientation": self.next_orientation.tolist(),
                "action_names": list(self.action_names),
                "backward": self.backward.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Lattice:
        if data.get("version") != LATTICE_VERSION:
            raise ValueError(f"lattice version {data.get('version')!r}; this toolkit reads "
                             f"{LATTICE_VERSION}")
        return cls(data["name"], np.array(data["offsets"]), np.array(data["next_orientation"]),
                   tuple(data["action_names"]), backward=np.array(data.get("backward")))

    def same_as(self, other: Lattice) -> bool:
        return (self.offsets.shape == other.offsets.shape
                and np.array_equal(self.offsets, other.offsets)
                and np.array_equal(self.next_orientation, other.next_orientation))
