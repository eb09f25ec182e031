"""Velodyne HDL-64E model: the real unit's calibrated beams, a spinning sweep, motion distortion.

The head spins clockwise seen from above (as the real unit does) at ``rotation_hz``; the
rays of a firing column are cast from the sensor pose at its instant, so a moving vehicle
gives a distorted cloud exactly as a real sensor does. Each point's ``time`` (seconds after
the message stamp, the start of the sweep) is its laser's firing time in the decoder's
HDL-64E timing model (lasers fire in groups within 0.05 ms of the column's instant).

The beams are those of the shipped HDL-64E S2 calibration, every correction included
(sim/beams.py): a sweep is first a grid of raw readings (distance
counts of 2 mm and intensities, by firing and laser), which become either the points the ROS
Velodyne driver would publish (fields x, y, z, intensity (float32), ring (uint16, 0 = lowest
laser), time (float32), packed with point_step 22; rays without a return left out) or the
sensor's own data packets (sim/packets.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.spatial.transform import Rotation

from offroad_data.ingest.velodyne import read_calibration
from offroad_data.sim.beams import beam_model, decode_grid
from offroad_data.sim.config import LidarConfig
from offroad_data.sim.mesh import SceneCache
from offroad_data.sim.packets import COLUMNS_PER_PACKET, encode_packets
from offroad_data.sim.world import REFLECTIVITY

POINT_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "time"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 18],
        "itemsize": 22,
    }
)


@dataclass(frozen=True)
class Calibration:
    """Per-laser angles in radians, ordered by laser id."""

    elevation: np.ndarray  # (64,)
    azimuth_offset: np.ndarray  # (64,)
    ring: np.ndarray  # (64,) uint16, 0 = lowest elevation

    @property
    def n_lasers(self) -> int:
        return len(self.elevation)


@cache
def hdl64e_calibration() -> Calibration:
    """The shipped HDL-64E S2 calibration's angles (ROS Velodyne driver YAML layout)."""
    calib = read_calibration(None)
    return Calibration(elevation=calib.values("vert_correction"),
                       azimuth_offset=calib.values("rot_correction"), ring=calib.ring())


@dataclass(frozen=True)
class Readings:
    """One sweep as the sensor measured it, indexed [column, laser id]."""

    start: float  # seconds, the first firing
    counts: np.ndarray  # (columns, lasers) uint16 distance counts; 0 = no return
    intensity: np.ndarray  # (columns, lasers) uint8
    xyz: np.ndarray  # (columns, lasers, 3) the decoder's points (sensor frame, metres)


