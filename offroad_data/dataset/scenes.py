"""Scenes: windows cut from the height map along the drive, with the expert's demonstration.

While the bag is mapped, a window is anchored at the scan where the vehicle has travelled
``spacing`` metres since the last anchor; its features are sampled from the height map as it
is at that moment (what the vehicle had seen on entering, an online planner's view), or from
the finished map with ``map_mode = "full"``. After the drive, each window gets the piece of the
dense trajectory inside it and that piece's projection onto the lattice.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from offroad_data.choices import MAP_MODES
from offroad_data.dataset.windows import (
    WindowConfig,
    cell_centers_world,
    inside_run,
    window_transform,
    world_to_grid,
)
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice
from offroad_data.mapping.heightmap import HeightMap
from offroad_data.mapping.median import median_filter
from offroad_data.projection import decimate, distance_to_polyline, project_to_lattice

# Feature channels of a scene, in order. Heights are relative to the scene's z_ref; cells
# without returns hold 0 in every channel but `observed`. The last three show negative
# obstacles from LiDAR alone (docs/dataset.md): how far the lowest return of a cell lies
# below the local ground, how far below it a ray passed over the cell, and the larger of
# the two (a pit's floor is seen where its near part is only passed over: the two are
# evidence of the same pit in different cells).
CHANNELS = ("max_height", "min_height", "mean_height", "roughness", "log_density", "observed",
            "free_space", "depth_below_ground", "ray_below_ground", "below_ground")
GROUND_WINDOW_M = 4.0  # the local ground: median of the window's mean heights over this


if TYPE_CHECKING:  # the mapping chain (open3d) is not needed to describe a scene
    from offroad_data.mapping.chain import MapResult, ScanRecord



@dataclass(frozen=True)
class SceneConfig:
    windows: WindowConfig = field(default_factory=WindowConfig)
    map_mode: str = "online"  # one of MAP_MODES

    def __post_init__(self) -> None:
        if self.map_mode not in MAP_MODES:
            raise OffroadDataError(f"map_mode must be one of {', '.join(MAP_MODES)}, got "
                                   f"{self.map_mode!r}")


@dataclass
class Scene:
    """One scene; arrays indexed [channel, row, col]."""

    index: int
    t_enter_ns: int
    t_leave_ns: int
    T_world_grid: np.ndarray  # (3, 3)
    z_ref: float  # metres, the ground under the vehicle at entry
    features: np.ndarray  # (C, H, W) float32
    trajectory: np.ndarray  # (K, 3): col, row (continuous grid coordinates), t (s from entry)
    lattice_path: np.ndarray  # (L, 3): row, col, orientation
    start: tuple[int, int, int]
    goal: tuple[int, int]
    quality: dict[str, float]


def features_from_map(hm: HeightMap, T: np.ndarray, size: int, z_ref: float) -> np.ndarray:
    """The CHANNELS of a window sampled from the height map: (C, size, size) float32."""
    return channels_of_samples(hm.sample(cell_centers_world(T, size)), (size, size), z_ref,
                               round(GROUND_WINDOW_M / float(np.hypot(T[0, 0], T[1, 0]))))


def channels_of_samples(s: dict[str, np.ndarray], shape: tuple[int, int],
                        z_ref: float | np.ndarray, ground_cells: int) -> np.ndarray:
    """The CHANNELS (C, H, W) float32 of height-map samples ``s`` (``HeightMap.sample`` or
    ``to_grid``: one value per cell of an H x W grid) with heights relative to ``z_ref`` (a
    number, or one per cell) and the local ground over ``ground_cells`` cells: one
    definition for a scene's window and for a whole drive's map."""
    s = {k: np.asarray(v).reshape(-1) for k, v in s.items()}
    z_ref = np.asarray(z_ref, np.float64).reshape(-1) if np.ndim(z_ref) else float(z_ref)
    obs = s["observed"].astype(bool)

    def rel(a: np.ndarray) -> np.ndarray:
        return np.where(obs, a - z_ref, 0.0)

    passed = s["pass_count"] > 0
    free = passed & ~obs
    ground = local_ground(s["mean"].reshape(shape), obs.reshape(shape), ground_cells).ravel()
    depth = np.where(obs, np.maximum(ground - s["min"], 0.0), 0.0)
    ray = np.where(passed, np.maximum(ground - np.nan_to_num(s["pass_min"], nan=np.inf), 0.0),
                   0.0)
    chans = [rel(s["max"]), rel(s["min"]), rel(s["mean"]), np.where(obs, s["std"], 0.0),
             np.log1p(s["count"]), obs.astype(np.float32), free.astype(np.float32), depth, ray,
             np.maximum(depth, ray)]
    return np.stack([c.reshape(shape) for c in chans]).astype(np.float32)


def local_ground(mean: np.ndarray, observed: np.ndarray, window: int) -> np.ndarray:
    """The ground height of every cell: the median of the mean heights over ``window``
    cells, unobserved cells taking their nearest observed cell's (0 where nothing is)."""
    if not observed.any():
        return np.zeros(mean.shape)
    filled = np.where(observed, mean, 0.0)
    if not observed.all():
        idx = ndimage.distance_transform_edt(~observed, return_distances=False,
                                             return_indices=True)
        filled = filled[idx[0], idx[1]]
    return median_filter(filled, max(3, int(window) | 1), mode="nearest")


