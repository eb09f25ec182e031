"""The expert: a car-like kinematic model driven along the road by a human-like driver.

The driver follows the line that minimises the world's hidden true cost (``sim.cost``: the
road centre preferred, the shoulder and rough ground dear, pits kept clear of by a margin),
leaning by a preference of its own that is bounded and consistent over the drive; where a pit
is near it slows down, and where no way round a pit exists (a ditch across the road) it
crosses it on the cheapest line (the avoiding behaviour of experiment E2). Steering is pure
pursuit with steering angle and rate limits, on a kinematic bicycle whose reference point
(base_link) is the rear-axle centre on the ground.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from offroad_data.sim.config import SimConfig
from offroad_data.sim.cost import driver_line
from offroad_data.sim.noise import noise_1d
from offroad_data.sim.world import Road, World


@dataclass(frozen=True)
class Trajectory:
    """True vehicle states sampled every ``dt`` seconds; arrays have one row per sample."""

    t: np.ndarray  # (K,) seconds from the start of the drive
    position: np.ndarray  # (K, 3) base_link in the world, metres
    quat: np.ndarray  # (K, 4) world <- base_link rotation, (x, y, z, w)
    speed: np.ndarray  # (K,) m/s
    steer: np.ndarray  # (K,) radians, left positive
    s: np.ndarray  # (K,) road arc length of the vehicle

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def rotation(self) -> Rotation:
        return Rotation.from_quat(self.quat)

    @cached_property
    def _slerp(self) -> Slerp:
        return Slerp(self.t, self.rotation())

    def pose_at(self, t: np.ndarray) -> tuple[np.ndarray, Rotation]:
        """Position (linear) and rotation (SLERP) of base_link at times ``t`` (seconds)."""
        t = np.clip(np.asarray(t, dtype=np.float64), self.t[0], self.t[-1])
        p = np.stack([np.interp(t, self.t, self.position[:, k]) for k in range(3)], axis=-1)
        return p, self._slerp(t)


def target_offsets(world: World, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lateral offset the driver aims for at each arc length (its line by the true cost,
    ``sim.cost.driver_line``), and whether a pit is near (where it slows down)."""
    line_s, line_d = driver_line(world)
    target = np.interp(s, line_s, line_d)
    near = np.zeros(s.shape, dtype=bool)
    for pit in world.pits:
        heading = float(world.road.at(np.array(pit.s))[2])
        along = pit.extent_along(heading)
        near |= (s > pit.s - along - 12.0) & (s < pit.s + along + 5.0)
    return target, near


def drive(world: World, duration: float, dt: float) -> Trajectory:
    """Integrate the driver and vehicle for ``duration`` seconds, sampled every ``dt``."""
    cfg = world.config
    v = cfg.vehicle
    road = world.road
    grid_s = np.arange(road.s[0], road.s[-1], 0.25)
    offsets, near = target_offsets(world, grid_s)
    v_noise = noise_1d(grid_s, wavelength=60.0, seed=cfg.seed * 7 + 13)
    v_target = v.speed_min + (v.speed_max - v.speed_min) * (0.5 + 0.5 * v_noise)
    v_target = np.where(near, np.minimum(v_target, v.speed_near_pits), v_target)
    # Slow for bends: the lateral acceleration on the road's curvature at most
    # max_lateral_accel (the road's heading differentiated along it).
    curvature = np.abs(road.curvature_at(grid_s))
    v_target = np.minimum(v_target, np.sqrt(v.max_lateral_accel / np.maximum(curvature, 1e-9)))
    # Brake early enough for the slow zones: cap by what max_accel allows from behind.
    for k in range(len(grid_s) - 2, -1, -1):
        cap = np.sqrt(v_target[k + 1] ** 2 + 2 * v.max_accel * 0.25)
        v_target[k] = min(v_target[k], cap)
    n = int(round(duration / dt)) + 1
    walk = _RoadWalk(road)
    states = _integrate(world, grid_s, offsets, v_target, n, dt, walk.nearest)
    # The walk finds the nearest centreline sample by descent from the last one, exact while
    # the road never comes back near itself; where it does, the tree query decides.
    seen = np.array(walk.seen)
    tree = road.nearest(seen[:, 0], seen[:, 1])
    if not np.array_equal(tree, seen[:, 2].astype(np.intp)):
        states = _integrate(world, grid_s, offsets, v_target, n, dt, walk.tree_nearest)
    out_xy, out_yaw, out_v, out_steer, out_s = states
    t = np.arange(n) * dt
    position, quat = _attitude(world, out_xy, out_yaw)
    return Trajectory(t=t, position=position, quat=quat, speed=out_v, steer=out_steer, s=out_s)


class _RoadWalk:
    """The centreline sample nearest a moving point, found by descent from the last one
    (the squared distance along the samples is convex within a curve radius of the road);
    every answer is kept in ``seen`` so that the caller can check them against the tree."""

    def __init__(self, road: Road) -> None:
        self.road = road
        self.x = road.xy[:, 0].tolist()
        self.y = road.xy[:, 1].tolist()
        self.last = int(np.argmin(np.abs(road.s)))
        self.seen: list[tuple[float, float, int]] = []

    def nearest(self, px: float, py: float) -> int:
        xs, ys, i = self.x, self.y, self.last
        best = (xs[i] - px) ** 2 + (ys[i] - py) ** 2
        for step in (1, -1):
            while 0 <= i + step < len(xs):
                d = (xs[i + step] - px) ** 2 + (ys[i + step] - py) ** 2
                if d >= best:
                    break
                i, best = i + step, d
        self.last = i
        self.seen.append((px, py, i))
        return i

    def tree_nearest(self, px: float, py: float) -> int:
        i = int(self.road.nearest(np.array([px]), np.array([py]))[0])
        return 0 if i >= len(self.x) else i  # (beyond the road's reach: as Road.locate)


