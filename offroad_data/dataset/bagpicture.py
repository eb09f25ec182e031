"""The picture of a bag (``offroad-data inspect BAG --png``): the LiDAR height map the mapping
stage makes from the bag's own poses (GNSS/IMU or odometry, deskewed, refined by ICP), and,
where the bag has simulator ground truth beside it, the true terrain beside it.

Both panels are north-up over the same world rectangle (the observed part of the map), so a
place is at the same pixel in each: the map first (left, or on top when the map is wider than
tall), the truth beside it. The driven path is orange (the estimated one on the map, the true
one on the truth), its start a green circle. With truth, the map is made in the truth's frame
(its datum), as ``build`` does, unless a datum is given.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from offroad_data.drawing import colorize, scale_bar, write_png
from offroad_data.errors import OffroadDataError
from offroad_data.groundtruth import Truth
from offroad_data.mapping.chain import MapConfig, build_map

MAX_SIDE = 1400  # pixels
MIN_SIDE = 700  # small maps are drawn larger (nearest cell), so the titles fit


def canvas_shape(h: int, w: int) -> tuple[float, tuple[int, int]]:
    """Pixels per map cell and the (width, height) in pixels of a panel of h x w cells."""
    scale = min(MAX_SIDE / max(h, w), max(1.0, MIN_SIDE / max(h, w)))
    return scale, (max(1, int(round(w * scale))), max(1, int(round(h * scale))))


def crop_observed(grids: dict[str, np.ndarray], T: np.ndarray, margin: int = 4
                  ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The grids cut to the observed cells' bounding box (and ``margin`` cells), and the
    T_world_grid of the cut: the map is kept in chunks, so its extent has empty borders."""
    rows, cols = np.nonzero(grids["observed"])
    if len(rows) == 0:
        raise OffroadDataError("the height map has no observed cell to draw")
    h, w = grids["observed"].shape
    r0, c0 = max(rows.min() - margin, 0), max(cols.min() - margin, 0)
    r1, c1 = min(rows.max() + 1 + margin, h), min(cols.max() + 1 + margin, w)
    shift = np.array([[1.0, 0.0, c0], [0.0, 1.0, r0], [0.0, 0.0, 1.0]])
    return {k: v[r0:r1, c0:c1] for k, v in grids.items()}, T @ shift


def height_image(grids: dict[str, np.ndarray], size: tuple[int, int]
                 ) -> tuple[np.ndarray, float, float]:
    """Colours of a north-up map's max heights (unobserved cells black), resized to ``size``
    (width, height), and the range (lo, hi) of the colour scale in metres: that of the
    ground (the cells' lowest returns, 1st to 95th percentile, and 0.5 m), so the terrain's
    shape shows and what stands above it (trees, rocks) saturates."""
    seen = grids["observed"].astype(bool) & np.isfinite(grids["max"])
    if not seen.any():
        raise OffroadDataError("the height map has no observed cell to draw")
    lo, hi = (float(v) for v in np.percentile(grids["min"][seen], [1, 95]))
    hi += 0.5
    img = colorize(np.where(seen, grids["max"], lo), lo, hi, seen)
    how = cv2.INTER_NEAREST if size[0] >= seen.shape[1] else cv2.INTER_AREA
    return cv2.resize(img, size, interpolation=how), lo, hi


def pixel_world(T: np.ndarray, scale: float, size: tuple[int, int]) -> np.ndarray:
    """World (x, y) of every pixel centre of a panel of the grid ``T`` drawn at ``scale``
    pixels a cell: (height, width, 2)."""
    w, h = size
    col, row = np.meshgrid((np.arange(w) + 0.5) / scale, (np.arange(h) + 0.5) / scale)
    return np.stack([T[0, 0] * col + T[0, 1] * row + T[0, 2],
                     T[1, 0] * col + T[1, 1] * row + T[1, 2]], axis=-1)


def to_px(T: np.ndarray, scale: float, xy: np.ndarray) -> np.ndarray:
    """Pixel (x, y) of world points on a panel of the grid ``T`` drawn at ``scale``."""
    gc = np.linalg.solve(T, np.column_stack([xy, np.ones(len(xy))]).T).T
    return (gc[:, :2] * scale).round().astype(np.int32)


