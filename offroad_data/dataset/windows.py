"""Scene windows: heading-up 100 x 100 grids at 0.25 m cut along the driven trajectory.

Every ``spacing`` metres of travel a window is anchored where the vehicle is (the cutter of
``offroad_data.dataset.scenes`` does this while the bag is mapped): it faces the vehicle's
heading (up on the picture), the vehicle enters it ``entry_margin`` metres above the
middle of its bottom edge, and it reaches ``size * resolution`` metres ahead. The trajectory
piece is the run of the path inside the grid that holds the anchor: from where it enters
(through the bottom edge, just behind the anchor) to where it first leaves; the start is its
first point (with the heading), the goal its last. ``T_world_grid`` maps continuous grid
coordinates (col, row, 1) to world (x, y, 1); cell [r, c] covers col in [c, c + 1) and row in
[r, r + 1), row 0 at the top (ahead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offroad_data.errors import OffroadDataError


@dataclass(frozen=True)
class WindowConfig:
    size: int = 100  # cells a side
    resolution: float = 0.25  # metres a cell
    spacing: float = 5.0  # metres of travel between window anchors
    entry_margin: float = 1.0  # metres between the entry point and the bottom edge
    min_length: float = 5.0  # metres of path a window needs inside it

    def __post_init__(self) -> None:
        if self.size < 2 or not (self.resolution > 0 and self.spacing > 0):
            raise OffroadDataError(f"windows need size >= 2 and resolution, spacing > 0, got "
                                   f"{self.size}, {self.resolution}, {self.spacing}")
        if not 0 <= self.entry_margin < self.size * self.resolution or self.min_length < 0:
            raise OffroadDataError("entry_margin must lie inside the window and min_length "
                                   "must be >= 0")


def window_transform(entry_xy: np.ndarray, heading: float, cfg: WindowConfig) -> np.ndarray:
    """T_world_grid of a heading-up window entered at ``entry_xy`` with ``heading``."""
    res, n = cfg.resolution, cfg.size
    fwd = np.array([np.cos(heading), np.sin(heading)])
    right = np.array([fwd[1], -fwd[0]])
    # (col, row) = (n / 2, n - margin / res) is the entry point; row grows backwards.
    origin = entry_xy - (n / 2) * res * right + (n * res - cfg.entry_margin) * fwd
    return np.array([[res * right[0], -res * fwd[0], origin[0]],
                     [res * right[1], -res * fwd[1], origin[1]],
                     [0.0, 0.0, 1.0]])


def world_to_grid(T: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """World (N, 2) -> continuous grid (N, 2) as (col, row)."""
    inv = np.linalg.inv(T)
    xy = np.asarray(xy, dtype=np.float64)
    return xy @ inv[:2, :2].T + inv[:2, 2]


def grid_to_world(T: np.ndarray, colrow: np.ndarray) -> np.ndarray:
    """Continuous grid (N, 2) as (col, row) -> world (N, 2)."""
    colrow = np.asarray(colrow, dtype=np.float64)
    return colrow @ T[:2, :2].T + T[:2, 2]


def cell_centers_world(T: np.ndarray, size: int) -> np.ndarray:
    """World (size * size, 2) of every cell centre, row-major."""
    rr, cc = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
    return grid_to_world(T, np.stack([cc.ravel(), rr.ravel()], 1))


def inside_run(grid_xy: np.ndarray, k: int, size: int) -> tuple[int, int] | None:
    """First and last index of the run of path points inside the grid that holds point k."""
    g = grid_xy
    inside = (g[:, 0] >= 0) & (g[:, 0] < size) & (g[:, 1] >= 0) & (g[:, 1] < size)
    if not inside[k]:
        return None
    outside = np.flatnonzero(~inside)
    before = outside[outside < k]
    after = outside[outside > k]
    first = int(before[-1]) + 1 if len(before) else 0
    last = int(after[0]) - 1 if len(after) else len(inside) - 1
    return first, last
