"""Scene datasets with a known cost, written with the project's own writer, for IRL tests.

Two kinds of scene, start on the bottom row, goal on the top row:

- ``lane_scene``: a smooth 5-cell lane curves across rough grass; the expert's cost is 1 per
  cell on the lane, 10 off it;
- ``block_scene``: a pit (a block 0.8 m deep) lies between start and goal; cost 12 in it,
  1 elsewhere.

A backward step costs 2 more. The demonstration is the cheapest lattice path under the
known cost, found here by a plain Dijkstra (independent of the planner under test). On the
lattice a diagonal step costs the same as a straight one, so around a pit many paths tie;
the lane leaves little room for ties, which makes it the scene for measuring learning.
"""

from __future__ import annotations

import heapq
from pathlib import Path

import numpy as np

from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.shards import SceneRow, write_dataset
from offroad_data.lattice import Lattice

LABELS = ["negative_obstacle"]


def true_cost(block: np.ndarray) -> np.ndarray:
    return 1.0 + 11.0 * block


def cheapest_path(cost: np.ndarray, start: tuple[int, int, int], goal: tuple[int, int],
                  lattice: Lattice) -> np.ndarray:
    """Dijkstra over lattice states; a step costs the cell it leaves (+2 when backward)."""
    h, w = cost.shape
    dist = {start: 0.0}
    prev: dict[tuple, tuple] = {}
    heap = [(0.0, start)]
    while heap:
        d, s = heapq.heappop(heap)
        if d > dist[s]:
            continue
        if s[:2] == goal:
            path = [s]
            while path[-1] in prev:
                path.append(prev[path[-1]])
            return np.array(path[::-1], np.int64)
        for i in range(lattice.n_actions):
            r2, c2, o2 = lattice.step(s, i)
            if 0 <= r2 < h and 0 <= c2 < w:
                nd = d + cost[s[0], s[1]] + (2.0 if lattice.backward[i] else 0.0)
                if nd < dist.get((r2, c2, o2), np.inf):
                    dist[(r2, c2, o2)] = nd
                    prev[(r2, c2, o2)] = s
                    heapq.heappush(heap, (nd, (r2, c2, o2)))
    raise AssertionError("goal unreachable")


def block_scene(rng: np.random.Generator, k: int, size: int, split: str,
                lattice: Lattice) -> SceneRow:
    block = np.zeros((size, size), bool)
    bh, bw = rng.integers(5, 9), rng.integers(6, 11)
    r0 = rng.integers(size // 2 - bh // 2 - 3, size // 2 - bh // 2 + 3)
    c0 = rng.integers(size // 2 - bw // 2 - 3, size // 2 - bw // 2 + 3)
    block[r0:r0 + bh, c0:c0 + bw] = True
    c_start = int(np.clip(c0 + bw // 2 + rng.integers(-2, 3), 1, size - 2))
    c_goal = int(np.clip(c0 + bw // 2 + rng.integers(-2, 3), 1, size - 2))
    start, goal = (size - 1, c_start, 2), (0, c_goal)  # orientation 2 points up
    path = cheapest_path(true_cost(block), start, goal, lattice)
    noise = rng.normal(0.0, 0.02, (size, size))
    hmax = -0.8 * block + noise
    feats = np.stack([hmax, hmax - 0.05, hmax - 0.02, np.abs(noise) + 0.05 * block,
                      np.full((size, size), 3.0) + rng.normal(0, 0.1, (size, size)),
                      np.ones((size, size)), np.zeros((size, size)),
                      # depth and ray below ground (and their max) left empty: these scenes
                      # show their pits in the heights alone, so that an untrained network
                      # does not see them
                      np.zeros((size, size)), np.zeros((size, size)),
                      np.zeros((size, size))]).astype(np.float32)
    assert feats.shape[0] == len(CHANNELS)
    traj = np.column_stack([path[:, 1] + 0.5, path[:, 0] + 0.5, np.arange(len(path)) * 0.1])
    return SceneRow(
        scene_id=f"block-{k:04d}", source="synthetic", behavior="expert", derived_from=None,
        tags=["block"], split=split, t_start_ns=0, t_end_ns=10**9,
        features=feats, labels=block[None].astype(np.uint8),
        T_world_grid=np.array([[0.25, 0, 0], [0, -0.25, size * 0.25], [0, 0, 1]]), z_ref=0.0,
        trajectory=traj, lattice_path=path, start=start, goal=goal,
        quality={"observed_fraction": 1.0})


def lane_scene(rng: np.random.Generator, k: int, size: int, split: str,
               lattice: Lattice) -> SceneRow:
    rows = np.arange(size)
    centre = (size / 2 + rng.uniform(-3, 3) + rng.uniform(5, 9) * np.sin(
        2 * np.pi * rows / rng.uniform(30, 44) + rng.uniform(0, 2 * np.pi)))
    cols = np.arange(size)[None, :]
    lane = np.abs(cols - centre[:, None]) <= 2.0
    cost = 1.0 + 9.0 * ~lane
    start = (size - 1, int(np.clip(round(centre[-1]), 0, size - 1)), 2)
    goal = (0, int(np.clip(round(centre[0]), 0, size - 1)))
    path = cheapest_path(cost, start, goal, lattice)
    noise = rng.normal(0.0, 0.02, (size, size))
    grass = ~lane
    hmax = 0.25 * grass + noise
    feats = np.stack([hmax, noise - 0.02, hmax / 2, 0.08 * grass + np.abs(noise),
                      np.full((size, size), 3.0) + rng.normal(0, 0.1, (size, size)),
                      np.ones((size, size)), np.zeros((size, size)),
                      np.zeros((size, size)), np.zeros((size, size)),
                      np.zeros((size, size))]).astype(np.float32)
    traj = np.column_stack([path[:, 1] + 0.5, path[:, 0] + 0.5, np.arange(len(path)) * 0.1])
    return SceneRow(
        scene_id=f"lane-{k:04d}", source="synthetic", behavior="expert", derived_from=None,
        tags=["lane"], split=split, t_start_ns=0, t_end_ns=10**9,
        features=feats, labels=np.zeros((1, size, size), np.uint8),
        T_world_grid=np.array([[0.25, 0, 0], [0, -0.25, size * 0.25], [0, 0, 1]]), z_ref=0.0,
        trajectory=traj, lattice_path=path, start=start, goal=goal,
        quality={"observed_fraction": 1.0})


def write_block_dataset(out: Path, *, n_train: int, n_test: int, n_val: int = 0,
                        size: int = 32, seed: int = 0, kind: str = "block") -> Path:
    lattice = Lattice.kinematic()
    rng = np.random.default_rng(seed)
    make = {"block": block_scene, "lane": lane_scene}[kind]
    splits = ["train"] * n_train + ["test"] * n_test + ["val"] * n_val  # val last: the same
    rows = [make(rng, k, size, s, lattice) for k, s in enumerate(splits)]  # train and test
    write_dataset(out, rows, channels=list(CHANNELS), labels=LABELS, lattice=lattice,
                  resolution=0.25, provenance={"made_by": "tests/irl_scenes.py"})
    return out
