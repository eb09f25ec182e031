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

from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.dataset.windows import cell_centers_world
from offroad_data.sim.truthfile import (
    has_truth,
    read_truth_grids,
    read_truth_info,
    read_truth_poses,
    truth_dir_for,
)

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


def truth_offset(bag: Path, result: Any):
    """t_ns -> (dx, dy): true minus estimated base_link position, interpolated in time.

    The estimated map sits where GNSS put it, a slowly drifting bias away from the truth;
    truth labels are moved by this offset so that they land on the mapped features.
    """
    poses = read_truth_poses(truth_dir_for(bag))
    t = np.array([r.stamp_ns for r in result.records], dtype=np.float64)
    est = np.array([r.pose[:2, 3] for r in result.records])
    tt = poses["t_ns"].to_numpy(dtype=np.float64)
    true = np.stack([np.interp(t, tt, poses["x"]), np.interp(t, tt, poses["y"])], 1)
    diff = true - est

    def at(t_ns: float) -> np.ndarray:
        return np.array([np.interp(t_ns, t, diff[:, 0]), np.interp(t_ns, t, diff[:, 1])])

    return at


def load_truth_grid(bag: Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """T_world_grid and the label grids (negative, positive, road masks, the encoded true
    cost) of a bag's truth, once."""
    folder = truth_dir_for(bag)
    info = read_truth_info(folder)
    g = read_truth_grids(folder)
    grids = [g["negative_obstacles"], g["positive_obstacles"], g["road"],
             encode_cost(g["true_cost"])]
    return np.asarray(info["grid"]["T_world_grid"]), grids


def truth_labels(truth: tuple[np.ndarray, list[np.ndarray]], T: np.ndarray, size: int,
                 offset: np.ndarray) -> np.ndarray:
    """The truth grids sampled at the window's cell centres (moved by ``offset``)."""
    tt, grids = truth
    return np.stack([sample_mask(g, tt, T, size, offset) for g in grids])


def truth_datum(bag: Path) -> tuple[float, float, float] | None:
    """The simulator's datum (lat, lon, alt) of a bag with truth, else None."""
    if not has_truth(bag):
        return None
    d = read_truth_info(truth_dir_for(bag))["datum"]
    return d["lat"], d["lon"], d["alt"]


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
                 detected: tuple[list[np.ndarray], np.ndarray], truth: Any) -> np.ndarray:
    """The label masks (L, size, size) uint8 of a scene: the detected masks (``detected``:
    the DETECTED_LABELS' grids and their T_world_grid), then the truth's (``truth`` is
    ``(load_truth_grid(bag), truth_offset(bag, result))`` or None)."""
    masks, t_mask = detected
    layers = [sample_mask(m, t_mask, T, size) for m in masks]
    if truth is not None:
        grid, offset = truth
        layers += list(truth_labels(grid, T, size, offset(t_enter_ns)))
    return np.stack(layers).astype(np.uint8)
