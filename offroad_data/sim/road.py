"""The dirt road: a gently curving centreline with a varying width, and lookups against it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from offroad_data.sim.config import SimConfig
from offroad_data.sim.noise import noise_1d

ROAD_DS = 0.5  # spacing of the road centreline samples, metres
ROAD_BEHIND = 80.0  # road length kept behind the start, metres
FAR = 40.0  # beyond this distance from the centreline the road has no influence, metres
BLOCK = 64  # grids are located in blocks of BLOCK x BLOCK points (blocks out of reach skipped)


@dataclass(frozen=True)
class Road:
    """Centreline samples every ROAD_DS metres of arc length ``s`` (s = 0 at the world origin)."""

    s: np.ndarray  # (N,) metres
    xy: np.ndarray  # (N, 2) metres
    heading: np.ndarray  # (N,) radians, counter-clockwise from east
    half_width: np.ndarray  # (N,) metres

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tree", cKDTree(self.xy))
        object.__setattr__(self, "_heading_unwrapped", np.unwrap(self.heading))

    def nearest(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Index of the centreline sample nearest each point (x, y), flattened; len(s) where
        none lies within FAR metres. Points of a 2-D grid are taken in blocks of BLOCK x BLOCK:
        a block whose centre is farther from every sample than FAR plus its half diagonal has
        no point within FAR of one, and is not queried point by point (the far points are
        the dearest to query, and most of a drive's grids lie far from its road)."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        if x.ndim != 2 or x.size <= BLOCK * BLOCK:
            _, idx = self._tree.query(np.stack([x.ravel(), y.ravel()], axis=1),
                                      distance_upper_bound=FAR)
            return idx
        idx = np.full(x.shape, len(self.s), dtype=np.intp)
        for r0 in range(0, x.shape[0], BLOCK):
            for c0 in range(0, x.shape[1], BLOCK):
                bx, by = x[r0:r0 + BLOCK, c0:c0 + BLOCK], y[r0:r0 + BLOCK, c0:c0 + BLOCK]
                lo_x, hi_x, lo_y, hi_y = bx.min(), bx.max(), by.min(), by.max()
                centre = (0.5 * (lo_x + hi_x), 0.5 * (lo_y + hi_y))
                half_diag = 0.5 * float(np.hypot(hi_x - lo_x, hi_y - lo_y))
                dist, _ = self._tree.query(centre)
                if dist - half_diag > FAR:  # every point of the block is beyond FAR
                    continue
                _, near = self._tree.query(np.stack([bx.ravel(), by.ravel()], axis=1),
                                           distance_upper_bound=FAR)
                idx[r0:r0 + BLOCK, c0:c0 + BLOCK] = near.reshape(bx.shape)
        return idx.ravel()

    def locate(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length s, signed lateral offset d (left positive) and half width at (x, y).

        Points farther than FAR metres from the centreline get d = +inf (and the s of an
        arbitrary sample): nothing of the road reaches them.
        """
        pts = np.stack([np.ravel(x), np.ravel(y)], axis=1)
        idx = self.nearest(x, y)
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
        h = np.interp(s, self.s, self._heading_unwrapped)
        return x, y, h

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m, left positive) at arc length s: the heading differentiated
        along the centreline samples (central differences), linearly interpolated."""
        return np.interp(s, self.s, np.gradient(self._heading_unwrapped, self.s))

    def half_width_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.half_width)


def make_road(config: SimConfig, length: float) -> Road:
    """A road through the origin: gently curving (curvature bounded by min_curve_radius), or
    with ``[road] shape = "winding"`` a trail of bends and S-bends (``winding_curvature``)."""
    rng = np.random.default_rng([config.seed, 101])
    s = np.arange(-ROAD_BEHIND, length + ROAD_DS / 2, ROAD_DS)
    if config.road.shape == "winding":
        theta0 = rng.uniform(-np.pi, np.pi)
        kappa = winding_curvature(config, s, rng)
        turned = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ROAD_DS)])
        heading = theta0 + turned - turned[int(np.argmin(np.abs(s)))]
        return _road_along(config, s, heading)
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
    return _road_along(config, s, heading)


def _road_along(config: SimConfig, s: np.ndarray, heading: np.ndarray) -> Road:
    """The road of a heading profile over arc lengths ``s``, through the origin at s = 0."""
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


def winding_curvature(config: SimConfig, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The curvature (1/m, left positive) of a winding trail at arc lengths ``s``: straights
    and bends one after another from ``s[0]`` (the ``[road]`` keys of the winding shape,
    config.py). A bend of radius R turning by A rises to 1/R along a transition,
    holds it, and falls back to 0 (a trapezoid in s whose area is A); the heading never
    swings more than ``max_heading_swing_deg`` from the first one, a bend that would is
    turned the other way or shortened."""
    r = config.road
    kappa = np.zeros_like(s, dtype=np.float64)
    max_swing = np.radians(r.max_heading_swing_deg)
    swing = 0.0
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    pos = float(s[0])
    while pos < s[-1]:
        pos += rng.uniform(r.straight_min, r.straight_max)
        radius = rng.uniform(r.bend_radius_min, r.bend_radius_max)
        angle = np.radians(rng.uniform(r.bend_angle_min_deg, r.bend_angle_max_deg))
        if rng.uniform() < r.s_bend_share:
            sign = -sign
        if abs(swing + sign * angle) > max_swing:
            sign = -1.0 if swing > 0 else 1.0  # towards the first heading
            angle = min(angle, max_swing + abs(swing))
        k = 1.0 / radius
        ramp = min(r.bend_transition, angle / k)  # a bend too short for its ramps: a triangle
        hold = angle / k - ramp
        rel = s - pos
        up = np.clip(rel / ramp, 0.0, 1.0) if ramp > 0 else (rel >= 0).astype(np.float64)
        down = (np.clip((pos + ramp + hold + ramp - s) / ramp, 0.0, 1.0) if ramp > 0
                else (rel <= hold).astype(np.float64))
        kappa += sign * k * np.minimum(up, down)
        swing += sign * angle
        pos += 2 * ramp + hold
    return kappa
