"""Hazards: negative obstacles on the road (pits, potholes, ditch pieces, and where asked
ditches across the whole road) and positive ones beside it (trees, bushes, rocks), each
drawn deterministically from the seed."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from offroad_data.sim.config import SimConfig
from offroad_data.sim.road import Road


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
    """Pits, potholes and ditch pieces on the road, each leaving a way around it; for
    ``pits.blocking_share`` of them, ditches across the whole passable road instead; for
    ``pits.narrowing_share`` of the rest, ditches that leave one gap at a road edge."""
    p = config.pits
    rng = np.random.default_rng([config.seed, 202])
    # streams of their own decide which are blocking or narrowing, so the others stay as
    # they were
    blocking = np.random.default_rng([config.seed, 203])
    narrowing = np.random.default_rng([config.seed, 204])
    pits: list[Pit] = []
    length = float(road.s[-1]) - 30.0
    for s0, s1 in pit_stretches(config, length):
        s = s0 + rng.uniform(0.3, 1.0) * p.spacing_min
        while s < s1:
            pit = _draw_pit(rng, config, road, s)  # drawn always: the stream stays the same
            if p.blocking_share > 0 and blocking.uniform() < p.blocking_share:
                pit = _blocking_ditch(blocking, config, road, s)
            elif p.narrowing_share > 0 and narrowing.uniform() < p.narrowing_share:
                pit = _narrowing_ditch(narrowing, config, road, s)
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


def _blocking_ditch(rng: np.random.Generator, config: SimConfig, road: Road, s: float) -> Pit:
    """A ditch square across the road whose footprint (an ellipse) still spans the road and
    its shoulders with most of its width: no pass offset clears it."""
    p = config.pits
    cx, cy, heading = (float(a) for a in road.at(np.array(s)))
    half_road = float(road.half_width_at(np.array(s)))
    hl = 1.3 * (half_road + config.road.shoulder)  # across the road
    hw = 0.5 * rng.uniform(max(p.size_min, 0.6), max(p.size_min, 1.2))  # along it
    depth = rng.uniform(p.depth_min, max(p.depth_min, min(p.depth_max, 0.5)))
    return Pit("ditch", cx, cy, heading + np.pi / 2, float(hl), float(hw), float(depth),
               float(s), 0.0, 0.2)


def _narrowing_ditch(rng: np.random.Generator, config: SimConfig, road: Road, s: float
                     ) -> Pit | None:
    """A ditch square across the road from past one shoulder's outer edge to where it leaves,
    at the other edge, the vehicle's width with ``driver.avoid_margin`` on its side and
    0.1-0.3 m to spare: exactly one pass offset, at the edge of what the vehicle can reach.
    None where the road is too narrow for it."""
    p = config.pits
    cx, cy, heading = (float(a) for a in road.at(np.array(s)))
    half_road = float(road.half_width_at(np.array(s)))
    half_vehicle = 0.5 * config.vehicle.width
    reach = half_road + config.road.shoulder - half_vehicle
    spare = rng.uniform(0.1, 0.3)
    hi = reach - spare - half_vehicle - config.driver.avoid_margin  # its rim on the open side
    lo = -(half_road + config.road.shoulder + 0.3)  # past the far shoulder
    hw = 0.5 * rng.uniform(max(p.size_min, 0.6), max(p.size_min, 1.2))  # along the road
    depth = rng.uniform(p.depth_min, max(p.depth_min, min(p.depth_max, 0.5)))
    side = 1.0 if rng.uniform() < 0.5 else -1.0  # the gap on the left (+) or the right
    if hi - lo < 1.0:
        return None
    d = side * 0.5 * (hi + lo)
    x = cx - np.sin(heading) * d
    y = cy + np.cos(heading) * d
    return Pit("ditch", float(x), float(y), float(heading + np.pi / 2), float(0.5 * (hi - lo)),
               float(hw), float(depth), float(s), float(d), 0.2)


def pass_offsets(config: SimConfig, half_road: float, d: float, across: float) -> list[float]:
    """Lateral offsets of the vehicle centre that pass a pit (centre d, half extent across)."""
    half_vehicle = 0.5 * config.vehicle.width
    reach = half_road + config.road.shoulder - half_vehicle
    gap = across + half_vehicle + config.driver.avoid_margin
    return [o for o in (d + gap, d - gap) if abs(o) <= reach]


def make_obstacles(config: SimConfig, seed: int, road: Road,
                   ground: Callable[[np.ndarray, np.ndarray], np.ndarray], ix: int, iy: int,
                   tile: float) -> list[Obstacle]:
    """The obstacles of tile (ix, iy) of side ``tile`` m, drawn from the world's seed and the
    tile, none nearer the road than the clearance; ``ground(xs, ys)`` is their base height."""
    cfg = config.obstacles
    rng = np.random.default_rng([seed, 303, ix + 2**30, iy + 2**30])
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
    _, dist, hw = road.locate(xs, ys)
    z = ground(xs, ys)
    out = []
    for k, (kind, x, y, radius, height, crown, shape_seed) in enumerate(drafts):
        if abs(dist[k]) - hw[k] < cfg.clearance + radius:
            continue
        out.append(Obstacle(kind, float(x), float(y), float(z[k]), float(radius), float(height),
                            float(crown), shape_seed))
    return out