class Hdl64e:
    """Casts sweeps of the HDL-64E against a scene; poses come from a callable of time."""

    def __init__(self, config: LidarConfig, seed: int) -> None:
        self.config = config
        self.calib = hdl64e_calibration()
        self.n_columns = int(round(360.0 / config.azimuth_step_deg))
        self.beams = beam_model(self.n_columns)  # distance_resolution: checked by SimConfig
        self.sweep_time = 1.0 / config.rotation_hz
        k = np.arange(self.n_columns)
        self.column_time = k * (self.sweep_time / self.n_columns)  # seconds after sweep start
        # A point's time is its laser's firing time in the decoder's timing model: its
        # packet's first firing plus the laser's offset in the packet, within 0.05 ms of its
        # column's instant. Rays are cast from the pose at that instant: the vehicle moves
        # under 1 mm in 0.05 ms even at 20 m/s.
        first = (k // COLUMNS_PER_PACKET) * COLUMNS_PER_PACKET
        self.point_time = (self.column_time[first][:, None]
                           + self.beams.firing_offset[k % COLUMNS_PER_PACKET])
        self.directions = self.beams.direction  # (columns, lasers, 3) in the sensor frame
        self.mount_translation = np.asarray(config.mount_xyz, dtype=np.float64)
        self.mount_rotation = Rotation.from_euler("xyz", config.mount_rpy_deg, degrees=True)
        self.rng = np.random.default_rng([seed, 404])

    @property
    def rays_per_sweep(self) -> int:
        return self.n_columns * self.calib.n_lasers

    def scene_centre(self, start: float, pose_at) -> np.ndarray:
        """(2,) where the scene of the sweep starting at ``start`` is centred: the sensor's
        position at the sweep's middle firing."""
        base_p, base_r = pose_at(np.array([start + self.column_time[self.n_columns // 2]]))
        return (base_p + base_r.apply(self.mount_translation))[0, :2]

    def measure(self, scenes: SceneCache, start: float, pose_at) -> Readings:
        """The raw readings of the sweep starting at ``start`` seconds, and the points the
        decoder makes of them; ``pose_at(t) -> (p, Rotation)``."""
        cfg = self.config
        t = start + self.column_time
        base_p, base_r = pose_at(t)
        sensor_r = base_r * self.mount_rotation
        sensor_p = base_p + base_r.apply(self.mount_translation)
        scenes.update(self.scene_centre(start, pose_at))
        n_l = self.calib.n_lasers
        rot = sensor_r.as_matrix()
        rot_t = rot.transpose(0, 2, 1)  # (a batched matmul: about 9 times einsum's speed)
        d_world = np.matmul(self.directions, rot_t).reshape(-1, 3)
        origins = sensor_p[:, None, :] + np.matmul(self.beams.origin, rot_t)
        hit = scenes.cast(origins.reshape(-1, 3), d_world)
        t_hit = hit["t_hit"].astype(np.float64)
        ray = np.flatnonzero(np.isfinite(t_hit))
        # Every ray draws its noise, hit or not, so that a ray that flips between hit and
        # miss (grazing a crest: float rounding differs across CPUs and scene layouts)
        # changes no other ray's noise.
        range_noise = self.rng.normal(0.0, cfg.range_noise, len(t_hit))
        intensity_noise = self.rng.normal(0.0, cfg.intensity_noise, len(t_hit))
        rng_m = t_hit[ray] + range_noise[ray]
        counts = np.round(self.beams.counts(rng_m, ray // n_l, ray % n_l))
        ok = np.isfinite(counts) & (counts >= 1) & (counts <= 65535)
        ray, counts = ray[ok], counts[ok].astype(np.uint16)
        grid = np.zeros(self.n_columns * n_l, np.uint16)
        grid[ray] = counts
        # The points are the decoder's for these counts; range limits apply to them.
        xyz = decode_grid(self.beams.calib, self.beams.rotation,
                          np.maximum(grid, 1).reshape(self.n_columns, n_l)).reshape(-1, 3)
        dist = np.linalg.norm(xyz[ray], axis=1)
        out = (dist < cfg.min_range) | (dist > cfg.max_range)
        grid[ray[out]] = 0
        ray = ray[~out]
        cos_inc = np.abs(np.sum(hit["normal"][ray] * d_world[ray], axis=1))
        refl = REFLECTIVITY[hit["material"][ray]]
        intensity = 255.0 * refl * (0.35 + 0.65 * cos_inc)
        intensity += intensity_noise[ray]
        inten = np.zeros(self.n_columns * n_l, np.uint8)
        inten[ray] = np.clip(np.round(intensity), 0, 255)
        return Readings(start=start, counts=grid.reshape(self.n_columns, n_l),
                        intensity=inten.reshape(self.n_columns, n_l),
                        xyz=xyz.reshape(self.n_columns, n_l, 3))

    def points(self, readings: Readings) -> np.ndarray:
        """The readings as the driver's points (POINT_DTYPE), firing by firing."""
        col, laser = np.nonzero(readings.counts)
        xyz = readings.xyz[col, laser]
        out = np.empty(len(col), POINT_DTYPE)
        out["x"], out["y"], out["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        out["intensity"] = readings.intensity[col, laser]
        out["ring"] = self.calib.ring[laser]
        out["time"] = self.point_time[col, laser]
        return out

    def packets(self, readings: Readings, t0_ns: int) -> list[tuple[int, np.ndarray]]:
        """The readings as the sensor's data packets: (stamp ns, 1206 bytes) each, stamped
        with the time of its first firing; ``t0_ns`` is the bag time of simulated time 0."""
        first = np.arange(0, self.n_columns, COLUMNS_PER_PACKET)
        stamps = t0_ns + np.round((readings.start + self.column_time[first]) * 1e9).astype(np.int64)
        time_us = (stamps // 1000) % 3_600_000_000
        buf = encode_packets(self.beams.rotation, readings.counts, readings.intensity, time_us)
        return list(zip(stamps.tolist(), buf, strict=True))

    def sweep(self, scenes: SceneCache, start: float, pose_at) -> np.ndarray:
        """Points of the sweep starting at ``start`` seconds; ``pose_at(t) -> (p, Rotation)``."""
        return self.points(self.measure(scenes, start, pose_at))
