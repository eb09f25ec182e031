"""A whole drive's map as one north-up grid of the scene channels and the detected labels.

A scene's window is cut from the height map and its channels computed on the window
(``scenes.features_from_map``); here the same channels (``scenes.channels_of_samples``, one
definition) are computed once on the grid of everything mapped (``HeightMap.to_grid``: row 0
at the north edge, 0.25 m cells), for ``offroad-irl costmap``. What differs from a window,
and why:

- heights are relative to the driven trajectory's height at its nearest point to each cell
  (a window's are relative to the vehicle's height where it entered the window: on a whole
  drive there is no one such height);
- the local ground and the filling of unobserved cells see the whole map, not one window
  (they differ only within a few metres of a window's edge);
- the grid is north-up, where the windows are heading-up (the channels are per cell and do
  not turn with the grid; the network sees the same terrain turned).

The detected labels are the build's own (``build.detected_masks``), on the same grid, so
``label:road`` and ``label:negative_obstacle`` are what a dataset of the drive holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from offroad_data.dataset.labels import DETECTED_LABELS, LABEL_PREFIX, TruthLabels, read_grid
from offroad_data.dataset.scenes import CHANNELS, GROUND_WINDOW_M, channels_of_samples
from offroad_data.groundtruth import Truth

if TYPE_CHECKING:
    from offroad_data.dataset.build import BuildConfig
    from offroad_data.mapping.chain import MapResult
    from offroad_data.mapping.poses import Datum

@dataclass
class DriveMap:
    """The channels of a whole drive on one north-up grid."""

    channels: dict[str, np.ndarray]  # name -> (H, W) float32: CHANNELS, then label:<name>
    T_world_grid: np.ndarray  # (3, 3): (col, row, 1) -> world (x, y, 1), ENU metres
    seen: np.ndarray  # (H, W) bool: a return in the cell, or a ray passed over it
    trajectory: np.ndarray  # (K, 3) world x, y, z of base_link along the drive
    t_ns: np.ndarray  # (K,) int64, the trajectory's stamps
    nearest: np.ndarray  # (H, W) int: each cell's nearest trajectory sample
    distance: np.ndarray  # (H, W) metres from each cell's centre to that sample
    datum: Datum | None  # the ENU origin (lat, lon, alt), None where the drive had no fix
    resolution: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.seen.shape

    def stack(self, names: list[str]) -> np.ndarray:
        """(C, H, W) float32 of the named channels, in that order (KeyError for a name the
        map does not hold: ``missing`` says which)."""
        return np.stack([self.channels[n] for n in names]).astype(np.float32, copy=False)

    def missing(self, names: list[str]) -> list[str]:
        return [n for n in names if n not in self.channels]

    def cell_centres(self) -> np.ndarray:
        """(H, W, 2) world x, y of every cell's centre."""
        h, w = self.shape
        rr, cc = np.mgrid[0:h, 0:w]
        pts = np.stack([cc.ravel() + 0.5, rr.ravel() + 0.5, np.ones(h * w)])
        return (self.T_world_grid @ pts)[:2].T.reshape(h, w, 2)


def drive_map(result: MapResult, cfg: BuildConfig) -> DriveMap:
    """The CHANNELS and the detected labels of a mapped drive over its whole map."""
    from offroad_data.dataset.build import detected_masks

    grids, T = result.heightmap.to_grid()
    h, w = grids["observed"].shape
    res = abs(float(T[0, 0]))
    t_ns, traj = result.dense_trajectory(0.2)
    map_ = DriveMap({}, T, np.zeros((h, w), bool), traj, t_ns, np.zeros((h, w), np.int64),
                    np.zeros((h, w)), result.datum, res)
    map_.distance, map_.nearest = _nearest(traj[:, :2], map_.cell_centres())
    z_ref = traj[map_.nearest, 2]
    feats = channels_of_samples(grids, (h, w), z_ref, round(GROUND_WINDOW_M / res))
    map_.channels = {name: feats[k] for k, name in enumerate(CHANNELS)}
    masks = detected_masks(grids, T, traj[:, :2], cfg)
    for name, mask in zip(DETECTED_LABELS, masks, strict=True):
        map_.channels[LABEL_PREFIX + name] = (mask > 0).astype(np.float32)
    map_.seen = (grids["observed"] > 0) | (grids["pass_count"] > 0)
    return map_


def _nearest(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance to and index of the nearest of ``points`` (K, 2) for each cell (H, W, 2)."""
    d, i = cKDTree(points).query(cells.reshape(-1, 2), workers=-1)
    return d.reshape(cells.shape[:2]), i.reshape(cells.shape[:2])


def truth_on_map(truth: Truth, result: MapResult, map_: DriveMap) -> dict[str, np.ndarray]:
    """The simulator's true masks of a bag's truth on the drive map's grid: ``negative``,
    ``positive`` and ``road`` (H, W) bool, each cell moved by the offset between the true
    and the estimated pose at the time of its nearest trajectory sample (as a scene's truth
    labels are: ``labels.TruthLabels``)."""
    labels = TruthLabels.of(truth, result)
    T_truth, grids = labels.T_grid, labels.grids
    # the offset drifts slowly: at the trajectory's samples, then per cell by its nearest
    at = np.array([labels.offset(float(t)) for t in map_.t_ns])
    xy = map_.cell_centres() + at[map_.nearest]
    h, w = map_.shape
    out = {}
    for name, grid in zip(("negative", "positive", "road"), grids[:3], strict=True):
        out[name] = read_grid(grid, T_truth, xy).reshape(h, w) > 0
    return out

