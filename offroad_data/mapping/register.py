"""Registration: refine GNSS/IMU poses by scan-to-local-map ICP, anchored to GNSS.

Each deskewed scan is voxel-downsampled (open3d) and aligned point-to-plane to a local map of
the last few registered scans (normals by open3d, correspondences by a KD-tree, Gauss-Newton
steps in numpy: one thread, so the same bag always gives the same poses), starting from the
previous refined pose moved by the GNSS/IMU increment. ICP alone drifts slowly and GNSS alone
jitters and wanders; the refined pose keeps ICP's shape and is pulled towards the GNSS/IMU
pose with a time constant of ``anchor_time`` seconds (translation and heading), so the map
neither drifts nor jumps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class RegisterConfig:
    enabled: bool = True
    scan_voxel: float = 1.2  # metres, the source cloud for ICP and the local map
    map_voxel: float = 0.4  # metres, the local map
    map_scans: int = 12  # scans kept in the local map
    target_every: int = 4  # the local map is rebuilt after this many scans
    map_range: float = 35.0  # metres around the sensor kept in the local map and the source
    max_correspondence: float = 0.5  # metres, between scans close in time
    # The guess from the GNSS/IMU increment is worse the longer the gap since the last scan
    # (a bag with sparse sweeps); correspondences reach this much further per second, capped.
    correspondence_per_s: float = 0.35
    correspondence_cap: float = 1.2
    max_iterations: int = 10
    converged: float = 1e-4  # stop when a step moves less than this (metres and radians)
    normal_radius: float = 1.0  # metres, for the local map's normals
    normal_neighbours: int = 10
    anchor_time: float = 20.0  # seconds: time constant of the pull towards GNSS/IMU
    min_fitness: float = 0.3  # below this the ICP result is discarded (GNSS/IMU increment kept)


@dataclass(frozen=True)
class Registration:
    pose: np.ndarray  # (4, 4) world <- lidar, refined
    fitness: float  # share of source points with a correspondence (0..1); nan: not run
    rmse: float  # inlier RMS residual, metres; nan: not run
    used_icp: bool


def _yaw(m: np.ndarray) -> float:
    return float(np.arctan2(m[1, 0], m[0, 0]))


class Registrar:
    """Keeps the local map and the anchor state between scans."""

    def __init__(self, config: RegisterConfig | None = None) -> None:
        self.config = config or RegisterConfig()
        # Each entry: the downsampled points of one registered scan in the world frame.
        self._map: deque[np.ndarray] = deque(maxlen=self.config.map_scans)
        self._target: tuple[cKDTree, np.ndarray, np.ndarray] | None = None
        self._since_target = 0
        self._prev_refined: np.ndarray | None = None
        self._prev_prior: np.ndarray | None = None
        self._prev_t: int | None = None

    def register(self, points: np.ndarray, prior: np.ndarray, t_ns: int) -> Registration:
        """Refine ``prior`` (4x4 world <- lidar from GNSS/IMU) for deskewed lidar points."""
        cfg = self.config
        if not cfg.enabled:
            return Registration(prior, np.nan, np.nan, False)
        r2 = points[:, 0] ** 2 + points[:, 1] ** 2
        pts = np.compress((r2 < cfg.map_range**2) & (r2 > 9.0), points, axis=0)  # not the body
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        source = cloud.voxel_down_sample(cfg.scan_voxel)
        if self._prev_refined is None:
            refined, fitness, rmse, used = prior, np.nan, np.nan, False
        else:
            guess = self._prev_refined @ np.linalg.inv(self._prev_prior) @ prior
            dt = (t_ns - self._prev_t) * 1e-9
            reach = min(cfg.correspondence_cap,
                        cfg.max_correspondence + cfg.correspondence_per_s * max(dt - 0.1, 0.0))
            refined, fitness, rmse, used = self._icp(source, guess, reach)
            refined = self._anchor(refined, prior, dt)
        self._prev_refined, self._prev_prior, self._prev_t = refined, prior, t_ns
        world = np.asarray(source.points) @ refined[:3, :3].T + refined[:3, 3]
        self._map.append(world)
        self._since_target += 1
        if self._target is None or self._since_target >= cfg.target_every:
            self._target = self._build_target()
            self._since_target = 0
        return Registration(refined, fitness, rmse, used)

    def _build_target(self) -> tuple[cKDTree, np.ndarray, np.ndarray]:
        """The local map: the last scans merged on a fine voxel grid, with normals."""
        cfg = self.config
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(self._map)))
        cloud = cloud.voxel_down_sample(cfg.map_voxel)
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
            radius=cfg.normal_radius, max_nn=cfg.normal_neighbours))
        points = np.asarray(cloud.points).copy()
        return cKDTree(points), points, np.asarray(cloud.normals).copy()

    def _icp(self, source: o3d.geometry.PointCloud, guess: np.ndarray, reach: float
             ) -> tuple[np.ndarray, float, float, bool]:
        """Point-to-plane ICP by Gauss-Newton with Cauchy weights (deterministic: one thread)."""
        cfg = self.config
        tree, tgt, normals = self._target
        src = np.asarray(source.points)
        pose = guess.copy()
        scale = reach / 3
        fitness, rmse = np.nan, np.nan
        for _ in range(cfg.max_iterations):
            p = src @ pose[:3, :3].T + pose[:3, 3]
            dist, idx = tree.query(p, distance_upper_bound=reach)
            ok = np.isfinite(dist)
            fitness = float(ok.mean()) if len(ok) else 0.0
            if ok.sum() < 30:
                break
            near = idx[ok]
            p, q, n = np.compress(ok, p, axis=0), tgt.take(near, axis=0), normals.take(near, axis=0)
            rmse = float(np.sqrt(np.mean(dist[ok] ** 2)))
            r = ((p - q) * n).sum(1)
            c = pose[:3, 3]
            jac = np.hstack([np.cross(p - c, n), n])  # d r / d (rotation about c, translation)
            w = 1.0 / (1.0 + (r / scale) ** 2)
            step = -np.linalg.solve(jac.T @ (w[:, None] * jac) + 1e-9 * np.eye(6), jac.T @ (w * r))
            rot = Rotation.from_rotvec(step[:3]).as_matrix()
            pose[:3, :3] = rot @ pose[:3, :3]
            pose[:3, 3] = rot @ (pose[:3, 3] - c) + c + step[3:]
            if np.linalg.norm(step) < cfg.converged:
                break
        if not fitness >= cfg.min_fitness:
            return guess, fitness, np.nan, False
        return pose, fitness, rmse, True

    def _anchor(self, refined: np.ndarray, prior: np.ndarray, dt: float) -> np.ndarray:
        """Pull translation and heading a little towards the GNSS/IMU prior."""
        gain = min(1.0, max(dt, 0.0) / self.config.anchor_time)
        out = refined.copy()
        out[:3, 3] += gain * (prior[:3, 3] - refined[:3, 3])
        dyaw = (_yaw(prior) - _yaw(refined) + np.pi) % (2 * np.pi) - np.pi
        rot = Rotation.from_euler("z", gain * dyaw).as_matrix()
        out[:3, :3] = rot @ refined[:3, :3]
        return out