def truth_image(truth: Truth, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true terrain at the pixels' world points (road edge grey, obstacles white, pits
    red; black outside the truth grid), and the true path (N, 2) in world x, y."""
    grids, tt = truth.grids, truth.T_world_grid
    terrain = grids["terrain"]
    gc = np.linalg.solve(tt, np.concatenate([world, np.ones(world.shape[:2] + (1,))], -1)
                         .reshape(-1, 3).T).T
    col, row = np.floor(gc[:, 0]).astype(np.int64), np.floor(gc[:, 1]).astype(np.int64)
    inside = (row >= 0) & (row < terrain.shape[0]) & (col >= 0) & (col < terrain.shape[1])
    r, c = np.where(inside, row, 0), np.where(inside, col, 0)
    shape = world.shape[:2]

    def at(grid: np.ndarray) -> np.ndarray:
        return grid[r, c].reshape(shape)

    inside = inside.reshape(shape)
    z = at(terrain)
    lo, hi = (float(v) for v in np.percentile(z[inside], [1, 99])) if inside.any() else (0, 1)
    img = colorize(np.where(inside, z, lo), lo, hi + 0.5, inside)
    road = (at(grids["road"]) > 0) & inside
    edge = road ^ cv2.erode(road.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    img[edge] = (200, 200, 200)
    img[(at(grids["positive_obstacles"]) > 0) & inside] = (255, 255, 255)
    img[(at(grids["negative_obstacles"]) > 0) & inside] = (40, 40, 230)
    return img, truth.poses[["x", "y"]].to_numpy()


def _annotate(img: np.ndarray, path_px: np.ndarray, metres_per_px: float, title: str) -> None:
    cv2.polylines(img, [path_px.reshape(-1, 1, 2)], False, (0, 140, 255), 2)
    cv2.circle(img, tuple(int(v) for v in path_px[0]), 6, (80, 220, 80), 2)  # start
    scale_bar(img, metres_per_px)
    cv2.putText(img, title, (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1,
                cv2.LINE_AA)


@dataclass(frozen=True)
class BagPicture:
    """What ``render_bag`` drew: the PNG, and the geometry of its first panel (the LiDAR map;
    the truth panel, where there is one, lies beside it with the same geometry)."""

    png: Path
    T_world_px: np.ndarray  # (3, 3): pixel (x right, y down, 1) -> world (x east, y north, 1)
    size: tuple[int, int]  # (width, height) of a panel in pixels
    panels: tuple[str, ...]  # their titles, left to right or top to bottom


def render_bag(bag: str | Path, png: str | Path, config: MapConfig | None = None, *,
               progress: bool = False) -> BagPicture:
    """Map the bag and draw its max-height map (and, with truth, the true terrain) to ``png``."""
    bag = Path(bag)
    cfg = config or MapConfig()
    truth = Truth.of_bag(bag)
    if truth is not None and cfg.datum is None:
        cfg = replace(cfg, datum=truth.datum)
    result = build_map([bag], cfg, progress=progress)
    grids, T = crop_observed(*result.heightmap.to_grid())
    h, w = grids["max"].shape
    scale, size = canvas_shape(h, w)
    lidar, lo, hi = height_image(grids, size)
    path = result.dense_trajectory(0.2)[1][:, :2]
    poses = ("GNSS/IMU" if result.topics.get("gnss") else "odometry") + (
        " + ICP" if any(r.used_icp for r in result.records) else "")
    metres_per_px = result.heightmap.res / scale
    titles = [f"LiDAR max height ({lo:.1f} to {hi:.1f} m), {poses} poses, "
              f"{len(result.records)} scans"]
    _annotate(lidar, to_px(T, scale, path), metres_per_px, titles[0])
    panels = [lidar]
    if truth is not None:
        img, true_path = truth_image(truth, pixel_world(T, scale, size))
        titles.append("ground truth: terrain, road edge, pits (red), obstacles")
        _annotate(img, to_px(T, scale, true_path[::10]), metres_per_px, titles[1])
        panels.append(img)
    sheet = np.concatenate(panels, axis=0 if w > h else 1)
    return BagPicture(write_png(png, sheet), T @ np.diag([1 / scale, 1 / scale, 1.0]), size,
                      tuple(titles))