class WindowCutter:
    """The ``on_scan`` callback of build_map that anchors windows and snapshots the map."""

    def __init__(self, config: SceneConfig) -> None:
        self.config = config
        self.anchors: list[tuple[int, np.ndarray, float, float]] = []  # t, T, z_ref, heading
        self.features: list[np.ndarray] = []
        self._travel = 0.0
        self._since = config.windows.spacing  # the first scan anchors a window
        self._prev: np.ndarray | None = None

    def __call__(self, rec: ScanRecord, hm: HeightMap) -> None:
        xy = rec.pose[:2, 3]
        if self._prev is not None:
            step = float(np.hypot(*(xy - self._prev)))
            self._travel += step
            self._since += step
        self._prev = xy.copy()
        if self._since < self.config.windows.spacing:
            return
        self._since = 0.0
        heading = float(np.arctan2(rec.pose[1, 0], rec.pose[0, 0]))
        T = window_transform(xy, heading, self.config.windows)
        z_ref = float(rec.pose[2, 3])
        self.anchors.append((rec.stamp_ns, T, z_ref, heading))
        if self.config.map_mode == "online":
            self.features.append(features_from_map(hm, T, self.config.windows.size, z_ref))


def assemble_scenes(result: MapResult, cutter: WindowCutter, lattice: Lattice,
                    on_skip: Callable[[str], None] | None = None) -> list[Scene]:
    """Trajectory pieces, lattice paths, start and goal for every anchored window."""
    cfg = cutter.config.windows
    n = cfg.size
    t_dense, p_dense = result.dense_trajectory()
    scenes: list[Scene] = []
    for k, (t_anchor, T, z_ref, _) in enumerate(cutter.anchors):
        g = world_to_grid(T, p_dense[:, :2])
        i = min(int(np.searchsorted(t_dense, t_anchor)), len(t_dense) - 1)
        run = inside_run(g, i, n)
        if run is None:
            _skip(on_skip, "the anchor lies outside its own window")
            continue
        first, last = run
        if first == 0 or last == len(g) - 1:
            # The recorded drive starts or ends inside: no crossing from edge to edge.
            _skip(on_skip, "the drive starts or ends inside the window")
            continue
        piece = g[first:last + 1]
        length = float(np.hypot(*np.diff(p_dense[first:last + 1, :2], axis=0).T).sum())
        if length < cfg.min_length:
            _skip(on_skip, f"less than {cfg.min_length:g} m of trajectory inside")
            continue
        try:
            path = project_to_lattice(piece, (n, n), lattice)
        except OffroadDataError as err:
            _skip(on_skip, f"no lattice projection ({err})")
            continue
        fit = distance_to_polyline(path[:, [1, 0]] + 0.5, decimate(piece[:, :2], 0.05))
        if cutter.config.map_mode == "online":
            feats = cutter.features[k]
        else:
            feats = features_from_map(result.heightmap, T, n, z_ref)
        t_rel = (t_dense[first:last + 1] - t_dense[first]) * 1e-9
        scenes.append(Scene(
            index=len(scenes), t_enter_ns=int(t_dense[first]), t_leave_ns=int(t_dense[last]),
            T_world_grid=T, z_ref=z_ref, features=feats,
            trajectory=np.column_stack([piece, t_rel]),
            lattice_path=path, start=(int(path[0, 0]), int(path[0, 1]), int(path[0, 2])),
            goal=(int(path[-1, 0]), int(path[-1, 1])),
            quality={"observed_fraction": float(feats[CHANNELS.index("observed")].mean()),
                     "lattice_fit_mean_cells": float(fit.mean()),
                     "lattice_fit_max_cells": float(fit.max()),
                     "trajectory_length_m": length},
        ))
    return scenes


def _skip(on_skip: Callable[[str], None] | None, why: str) -> None:
    if on_skip is not None:
        on_skip(why)
