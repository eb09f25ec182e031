"""The procedural off-road world: terrain, a dirt road, pits on it, trees, bushes and rocks.

Everything is a deterministic function of the seed and of position, so any part of the world
can be evaluated on demand (tile by tile while driving, on a grid for the ground truth).
World frame: local ENU at the GNSS datum (x east, y north, z up, metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from offroad_data.sim.config import SimConfig
from offroad_data.sim.noise import fbm, noise_1d

MATERIAL_GROUND, MATERIAL_ROAD, MATERIAL_TRUNK, MATERIAL_CROWN, MATERIAL_BUSH, MATERIAL_ROCK = (
    range(6)
)
MATERIAL_NAMES = ("ground", "road", "trunk", "crown", "bush", "rock")
# Diffuse reflectivity per material, 0..1, scaled to the driver's 0..255 intensity.
REFLECTIVITY = np.array([0.22, 0.32, 0.45, 0.55, 0.5, 0.6])

ROAD_DS = 0.5  # spacing of the road centreline samples, metres
ROAD_BEHIND = 80.0  # road length kept behind the start, metres
FAR = 40.0  # beyond this distance from the centreline the road has no influence, metres


@dataclass(frozen=True)
class Road:
    """Centreline samples every ROAD_DS metres of arc length ``s`` (s = 0 at the world origin)."""

    s: np.ndarray  # (N,) metres
    xy: np.ndarray  # (N, 2) metres
    heading: np.ndarray  # (N,) radians, counter-clockwise from east
    half_width: np.ndarray  # (N,) metres

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tree", cKDTree(self.xy))

    def locate(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length s, signed lateral offset d (left positive) and half width at (x, y).

        Points farther than FAR metres from the centreline get d = +inf (and the s of an
        arbitrary sample): nothing of the road reaches them.
        """
        pts = np.stack([np.ravel(x), np.ravel(y)], axis=1)
        _, idx = self._tree.query(pts, distance_upper_bound=FAR)
        far = idx >= len(self.s)
        idx = np.where(far, 0, idx)
        rel = pts - self.xy[idx]
        c, sn = np.cos(self.heading[idx]), np.sin(self.heading[idx])
        along = rel[:, 0] * c + rel[:, 1] * sn
        d = np.where(far, np.inf, -rel[:, 0] * sn + rel[:, 1] * c)
        shape = np.shape(x)
        return (
            (self.s[idx] + along).reshape(shape),
            d.reshape(shape),
            self.half_width[idx].reshape(shape),
        )

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centreline point (x, y) and heading at arc length s, linearly interpolated."""
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, np.unwrap(self.heading))
        return x, y, h

    def half_width_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.half_width)


@dataclass(frozen=True)
class Pit:
    """A negative obstacle: an elliptic hole with steep walls, ``depth`` metres deep."""

    kind: str  # pit | pothole | ditch
    x: float
    y: float
    yaw: float  # orientation of the first axis, radians
    half_length: float  # along the first axis, metres
    half_width: float
    depth: float
    s: float  # road arc length of the centre
    d: float  # lateral offset of the centre from the road centreline
    wall: float  # fraction of the radius taken by the sloped wall

    def extent_across(self, road_heading: float) -> float:
        """Half extent across the road (perpendicular to its heading)."""
        a = self.yaw - road_heading
        return float(np.hypot(self.half_length * np.sin(a), self.half_width * np.cos(a)))

    def extent_along(self, road_heading: float) -> float:
        a = self.yaw - road_heading
        return float(np.hypot(self.half_length * np.cos(a), self.half_width * np.sin(a)))

    def rho(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Normalised elliptic radius: < 1 inside the footprint."""
        dx, dy = x - self.x, y - self.y
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        u = (dx * c + dy * s) / self.half_length
        v = (-dx * s + dy * c) / self.half_width
        return np.sqrt(u * u + v * v)

    def profile(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Depth below the undisturbed surface at (x, y), metres (0 outside)."""
        t = np.clip((1.0 - self.rho(x, y)) / self.wall, 0.0, 1.0)
        return self.depth * t * t * (3.0 - 2.0 * t)

    @property
    def radius(self) -> float:
        return max(self.half_length, self.half_width)


@dataclass(frozen=True)
class Obstacle:
    """A positive obstacle standing on the ground at (x, y)."""

    kind: str  # tree | bush | rock
    x: float
    y: float
    z: float  # ground height at the centre
    radius: float  # footprint radius (trunk for trees), metres
    height: float  # top above the ground, metres
    crown_radius: float  # trees only; 0 otherwise
    shape_seed: int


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

    def height(self, x: np.ndarray, y: np.ndarray, *, pits: bool = True) -> np.ndarray:
        """Ground height at (x, y): terrain, road crown, roughness and (optionally) pits."""
        return self.surface(x, y, pits=pits)[0]

    def surface(self, x: np.ndarray, y: np.ndarray, *, pits: bool = True
                ) -> tuple[np.ndarray, np.ndarray]:
        """Ground height and on-road flag at (x, y), with one road lookup."""
        t = self.config.terrain
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        _, d, hw = self.road.locate(x, y)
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

    def road_mask(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        _, d, hw = self.road.locate(x, y)
        return np.abs(d) <= hw

    # --- obstacles -----------------------------------------------------------------------
    def obstacles_in_tile(self, ix: int, iy: int, tile: float) -> list[Obstacle]:
        """Obstacles whose centre lies in tile (ix, iy), deterministic from the seed."""
        key = (ix, iy)
        if key not in self._obstacle_cache:
            if len(self._obstacle_cache) > 4096:
                self._obstacle_cache.clear()
            self._obstacle_cache[key] = _make_obstacles(self, ix, iy, tile)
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


def make_road(config: SimConfig, length: float) -> Road:
    """A gently curving road through the origin; curvature bounded by min_curve_radius."""
    rng = np.random.default_rng([config.seed, 101])
    s = np.arange(-ROAD_BEHIND, length + ROAD_DS / 2, ROAD_DS)
    wavelengths = rng.uniform(60.0, 260.0, size=3)
    weights = rng.dirichlet(np.ones(3))
    kappa_max = 0.8 / config.road.min_curve_radius
    amps = weights * kappa_max * wavelengths / (2 * np.pi)
    phases = rng.uniform(0, 2 * np.pi, size=3)
    theta0 = rng.uniform(-np.pi, np.pi)
    heading = theta0 + sum(
        a * (np.sin(2 * np.pi * s / w + p) - np.sin(p))
        for a, w, p in zip(amps, wavelengths, phases, strict=True)
    )
    # Integrate the heading along s from s = 0 in both directions (midpoint rule).
    mid = 0.5 * (heading[1:] + heading[:-1])
    steps = np.stack([np.cos(mid), np.sin(mid)], axis=1) * ROAD_DS
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])
    i0 = int(np.argmin(np.abs(s)))
    xy = xy - xy[i0]
    r = config.road
    frac = 0.5 + 0.5 * noise_1d(s, wavelength=90.0, seed=config.seed * 7 + 5)
    half_width = 0.5 * (r.width_min + (r.width_max - r.width_min) * frac)
    return Road(s=s, xy=xy, heading=heading, half_width=half_width)


def pit_stretches(config: SimConfig, length: float) -> list[tuple[float, float]]:
    """Arc-length intervals of the road that carry negative obstacles."""
    if config.scenario == "flat-road":
        return []
    if config.scenario == "negative-obstacles":
        return [(10.0, length)]
    step = config.pits.stretch_length
    out = []
    start = step  # the drive begins with a flat stretch
    while start < length:
        out.append((start, min(start + step, length)))
        start += 2 * step
    return out


def make_pits(config: SimConfig, road: Road) -> list[Pit]:
    """Pits, potholes and ditch pieces on the road, each leaving a way around it."""
    p = config.pits
    rng = np.random.default_rng([config.seed, 202])
    pits: list[Pit] = []
    length = float(road.s[-1]) - 30.0
    for s0, s1 in pit_stretches(config, length):
        s = s0 + rng.uniform(0.3, 1.0) * p.spacing_min
        while s < s1:
            pit = _draw_pit(rng, config, road, s)
            if pit is not None:
                pits.append(pit)
            s += rng.uniform(p.spacing_min, p.spacing_max)
    return pits


def _draw_pit(rng: np.random.Generator, config: SimConfig, road: Road, s: float) -> Pit | None:
    p = config.pits
    kind = rng.choice(["pit", "pothole", "ditch"], p=[0.4, 0.3, 0.3])
    if kind == "pothole":
        size = rng.uniform(p.size_min, min(p.size_max, max(p.size_min, 1.0)))
        hl = 0.5 * size
        hw = max(0.5 * p.size_min, hl * rng.uniform(0.7, 1.0))
        depth = rng.uniform(p.depth_min, min(p.depth_max, max(p.depth_min, 0.4)))
        wall = 0.35
        yaw_rel = rng.uniform(0, np.pi)
    elif kind == "ditch":
        hl = 0.5 * rng.uniform(max(p.size_min, 0.6 * p.size_max), p.size_max)
        hw = 0.5 * rng.uniform(p.size_min, max(p.size_min, 0.45 * p.size_max))
        depth = rng.uniform(p.depth_min, p.depth_max)
        wall = 0.2
        yaw_rel = np.pi / 2 + rng.uniform(-0.5, 0.5)  # roughly across the road
    else:
        size = rng.uniform(p.size_min, p.size_max)
        hl = 0.5 * size
        hw = max(0.5 * p.size_min, hl * rng.uniform(0.6, 1.0))
        depth = rng.uniform(p.depth_min, p.depth_max)
        wall = 0.2
        yaw_rel = rng.uniform(0, np.pi)
    cx, cy, heading = (float(a) for a in road.at(np.array(s)))
    half_road = float(road.half_width_at(np.array(s)))
    probe = Pit(str(kind), 0, 0, heading + yaw_rel, hl, hw, depth, s, 0.0, wall)
    across = probe.extent_across(heading)
    room = half_road - across - 0.1
    d = rng.uniform(-room, room) if room > 0 else 0.0
    # Leave a way around, on the road or its shoulder.
    if not pass_offsets(config, half_road, d, across):
        return None
    x = cx - np.sin(heading) * d
    y = cy + np.cos(heading) * d
    return Pit(str(kind), float(x), float(y), float(heading + yaw_rel), float(hl), float(hw),
               float(depth), float(s), float(d), float(wall))


def pass_offsets(config: SimConfig, half_road: float, d: float, across: float) -> list[float]:
    """Lateral offsets of the vehicle centre that pass a pit (centre d, half extent across)."""
    half_vehicle = 0.5 * config.vehicle.width
    reach = half_road + config.road.shoulder - half_vehicle
    gap = across + half_vehicle + config.driver.avoid_margin
    return [o for o in (d + gap, d - gap) if abs(o) <= reach]


def _make_obstacles(world: World, ix: int, iy: int, tile: float) -> list[Obstacle]:
    cfg = world.config.obstacles
    rng = np.random.default_rng([world.seed, 303, ix + 2**30, iy + 2**30])
    area = tile * tile
    drafts = []
    for kind, density in (("tree", cfg.tree_density), ("bush", cfg.bush_density),
                          ("rock", cfg.rock_density)):
        n = rng.poisson(density * area)
        for _ in range(n):
            x = (ix + rng.random()) * tile
            y = (iy + rng.random()) * tile
            if kind == "tree":
                radius = rng.uniform(0.12, 0.3)
                height = rng.uniform(4.0, 9.0)
                crown = rng.uniform(1.2, 2.8)
            elif kind == "bush":
                radius = rng.uniform(0.4, 1.3)
                height = rng.uniform(0.5, 1.6)
                crown = 0.0
            else:
                radius = rng.uniform(0.25, 0.9)
                height = radius * rng.uniform(0.5, 1.1)
                crown = 0.0
            drafts.append((kind, x, y, radius, height, crown, int(rng.integers(2**31))))
    if not drafts:
        return []
    xs = np.array([d[1] for d in drafts])
    ys = np.array([d[2] for d in drafts])
    _, dist, hw = world.road.locate(xs, ys)
    z = world.smooth_height(xs, ys)
    out = []
    for k, (kind, x, y, radius, height, crown, shape_seed) in enumerate(drafts):
        if abs(dist[k]) - hw[k] < cfg.clearance + radius:
            continue
        out.append(Obstacle(kind, float(x), float(y), float(z[k]), float(radius), float(height),
                            float(crown), shape_seed))
    return out
