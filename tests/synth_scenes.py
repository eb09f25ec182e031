"""Designed scenes on a straight road for the synth and split tests (the project's writer).

A drive heads north along a road 4 m wide (16 cells at 0.25 m) through open ground that is
not drivable; every scene is a heading-up window like the build's, its expert driving up the
road's middle. Pits (negative obstacles, 0.5 m deep) come in kinds:

- ``side``: a 3 x 3 pit on the right half of the road (an avoiding path stays straight);
- ``gap``: a pit across the road but for a 2-cell gap on the left (avoidable, a detour);
- ``blocking``: a pit across the whole road (no avoiding path on the drivable area);
- ``two``: a side pit on the right, then one on the left further on;
- ``narrow``: a pit across the road but for a 7-cell (1.75 m) gap on the left: a vehicle
  passes it, but only with its side at the road's edge.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.shards import SceneRow, write_dataset
from offroad_data.lattice import Lattice

SIZE = 48
RES = 0.25
LABELS = ["negative_obstacle", "negative_obstacle_truth", "positive_obstacle_truth",
          "road_truth"]
ROAD = (SIZE // 2 - 8, SIZE // 2 + 8)  # columns [a, b)
MID = SIZE // 2


def pits(kind: str | None) -> np.ndarray:
    m = np.zeros((SIZE, SIZE), bool)
    a, b = ROAD
    if kind == "side":
        m[22:25, MID + 3:MID + 6] = True
    elif kind == "gap":
        m[22:25, a + 2:b] = True
    elif kind == "blocking":
        m[22:25, a:b] = True
    elif kind == "narrow":
        m[22:25, a + 7:b] = True
    elif kind == "two":
        m[30:33, MID + 2:MID + 5] = True
        m[14:17, MID - 5:MID - 2] = True
    elif kind is not None:
        raise ValueError(kind)
    return m


def scene(k: int, kind: str | None, *, source: str = "drive", y0: float = 0.0,
          spacing: float = 3.0, rng: np.random.Generator | None = None) -> SceneRow:
    rng = rng or np.random.default_rng(k)
    neg = pits(kind)
    road = np.zeros((SIZE, SIZE), bool)
    road[:, ROAD[0]:ROAD[1]] = True
    rock = np.zeros((SIZE, SIZE), bool)
    rock[10:13, 4:7] = True
    noise = rng.normal(0, 0.01, (SIZE, SIZE))
    hmax = noise - 0.5 * neg + 0.6 * rock + 0.1 * ~road
    feats = np.stack([hmax, hmax - 0.02, hmax - 0.01, np.abs(noise),
                      np.full((SIZE, SIZE), 3.0), np.ones((SIZE, SIZE)),
                      np.zeros((SIZE, SIZE)), 0.5 * neg, 0.5 * neg,
                      0.5 * neg]).astype(np.float32)
    labels = np.stack([neg, neg, rock, road]).astype(np.uint8)
    y = y0 + spacing * k
    T = np.array([[RES, 0, -SIZE / 2 * RES], [0, -RES, y + SIZE * RES], [0, 0, 1.0]])
    rows = np.arange(SIZE, -0.01, -0.5)
    traj = np.column_stack([np.full(len(rows), MID + 0.5), rows, np.linspace(0, 5, len(rows))])
    path = np.array([[SIZE - 1 - i, MID, 2] for i in range(SIZE)], np.int64)
    assert Lattice.kinematic().is_feasible(path)
    return SceneRow(
        scene_id=f"{source}-{k:04d}", source=source, behavior="expert", derived_from=None,
        tags=["negative-obstacles" if neg.any() else "flat-road"], split="train",
        t_start_ns=int(k * 1e9), t_end_ns=int(k * 1e9 + 5e9), features=feats, labels=labels,
        T_world_grid=T, z_ref=0.0, trajectory=traj, lattice_path=path,
        start=(SIZE - 1, MID, 2), goal=(0, MID), quality={"observed_fraction": 1.0})


def write(out: Path, rows: list[SceneRow]) -> Path:
    write_dataset(out, rows, channels=list(CHANNELS), labels=LABELS,
                  lattice=Lattice.kinematic(), resolution=RES,
                  provenance={"made_by": "tests/synth_scenes.py"})
    return out


def designed(out: Path) -> Path:
    """One scene of each kind, and one without pits."""
    kinds = [None, "side", "gap", "blocking", "two"]
    return write(out, [scene(k, kind, y0=100.0 * k) for k, kind in enumerate(kinds)])


def drive(out: Path, *, sources: int = 2, scenes: int = 40, apart: float = 1000.0) -> Path:
    """Long straight drives: alternating 30 m stretches of flat road and of side pits; each
    source starts ``apart`` metres north of the previous (0: all in the same place of their
    own frames, as bags with their own origins are)."""
    rows = []
    for s in range(sources):
        for k in range(scenes):
            kind = "side" if (k * 3.0 // 30) % 2 else None
            rows.append(scene(k, kind, source=f"drive{s}", y0=apart * s))
    return write(out, rows)
