"""Scene labels: obstacle masks detected in the LiDAR map, and the simulator's true masks.

``negative_obstacle`` and ``road`` come from the LiDAR alone: the road detector and the
negative-obstacle detector on the drive's height map (``offroad_data.mapping.road``: a pit is
a negative obstacle on the detected road, and part of it). Where a bag has simulator ground
truth beside it, ``negative_obstacle_truth``, ``positive_obstacle_truth``, ``road_truth`` and
``cost_truth`` are the truth's world grids read at each scene's cell centres, moved by the
offset between the true and the estimated pose (the map sits where GNSS put it, a slowly
drifting bias away from the truth).

``cost_truth`` holds the simulator's hidden true cost c (``offroad_data.sim.cost``) in one
byte, order kept: 0 where the truth grid does not reach, else 1 + round(40 ln c) (c >= 1),
up to 255; ``decode_cost`` gives c back to within 1.3 %.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from offroad_data.dataset.windows import cell_centers_world
from offroad_data.groundtruth import Truth

DETECTED_LABEL = "negative_obstacle"  # from the LiDAR (offroad_data.mapping.negobs, .road)
ROAD_LABEL = "road"  # the road the LiDAR shows (offroad_data.mapping.road)
DETECTED_LABELS = (DETECTED_LABEL, ROAD_LABEL)
LABEL_PREFIX = "label:"  # a label's mask as a network's input channel, "label:road"
TRUTH_LABELS = ("negative_obstacle_truth", "positive_obstacle_truth", "road_truth",
                "cost_truth")
COST_LABEL = "cost_truth"
_COST_SCALE = 40.0


def encode_cost(cost: np.ndarray) -> np.ndarray:
    """The true cost (>= 1) in one byte: 1 + round(40 ln c), at most 255 (0 = unknown)."""
    c = np.maximum(np.asarray(cost, np.float64), 1.0)
    return np.clip(1 + np.round(_COST_SCALE * np.log(c)), 1, 255).astype(np.uint8)


def decode_cost(code: np.ndarray) -> np.ndarray:
    """The true cost of ``encode_cost``'s bytes; NaN where 0 (unknown)."""
    q = np.asarray(code, np.float64)
    return np.where(q > 0, np.exp((q - 1) / _COST_SCALE), np.nan)


@dataclass(frozen=True)
class TruthLabels:
    """A bag's truth as label grids (the TRUTH_LABELS': negative, positive and road masks,
    the encoded true cost) on the truth's grid ``T_grid``, and the offset that moves them
    onto the bag's map: true minus estimated base_link position (``diff``) at the sweeps'
    stamps ``t_ns``. The estimated map sits where GNSS put it, a slowly drifting bias away
    from the truth; truth labels are moved by this offset so that they land on the mapped
    features."""

    T_grid: np.ndarray
    grids: list[np.ndarray]
    t_ns: np.ndarray
    diff: np.ndarray  # (N, 2) metres

    @classmethod
    def of(cls, truth: Truth, result: Any) -> TruthLabels:
        """From a bag's truth and its mapping result (``MapResult``: the estimated poses)."""
        poses = truth.poses
        t = np.array([r.stamp_ns for r in result.records], dtype=np.float64)
        est = np.array([r.pose[:2, 3] for r in result.records])
        tt = poses["t_ns"].to_numpy(dtype=np.float64)
        true = np.stack([np.interp(t, tt, poses["x"]), np.interp(t, tt, poses["y"])], 1)
        g = truth.grids
        grids = [g["negative_obstacles"], g["positive_obstacles"], g["road"],
                 encode_cost(g["true_cost"])]
        return cls(truth.T_world_grid, grids, t, true - est)

    def offset(self, t_ns: float) -> np.ndarray:
        """(dx, dy) at time ``t_ns``, interpolated between the sweeps."""
        return np.array([np.interp(t_ns, self.t_ns, self.diff[:, 0]),
                         np.interp(t_ns, self.t_ns, self.diff[:, 1])])

    def sample(self, T: np.ndarray, size: int, t_ns: float) -> np.ndarray:
        """The grids read at a window's cell centres (``T``: its T_world_grid), moved by the
        offset at ``t_ns``: (L, size, size) uint8."""
        off = self.offset(t_ns)
        return np.stack([sample_mask(g, self.T_grid, T, size, off) for g in self.grids])


def sample_mask(mask: np.ndarray, T_mask: np.ndarray, T: np.ndarray, size: int,
                offset: np.ndarray | None = None) -> np.ndarray:
    """A world-grid mask (or byte grid) read at a window's cell centres (nearest cell),
    (size, size) uint8; 0 beyond the grid."""
    xy = cell_centers_world(T, size)
    if offset is not None:
        xy = xy + offset
    return read_grid(mask, T_mask, xy).astype(np.uint8).reshape(size, size)


def read_grid(grid: np.ndarray, T_grid: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """A world grid (its T_world_grid ``T_grid``) read at world points (N, 2), nearest cell,
    (N,) of its dtype; 0 beyond the grid."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    col = np.floor((xy[:, 0] - T_grid[0, 2]) / T_grid[0, 0]).astype(int)
    row = np.floor((xy[:, 1] - T_grid[1, 2]) / T_grid[1, 1]).astype(int)
    h, w = grid.shape
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.zeros(len(xy), grid.dtype)
    out[ok] = grid[row[ok], col[ok]]
    return out


def scene_labels(T: np.ndarray, size: int, t_enter_ns: int,
                 detected: tuple[list[np.ndarray], np.ndarray],
                 truth: TruthLabels | None) -> np.ndarray:
    """The label masks (L, size, size) uint8 of a scene: the detected masks (``detected``:
    the DETECTED_LABELS' grids and their T_world_grid), then the truth's where given."""
    masks, t_mask = detected
    layers = [sample_mask(m, t_mask, T, size) for m in masks]
    if truth is not None:
        layers += list(truth.sample(T, size, t_enter_ns))
    return np.stack(layers).astype(np.uint8)
