"""GNSS and IMU measurements of a true trajectory.

GNSS: antenna position plus white noise plus a first-order Gauss-Markov bias (slow drift),
converted to WGS-84 around the datum. IMU: orientation relative to ENU (REP-145) with small
attitude-filter errors, angular velocity and specific force in the IMU frame with white noise
and constant biases. Both are evaluated at their own rates from the trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from offroad_data.mapping.geodesy import enu_to_geodetic
from offroad_data.sim.config import GnssConfig, ImuConfig
from offroad_data.sim.vehicle import Trajectory

GRAVITY = 9.80665


@dataclass(frozen=True)
class GnssFixes:
    t: np.ndarray  # (K,) seconds
    lat: np.ndarray  # (K,) degrees
    lon: np.ndarray
    alt: np.ndarray  # metres above the ellipsoid
    true_enu: np.ndarray  # (K, 3) antenna, metres
    bias_enu: np.ndarray  # (K, 3) metres
    covariance_enu: np.ndarray  # (3,) variances, metres^2


@dataclass(frozen=True)
class ImuSamples:
    t: np.ndarray  # (K,) seconds
    quat: np.ndarray  # (K, 4) world <- imu, measured, (x, y, z, w)
    angular_velocity: np.ndarray  # (K, 3) rad/s in the imu frame
    linear_acceleration: np.ndarray  # (K, 3) m/s^2 in the imu frame (specific force)
    orientation_var: np.ndarray  # (3,) rad^2
    angular_velocity_var: float
    linear_acceleration_var: float


def _sample_times(traj: Trajectory, rate: float) -> np.ndarray:
    n = int(np.floor(traj.t[-1] * rate + 1e-9)) + 1
    return np.arange(n) / rate


def gnss_fixes(traj: Trajectory, cfg: GnssConfig, seed: int) -> GnssFixes:
    """Fixes at ``cfg.rate_hz`` with white noise and a drifting bias, in WGS-84."""
    rng = np.random.default_rng([seed, 505])
    t = _sample_times(traj, cfg.rate_hz)
    p, r = traj.pose_at(t)
    antenna = p + r.apply(np.asarray(cfg.mount_xyz, dtype=np.float64))
    sigma_b = np.array([cfg.bias, cfg.bias, cfg.vertical_bias])
    phi = np.exp(-1.0 / (cfg.rate_hz * cfg.bias_time_constant))
    bias = np.empty((len(t), 3))
    bias[0] = rng.normal(0.0, sigma_b)
    steps = rng.normal(0.0, 1.0, (len(t), 3)) * sigma_b * np.sqrt(1.0 - phi * phi)
    for k in range(1, len(t)):
        bias[k] = phi * bias[k - 1] + steps[k]
    white = rng.normal(0.0, cfg.white_noise, (len(t), 3)) * np.array([1.0, 1.0, 1.5])
    measured = antenna + bias + white
    lat, lon, alt = enu_to_geodetic(measured, cfg.datum_lat, cfg.datum_lon, cfg.datum_alt)
    var = sigma_b**2 + (cfg.white_noise * np.array([1.0, 1.0, 1.5])) ** 2
    return GnssFixes(t, lat, lon, alt, antenna, bias, var)


def imu_samples(traj: Trajectory, cfg: ImuConfig, seed: int) -> ImuSamples:
    """Orientation, angular velocity and specific force at ``cfg.rate_hz``."""
    rng = np.random.default_rng([seed, 606])
    t = _sample_times(traj, cfg.rate_hz)
    h = 1.0 / cfg.rate_hz
    lever = np.asarray(cfg.mount_xyz, dtype=np.float64)
    # Central differences on a finer lattice around each sample time.
    dt = 0.2 * h
    p_m, r_m = traj.pose_at(t - dt)
    p_0, r_0 = traj.pose_at(t)
    p_p, r_p = traj.pose_at(t + dt)
    imu_m = p_m + r_m.apply(lever)
    imu_0 = p_0 + r_0.apply(lever)
    imu_p = p_p + r_p.apply(lever)
    # Differences taken at the ends of the drive use the clamped poses: one-sided there.
    lo = np.clip(t - dt, traj.t[0], traj.t[-1])
    hi = np.clip(t + dt, traj.t[0], traj.t[-1])
    span = np.maximum(hi - lo, 1e-9)
    accel = (imu_p - 2 * imu_0 + imu_m) / (dt * dt)
    accel[(t - dt < traj.t[0]) | (t + dt > traj.t[-1])] = 0.0
    omega = (r_m.inv() * r_p).as_rotvec() / span[:, None]  # body frame, base_link
    specific = r_0.inv().apply(accel + np.array([0.0, 0.0, GRAVITY]))
    gyro_bias = rng.normal(0.0, cfg.gyro_bias, 3)
    accel_bias = rng.normal(0.0, cfg.accel_bias, 3)
    omega = omega + gyro_bias + rng.normal(0.0, cfg.gyro_noise, omega.shape)
    specific = specific + accel_bias + rng.normal(0.0, cfg.accel_noise, specific.shape)
    att_sigma = np.radians([cfg.tilt_noise_deg, cfg.tilt_noise_deg, cfg.yaw_noise_deg])
    err = Rotation.from_rotvec(rng.normal(0.0, 1.0, (len(t), 3)) * att_sigma)
    quat = (r_0 * err).as_quat()
    return ImuSamples(
        t=t,
        quat=quat,
        angular_velocity=omega,
        linear_acceleration=specific,
        orientation_var=att_sigma**2,
        angular_velocity_var=cfg.gyro_noise**2,
        linear_acceleration_var=cfg.accel_noise**2,
    )