def _interp(x: float, xp: list[float], fp: list[float]) -> float:
    """np.interp of one float (same formula), without numpy's per-call overhead."""
    j = bisect_right(xp, x) - 1
    if j < 0:
        return fp[0]
    if j >= len(xp) - 1:
        return fp[-1]
    if xp[j] == x:
        return fp[j]
    return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (x - xp[j]) + fp[j]


def _integrate(world: World, grid_s: np.ndarray, offsets: np.ndarray, v_target: np.ndarray,
               n: int, dt: float, nearest):
    """Pure pursuit on the kinematic bicycle, ``n`` samples ``dt`` apart (4 steps each)."""
    v = world.config.vehicle
    road = world.road
    rs, rx, ry = road.s.tolist(), road.xy[:, 0].tolist(), road.xy[:, 1].tolist()
    rh = road._heading_unwrapped.tolist()
    cos_h, sin_h = np.cos(road.heading).tolist(), np.sin(road.heading).tolist()
    gs, go, gv = grid_s.tolist(), offsets.tolist(), v_target.tolist()
    sub = 4
    h = dt / sub
    max_steer = float(np.radians(v.max_steer_deg))
    max_rate = float(np.radians(v.max_steer_rate_deg)) * h
    max_dv = v.max_accel * h
    look_min, look_time = world.config.driver.lookahead_min, world.config.driver.lookahead_time
    x0, y0, yaw0 = (float(a) for a in road.at(np.array(0.0)))
    o0 = _interp(0.0, gs, go)
    x, y, yaw = x0 - float(np.sin(yaw0)) * o0, y0 + float(np.cos(yaw0)) * o0, yaw0
    speed = _interp(0.0, gs, gv)
    steer = 0.0
    s_now = 0.0
    out_xy = np.empty((n, 2))
    out_yaw = np.empty(n)
    out_v = np.empty(n)
    out_steer = np.empty(n)
    out_s = np.empty(n)
    for k in range(n):
        out_xy[k] = (x, y)
        out_yaw[k] = yaw
        out_v[k] = speed
        out_steer[k] = steer
        out_s[k] = s_now
        for _ in range(sub):
            i = nearest(x, y)
            s_now = rs[i] + ((x - rx[i]) * cos_h[i] + (y - ry[i]) * sin_h[i])
            lookahead = max(look_min, look_time * speed)
            s_t = s_now + lookahead
            cx, cy, ch = _interp(s_t, rs, rx), _interp(s_t, rs, ry), _interp(s_t, rs, rh)
            o = _interp(s_t, gs, go)
            # (numpy's functions of one float, not math's: they may round otherwise, and a
            # seed's drive is the same to the bit from one release to the next)
            tx, ty = cx - float(np.sin(ch)) * o, cy + float(np.cos(ch)) * o
            alpha = float(np.arctan2(ty - y, tx - x)) - yaw
            dist = max(float(np.hypot(tx - x, ty - y)), 1e-3)
            want = float(np.arctan2(2.0 * v.wheelbase * float(np.sin(alpha)), dist))
            want = min(max(want, -max_steer), max_steer)
            steer += min(max(want - steer, -max_rate), max_rate)
            vt = _interp(s_now, gs, gv)
            speed += min(max(vt - speed, -max_dv), max_dv)
            # Midpoint step of the kinematic bicycle.
            yaw_rate = speed * float(np.tan(steer)) / v.wheelbase
            ym = yaw + 0.5 * h * yaw_rate
            x += h * speed * float(np.cos(ym))
            y += h * speed * float(np.sin(ym))
            yaw += h * yaw_rate
    return out_xy, out_yaw, out_v, out_steer, out_s


def _attitude(world: World, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Place the vehicle on the terrain: height and roll/pitch from the four wheel contacts."""
    v = world.config.vehicle
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    left = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
    half = 0.5 * v.track
    rl = xy + half * left
    rr = xy - half * left
    fl = rl + v.wheelbase * fwd
    fr = rr + v.wheelbase * fwd
    z = {k: world.smooth_height(p[:, 0], p[:, 1]) for k, p in
         (("rl", rl), ("rr", rr), ("fl", fl), ("fr", fr))}
    z_rear = 0.5 * (z["rl"] + z["rr"])
    z_front = 0.5 * (z["fl"] + z["fr"])
    z_left = 0.5 * (z["rl"] + z["fl"])
    z_right = 0.5 * (z["rr"] + z["fr"])
    f3 = np.column_stack([fwd * v.wheelbase, z_front - z_rear])
    l3 = np.column_stack([left * v.track, z_left - z_right])
    f3 /= np.linalg.norm(f3, axis=1, keepdims=True)
    up = np.cross(f3, l3)
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    l3 = np.cross(up, f3)
    matrices = np.stack([f3, l3, up], axis=2)  # columns: base_link axes in the world
    position = np.column_stack([xy, z_rear])
    return position, Rotation.from_matrix(matrices).as_quat()


def wheel_tracks(traj: Trajectory, config: SimConfig) -> np.ndarray:
    """World (x, y) of the four wheel contacts at every sample: (K, 4, 2)."""
    v = config.vehicle
    yaw = traj.rotation().as_euler("ZYX")[:, 0]
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    left = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
    xy = traj.position[:, :2]
    half = 0.5 * v.track
    rl = xy + half * left
    rr = xy - half * left
    return np.stack([rl, rr, rl + v.wheelbase * fwd, rr + v.wheelbase * fwd], axis=1)
