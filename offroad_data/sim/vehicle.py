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

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from offroad_data.sim.config import SimConfig
from offroad_data.sim.cost import driver_line
from offroad_data.sim.noise import noise_1d
from offroad_data.sim.world import World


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
    # Brake early enough for the slow zones: cap by what max_accel allows from behind.
    for k in range(len(grid_s) - 2, -1, -1):
        cap = np.sqrt(v_target[k + 1] ** 2 + 2 * v.max_accel * 0.25)
        v_target[k] = min(v_target[k], cap)

    n = int(round(duration / dt)) + 1
    sub = 4
    h = dt / sub
    max_steer = np.radians(v.max_steer_deg)
    max_rate = np.radians(v.max_steer_rate_deg)
    x0, y0, yaw0 = (float(a) for a in road.at(np.array(0.0)))
    o0 = float(np.interp(0.0, grid_s, offsets))
    x, y, yaw = x0 - np.sin(yaw0) * o0, y0 + np.cos(yaw0) * o0, yaw0
    speed = float(np.interp(0.0, grid_s, v_target))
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
            s_now = float(road.locate(np.array(x), np.array(y))[0])
            lookahead = max(4.0, 1.6 * speed)
            s_t = s_now + lookahead
            cx, cy, ch = road.at(np.array(s_t))
            o = np.interp(s_t, grid_s, offsets)
            tx, ty = cx - np.sin(ch) * o, cy + np.cos(ch) * o
            alpha = np.arctan2(ty - y, tx - x) - yaw
            dist = max(np.hypot(tx - x, ty - y), 1e-3)
            want = np.arctan2(2.0 * v.wheelbase * np.sin(alpha), dist)
            want = float(np.clip(want, -max_steer, max_steer))
            steer += float(np.clip(want - steer, -max_rate * h, max_rate * h))
            vt = float(np.interp(s_now, grid_s, v_target))
            speed += float(np.clip(vt - speed, -v.max_accel * h, v.max_accel * h))
            # Midpoint step of the kinematic bicycle.
            yaw_rate = speed * np.tan(steer) / v.wheelbase
            ym = yaw + 0.5 * h * yaw_rate
            x += h * speed * np.cos(ym)
            y += h * speed * np.sin(ym)
            yaw += h * yaw_rate
    t = np.arange(n) * dt
    position, quat = _attitude(world, out_xy, out_yaw)
    return Trajectory(t=t, position=position, quat=quat, speed=out_v, steer=out_steer, s=out_s)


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
