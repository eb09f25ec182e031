"""Velodyne HDL-64E model: the real per-laser calibration, a spinning sweep, motion distortion.

The head spins clockwise seen from above (as the real unit does) at ``rotation_hz``; each
firing column fires all 64 lasers at one instant, and each point keeps that instant as its
``time`` (seconds after the message stamp, which is the start of the sweep). Rays are cast
from the sensor pose *at that instant*, so a moving vehicle gives a distorted cloud exactly
as a real sensor does. Points are written in the sensor frame, as the ROS Velodyne driver
writes them: fields x, y, z, intensity (float32), ring (uint16, 0 = lowest laser), time
(float32), packed with point_step 22; rays without a return are left out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np
from ruamel.yaml import YAML
from scipy.spatial.transform import Rotation

from offroad_data.sim.config import LidarConfig
from offroad_data.sim.mesh import SceneCache
from offroad_data.sim.world import REFLECTIVITY

POINT_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "time"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 18],
        "itemsize": 22,
    }
)
CALIBRATION_FILE = "64e_s2.1-sztaki.yaml"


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
    """The shipped HDL-64E S2 calibration (ROS Velodyne driver YAML layout)."""
    text = resources.files("offroad_data.sim").joinpath("calib").joinpath(CALIBRATION_FILE).read_text()
    data = YAML(typ="safe").load(text)
    lasers = sorted(data["lasers"], key=lambda item: item["laser_id"])
    elevation = np.array([item["vert_correction"] for item in lasers])
    azimuth = np.array([item["rot_correction"] for item in lasers])
    ring = np.empty(len(lasers), np.uint16)
    ring[np.argsort(elevation, kind="stable")] = np.arange(len(lasers))
    return Calibration(elevation=elevation, azimuth_offset=azimuth, ring=ring)


class Hdl64e:
    """Casts sweeps of the HDL-64E against a scene; poses come from a callable of time."""

    def __init__(self, config: LidarConfig, seed: int) -> None:
        self.config = config
        self.calib = hdl64e_calibration()
        self.n_columns = int(round(360.0 / config.azimuth_step_deg))
        self.sweep_time = 1.0 / config.rotation_hz
        k = np.arange(self.n_columns)
        self.column_time = k * (self.sweep_time / self.n_columns)  # seconds after sweep start
        # Clockwise from straight behind: azimuth (counter-clockwise from +x) decreases.
        column_az = np.pi - 2 * np.pi * k / self.n_columns
        az = column_az[:, None] - self.calib.azimuth_offset[None, :]
        el = np.broadcast_to(self.calib.elevation[None, :], az.shape)
        # (columns, lasers, 3) unit directions in the sensor frame.
        self.directions = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1
        )
        self.mount_translation = np.asarray(config.mount_xyz, dtype=np.float64)
        self.mount_rotation = Rotation.from_euler("xyz", config.mount_rpy_deg, degrees=True)
        self.rng = np.random.default_rng([seed, 404])

    @property
    def rays_per_sweep(self) -> int:
        return self.n_columns * self.calib.n_lasers

    def sweep(self, scenes: SceneCache, start: float, pose_at) -> np.ndarray:
        """Points of the sweep starting at ``start`` seconds; ``pose_at(t) -> (p, Rotation)``."""
        cfg = self.config
        t = start + self.column_time
        base_p, base_r = pose_at(t)
        sensor_r = base_r * self.mount_rotation
        sensor_p = base_p + base_r.apply(self.mount_translation)
        scenes.update(sensor_p[self.n_columns // 2, :2])
        n_l = self.calib.n_lasers
        d_world = np.einsum("cij,clj->cli", sensor_r.as_matrix(), self.directions)
        origins = np.repeat(sensor_p, n_l, axis=0)
        hit = scenes.cast(origins, d_world.reshape(-1, 3))
        t_hit = hit["t_hit"].astype(np.float64)
        valid = np.isfinite(t_hit) & (t_hit >= cfg.min_range) & (t_hit <= cfg.max_range)
        rng_m = t_hit[valid] + self.rng.normal(0.0, cfg.range_noise, valid.sum())
        if cfg.distance_resolution > 0:
            rng_m = np.round(rng_m / cfg.distance_resolution) * cfg.distance_resolution
        dirs = self.directions.reshape(-1, 3)[valid]
        cos_inc = np.abs(np.sum(hit["normal"][valid] * d_world.reshape(-1, 3)[valid], axis=1))
        refl = REFLECTIVITY[hit["material"][valid]]
        intensity = 255.0 * refl * (0.35 + 0.65 * cos_inc)
        intensity += self.rng.normal(0.0, cfg.intensity_noise, len(intensity))
        out = np.empty(int(valid.sum()), POINT_DTYPE)
        xyz = dirs * rng_m[:, None]
        out["x"], out["y"], out["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        out["intensity"] = np.clip(np.round(intensity), 0, 255)
        out["ring"] = np.tile(self.calib.ring, self.n_columns)[valid]
        out["time"] = np.repeat(self.column_time, n_l)[valid]
        return out
