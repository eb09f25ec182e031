"""The procedural off-road world: terrain, a dirt road, pits on it, trees, bushes and rocks.

Everything is a deterministic function of the seed and of position, so any part of the world
can be evaluated on demand (tile by tile while driving, on a grid for the ground truth).
World frame: local ENU at the GNSS datum (x east, y north, z up, metres).
"""

from __future__ import annotations

import numpy as np

from offroad_data.sim.config import SimConfig
from offroad_data.sim.hazards import Obstacle, Pit, make_obstacles, make_pits, pass_offsets
from offroad_data.sim.noise import fbm
from offroad_data.sim.road import Road, make_road

Located = tuple[np.ndarray, np.ndarray, np.ndarray]  # Road.locate's (s, d, half width)

__all__ = ["World", "Road", "Pit", "Obstacle", "pass_offsets", "MATERIAL_NAMES", "REFLECTIVITY"]

MATERIAL_GROUND, MATERIAL_ROAD, MATERIAL_TRUNK, MATERIAL_CROWN, MATERIAL_BUSH, MATERIAL_ROCK = (
    range(6)
)
MATERIAL_NAMES = ("ground", "road", "trunk", "crown", "bush", "rock")
# Diffuse reflectivity per material, 0..1, scaled to the driver's 0..255 intensity.
REFLECTIVITY = np.array([0.22, 0.32, 0.45, 0.55, 0.5, 0.6])


class World:
    """Terrain, road, pits and obstacles of one seed and scenario."""

    def __init__(self, config: SimConfig, road_length: float) -> None:
        self.config = config
        self.seed = config.seed
        self.road = make_road(config, road_length)
        self.pits = make_pits(config, self.road)
        self._pit_boxes = np.array(
            [[p.x - p.radius, p.y - p.radius, p.x + p.radius, p.y + p.radius] for p in self.pits]
        ).reshape(-1, 4)
        self._obstacle_cache: dict[tuple[int, int], list[Obstacle]] = {}

    # --- heights -------------------------------------------------------------------------
    def base_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        t = self.config.terrain
        return t.rolling_amplitude * fbm(
            x, y, wavelength=t.rolling_wavelength, octaves=3, seed=self.seed * 7 + 1
        )

    def road_weight(self, d: np.ndarray, half_width: np.ndarray) -> np.ndarray:
        """1 on the road, falling smoothly to 0 one metre beyond its edge."""
        t = np.clip(np.abs(d) - half_width, 0.0, 1.0)
        return 1.0 - t * t * (3.0 - 2.0 * t)

    def smooth_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The surface a tyre feels: no small roughness and no pits (vehicle attitude)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        _, d, hw = self.road.locate(x, y)
        w = self.road_weight(d, hw)
        crown = self.config.road.crown * np.clip(1.0 - (d / hw) ** 2, 0.0, 1.0)
        return self.base_height(x, y) + w * crown + (1.0 - w) * self.config.terrain.offroad_rise

    def height(self, x: np.ndarray, y: np.ndarray, *, pits: bool = True,
               located: Located | None = None) -> np.ndarray:
        """Ground height at (x, y): terrain, road crown, roughness and (optionally) pits."""
        return self.surface(x, y, pits=pits, located=located)[0]

    def surface(self, x: np.ndarray, y: np.ndarray, *, pits: bool = True,
                located: Located | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Ground height and on-road flag at (x, y), with one road lookup (``located``: the
        road's ``locate`` of these points where the caller has it already)."""
        t = self.config.terrain
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        _, d, hw = located if located is not None else self.road.locate(x, y)
        w = self.road_weight(d, hw)
        crown = self.config.road.crown * np.clip(1.0 - (d / hw) ** 2, 0.0, 1.0)
        rough_off = t.roughness * fbm(
            x, y, wavelength=t.roughness_wavelength, octaves=3, seed=self.seed * 7 + 2
        )
        rough_road = t.road_roughness * fbm(x, y, wavelength=0.5, octaves=2, seed=self.seed * 7 + 3)
        z = self.base_height(x, y) + w * (crown + rough_road) + (1.0 - w) * (
            rough_off + t.offroad_rise
        )
        if pits:
            z = z - self.pit_depth(x, y)
        return z, np.abs(d) <= hw

    def pits_near(self, x: np.ndarray, y: np.ndarray) -> list[Pit]:
        """Pits whose bounding box meets the bounding box of the points."""
        if not self.pits:
            return []
        x0, x1, y0, y1 = np.min(x), np.max(x), np.min(y), np.max(y)
        b = self._pit_boxes
        hit = (b[:, 0] <= x1) & (b[:, 2] >= x0) & (b[:, 1] <= y1) & (b[:, 3] >= y0)
        return [self.pits[i] for i in np.flatnonzero(hit)]

    def pit_depth(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        depth = np.zeros(np.shape(x))
        for pit in self.pits_near(x, y):
            depth = np.maximum(depth, pit.profile(x, y))
        return depth

    def negative_mask(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True inside the footprint of a pit."""
        mask = np.zeros(np.shape(x), dtype=bool)
        for pit in self.pits_near(x, y):
            mask |= pit.rho(x, y) < 1.0
        return mask

    def road_mask(self, x: np.ndarray, y: np.ndarray, *,
                  located: Located | None = None) -> np.ndarray:
        _, d, hw = located if located is not None else self.road.locate(x, y)
        return np.abs(d) <= hw

    # --- obstacles -----------------------------------------------------------------------
    def obstacles_in_tile(self, ix: int, iy: int, tile: float) -> list[Obstacle]:
        """Obstacles whose centre lies in tile (ix, iy), deterministic from the seed."""
        key = (ix, iy)
        if key not in self._obstacle_cache:
            if len(self._obstacle_cache) > 4096:
                self._obstacle_cache.clear()
            self._obstacle_cache[key] = make_obstacles(
                self.config, self.seed, self.road, self.smooth_height, ix, iy, tile)
        return self._obstacle_cache[key]

    def obstacles_in_box(self, x0: float, y0: float, x1: float, y1: float,
                         tile: float) -> list[Obstacle]:
        out: list[Obstacle] = []
        for ix in range(int(np.floor(x0 / tile)), int(np.floor(x1 / tile)) + 1):
            for iy in range(int(np.floor(y0 / tile)), int(np.floor(y1 / tile)) + 1):
                out.extend(self.obstacles_in_tile(ix, iy, tile))
        return out

    def positive_mask(self, x: np.ndarray, y: np.ndarray, tile: float) -> np.ndarray:
        """True inside the footprint of a tree trunk, bush or rock."""
        mask = np.zeros(np.shape(x), dtype=bool)
        pad = 4.0
        for ob in self.obstacles_in_box(np.min(x) - pad, np.min(y) - pad,
                                        np.max(x) + pad, np.max(y) + pad, tile):
            mask |= (x - ob.x) ** 2 + (y - ob.y) ** 2 < ob.radius**2
        return mask


