"""The road detected in the height map, and the negative obstacles on it.

A graded dirt road is smoother than the ground beside it: over a window of about a metre its
cells' mean heights lie on a plane to within a few millimetres (the road's crown curves too
gently to show), while the verge's rough ground and the kink where the road surface meets
its shoulder depart from any plane by two to four times as much. The detector fits a plane
to the mean heights of every ``window_m`` square (least squares, observed cells only) and
takes the RMS residual as the cell's roughness. The driven line sets the scale: a cell is
smooth where its roughness (median over 3 x 3 cells) is below ``max_roughness_ratio`` times
the median roughness along the driven line, which is road. The road is the smooth area
connected to the driven line, opened by ``opening_cells`` (no thin tongues along the edge),
its holes filled, and grown by ``grow_m`` (the plane window straddles the edge, so the smooth
area stops short of it by about half a window). Optionally (``continuity_reach_m`` > 0) it
then grows by height continuity into the road seen only from afar, which the plane fit finds
no smoother than the verge (``grow_by_height``).

A pit is a negative obstacle on that road: a group of the negative-obstacle detector's mask
(``offroad_data.mapping.negobs``) within ``pit_gap_m`` of the road. Those groups are the
``negative_obstacle`` label and part of the road (they lie in its surface, and the rough rim
between a pit and the smooth road is closed up to ``pit_gap_m`` round each); groups farther
off (dips beside trees and rocks, half-seen hollows of the verge) are not pits of the road.
This one definition serves the scene tags, ``offroad-data split`` and ``offroad-data synth``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from offroad_data.errors import OffroadDataError


@dataclass(frozen=True)
class RoadDetectorConfig:
    """The ``[build.road]`` section."""

    window_m: float = 1.25  # the plane-fit window (5 cells at 0.25 m)
    max_roughness_ratio: float = 1.5  # smooth: below this times the driven line's median
    min_points: int = 2  # cells with fewer returns are not used in the fit
    opening_cells: int = 2
    grow_m: float = 0.5
    pit_gap_m: float = 0.5  # a negative obstacle this near the road is on it
    # growth by height continuity (off at 0): how far past the smooth area the road may grow
    # cell by cell into observed cells whose mean height lies within ``continuity_tolerance_m``
    # of the plane through the road cells round them (``continuity_window_m`` square) and whose
    # roughness is below ``continuity_max_roughness_ratio`` times the driven line's median
    continuity_reach_m: float = 0.0
    continuity_window_m: float = 2.25
    continuity_tolerance_m: float = 0.015
    continuity_max_roughness_ratio: float = 2.5

    def __post_init__(self) -> None:
        for name in ("window_m", "max_roughness_ratio", "continuity_window_m",
                     "continuity_tolerance_m", "continuity_max_roughness_ratio"):
            if getattr(self, name) <= 0:
                raise OffroadDataError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("grow_m", "pit_gap_m", "continuity_reach_m"):
            if getattr(self, name) < 0:
                raise OffroadDataError(f"{name} must not be negative, got {getattr(self, name)}")
        for name in ("min_points", "opening_cells"):
            if getattr(self, name) < 0 or (name == "min_points" and self.min_points < 1):
                raise OffroadDataError(f"{name} must be at least "
                                       f"{1 if name == 'min_points' else 0}, got "
                                       f"{getattr(self, name)}")


def _box(a: np.ndarray, k: int) -> np.ndarray:
    return ndimage.uniform_filter(a, k, mode="constant")


def _planes(z: np.ndarray, w: np.ndarray, k: int, min_cells: int, rr: np.ndarray,
            cc: np.ndarray) -> tuple[np.ndarray, ...]:
    """The least-squares plane z = mz + b (col - mx) + c (row - my) through the cells of each
    k x k window (weights ``w`` 0 or 1; ``rr``, ``cc`` the cells' rows and columns): ``ok``
    where the window holds at least ``min_cells`` cells not all on one line, the weight
    ``n`` (the share of the window's cells; 1 where not ok), mx, my, mz, b, c, and the
    covariances sxz, syz a residual needs."""
    n = _box(w, k)
    ok = n * k * k >= min_cells
    n = np.where(ok, n, 1.0)
    mx, my, mz = _box(w * cc, k) / n, _box(w * rr, k) / n, _box(w * z, k) / n
    sxx = _box(w * cc * cc, k) / n - mx * mx
    syy = _box(w * rr * rr, k) / n - my * my
    sxy = _box(w * cc * rr, k) / n - mx * my
    sxz = _box(w * cc * z, k) / n - mx * mz
    syz = _box(w * rr * z, k) / n - my * mz
    det = sxx * syy - sxy * sxy
    ok &= det > 1e-6  # cells on one line: no plane
    det = np.where(ok, det, 1.0)
    b = (syy * sxz - sxy * syz) / det
    c = (sxx * syz - sxy * sxz) / det
    return ok, n, mx, my, mz, b, c, sxz, syz


def plane_roughness(z: np.ndarray, weight: np.ndarray, k: int) -> np.ndarray:
    """RMS residual of the least-squares plane through the cells of each k x k window
    (weights 0 or 1), per cell; +inf where the window holds too few cells to fit a plane."""
    w = weight.astype(np.float64)
    z = np.where(w > 0, z - (z[w > 0].mean() if (w > 0).any() else 0.0), 0.0)
    h, wd = z.shape
    rr, cc = np.mgrid[0:h, 0:wd].astype(np.float64)
    # at least four cells: a plane and one residual
    ok, n, _, _, mz, b, c, sxz, syz = _planes(z, w, k, 4, rr, cc)
    szz = _box(w * z * z, k) / n - mz * mz
    return np.where(ok, np.sqrt(np.maximum(szz - b * sxz - c * syz, 0.0)), np.inf)


def path_cells(path_xy: np.ndarray, T: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Boolean mask of the grid cells the path's points fall in."""
    col = np.floor((path_xy[:, 0] - T[0, 2]) / T[0, 0]).astype(int)
    row = np.floor((path_xy[:, 1] - T[1, 2]) / T[1, 1]).astype(int)
    ok = (col >= 0) & (col < shape[1]) & (row >= 0) & (row < shape[0])
    out = np.zeros(shape, bool)
    out[row[ok], col[ok]] = True
    return out


def detect_road(grids: dict[str, np.ndarray], T: np.ndarray, path_xy: np.ndarray,
                config: RoadDetectorConfig | None = None) -> np.ndarray:
    """Boolean mask of the road surface on the height map's grid (module docstring), from
    its ``mean``, ``count`` and ``observed`` channels and the driven path (world x, y)."""
    cfg = config or RoadDetectorConfig()
    res = abs(float(T[0, 0]))
    obs = grids["observed"].astype(bool) & (grids["count"] >= cfg.min_points)
    on_path = path_cells(path_xy, T, obs.shape)
    if not obs.any() or not on_path.any():
        return np.zeros(obs.shape, bool)
    k = max(3, int(round(cfg.window_m / res)) | 1)
    rough = ndimage.median_filter(plane_roughness(np.nan_to_num(grids["mean"]), obs, k), 3)
    seen = on_path & np.isfinite(rough)
    if not seen.any():
        return np.zeros(obs.shape, bool)
    smooth = rough < cfg.max_roughness_ratio * float(np.median(rough[seen]))
    road = _touching(smooth, on_path)
    if cfg.opening_cells:
        road = _touching(ndimage.binary_opening(road, iterations=cfg.opening_cells), on_path)
    road = ndimage.binary_fill_holes(road)
    grow = int(round(cfg.grow_m / res))
    road = ndimage.binary_dilation(road, iterations=grow) if grow and road.any() else road
    steps = int(round(cfg.continuity_reach_m / res))
    if steps and road.any():
        ok = obs & (rough < cfg.continuity_max_roughness_ratio * float(np.median(rough[seen])))
        k = max(3, int(round(cfg.continuity_window_m / res)) | 1)
        road = grow_by_height(road, np.nan_to_num(grids["mean"]), ok, k,
                              cfg.continuity_tolerance_m, steps)
    return road


def grow_by_height(road: np.ndarray, z: np.ndarray, candidate: np.ndarray, k: int,
                   tolerance: float, steps: int, min_support: int = 8) -> np.ndarray:
    """``road`` grown by up to ``steps`` cells: each step adds the ``candidate`` cells next to
    it whose height ``z`` lies within ``tolerance`` of the least-squares plane through the
    road cells of the k x k window round them (at least ``min_support`` of them). Far from the
    sensor the LiDAR's rings cross the road in strips too sparse for a roughness to tell road
    from verge, but the road's surface still continues the road's plane, and the verge
    leaves it (its rise past the shoulder)."""
    road = road.copy()
    h, w = road.shape
    rr, cc = np.mgrid[0:h, 0:w].astype(np.float64)
    for _ in range(steps):
        front = ndimage.binary_dilation(road) & ~road & candidate
        if not front.any():
            break
        wt = (road & candidate).astype(np.float64)
        ok, _, mx, my, mz, b, c, _, _ = _planes(z, wt, k, min_support, rr, cc)
        add = front & ok & (np.abs(z - (mz + b * (cc - mx) + c * (rr - my))) < tolerance)
        if not add.any():
            break
        road |= add
    return road


def pits_on_road(negative: np.ndarray, road: np.ndarray, resolution: float,
                 config: RoadDetectorConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(the groups of ``negative`` within ``pit_gap_m`` of ``road``, the road with them)."""
    cfg = config or RoadDetectorConfig()
    negative = negative.astype(bool)
    if not negative.any() or not road.any():
        return np.zeros(negative.shape, bool), road.astype(bool)
    near = ndimage.distance_transform_edt(~road) * resolution <= cfg.pit_gap_m + 1e-9
    pits = _touching(negative, near)
    if not pits.any():
        return pits, road.astype(bool)
    # the rough rim between a pit and the smooth road is road too: close the gaps of up to
    # pit_gap_m round each pit (and only there), then fill what the pit and road enclose
    gap = max(1, int(np.ceil(cfg.pit_gap_m / resolution)))
    grown = road | pits
    closed = ndimage.binary_erosion(ndimage.binary_dilation(grown, iterations=gap),
                                    iterations=gap, border_value=1)
    by_pit = ndimage.binary_dilation(pits, iterations=2 * gap)
    return pits, ndimage.binary_fill_holes(grown | (closed & by_pit))


def _touching(mask: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """The 8-connected groups of ``mask`` that hold a cell of ``seed``."""
    groups, n = ndimage.label(mask, structure=np.ones((3, 3)))
    if n == 0:
        return np.zeros(mask.shape, bool)
    keep = np.zeros(n + 1, bool)
    keep[np.unique(groups[seed & mask])] = True
    keep[0] = False
    return keep[groups]
