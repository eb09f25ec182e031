"""Negative obstacles (pits, potholes, ditch pieces) detected in the height map.

A LiDAR sees into a pit past its rim: the far wall and the floor return points well below
the surrounding ground, while the part behind the rim stays in shadow. The detector marks
cells whose lowest return lies ``depth`` metres below the local ground (the median of the
cells' mean heights over ``ground_window`` metres, unobserved cells filled from their
nearest observed neighbour), keeps connected groups of at least ``min_cells`` cells that reach
``min_depth`` somewhere, and looks only within ``path_distance`` metres of the driven path,
where the map is dense enough to tell a pit from noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from offroad_data.errors import OffroadDataError
from offroad_data.mapping.median import median_filter


@dataclass(frozen=True)
class DetectorConfig:
    depth: float = 0.15  # metres below the local ground for a cell to count
    min_depth: float = 0.2  # a detection must reach this somewhere
    min_cells: int = 3
    min_points: int = 2  # cells with fewer returns are not trusted
    ground_window: float = 4.25  # metres
    path_distance: float = 6.0  # metres

    def __post_init__(self) -> None:
        for name in ("depth", "min_depth"):
            if getattr(self, name) < 0:
                raise OffroadDataError(f"{name} must not be negative, got {getattr(self, name)}")
        for name in ("min_cells", "min_points"):
            if getattr(self, name) < 1:
                raise OffroadDataError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("ground_window", "path_distance"):
            if getattr(self, name) <= 0:
                raise OffroadDataError(f"{name} must be > 0, got {getattr(self, name)}")


def detect_negative_obstacles(grids: dict[str, np.ndarray], T: np.ndarray, path_xy: np.ndarray,
                              config: DetectorConfig | None = None) -> np.ndarray:
    """uint8 mask on the height map's grid (1: negative obstacle), from its channels."""
    cfg = config or DetectorConfig()
    res = float(T[0, 0])
    obs = grids["observed"].astype(bool)
    if not obs.any():
        return np.zeros(obs.shape, np.uint8)
    idx = ndimage.distance_transform_edt(~obs, return_distances=False, return_indices=True)
    ref = np.where(obs, grids["mean"], 0.0)[idx[0], idx[1]]
    # The ground is smooth: estimate it on every second cell (a tenth of the work), then spread.
    size = max(3, int(round(cfg.ground_window / (2 * res))) | 1)
    coarse = median_filter(ref[::2, ::2], size)
    ground = np.repeat(np.repeat(coarse, 2, axis=0), 2, axis=1)[: obs.shape[0], : obs.shape[1]]
    depth = np.where(obs, ground - np.nan_to_num(grids["min"], nan=0.0), 0.0)
    low = obs & (depth > cfg.depth) & (grids["count"] >= cfg.min_points)
    h, w = obs.shape
    col = ((path_xy[:, 0] - T[0, 2]) / T[0, 0]).astype(int)
    row = ((path_xy[:, 1] - T[1, 2]) / T[1, 1]).astype(int)
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    on_path = np.zeros(obs.shape, bool)
    on_path[row[ok], col[ok]] = True
    near = ndimage.distance_transform_edt(~on_path) * res < cfg.path_distance
    labels, n = ndimage.label(low & near, structure=np.ones((3, 3)))
    out = np.zeros(obs.shape, np.uint8)
    if n == 0:
        return out
    cells = ndimage.sum(np.ones(obs.shape), labels, index=np.arange(1, n + 1))
    deepest = ndimage.maximum(depth, labels, index=np.arange(1, n + 1))
    keep = np.flatnonzero((cells >= cfg.min_cells) & (deepest >= cfg.min_depth)) + 1
    out[np.isin(labels, keep)] = 1
    return out
