"""The simulated sensors against the simulator's ground truth."""

from __future__ import annotations

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation, Slerp


def _extrinsic(drive, child: str):
    (_, msg), = drive.messages("/tf_static")
    tr = next(t.transform for t in msg.transforms if t.child_frame_id == child)
    p = np.array([tr.translation.x, tr.translation.y, tr.translation.z])
    r = Rotation.from_quat([tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w])
    return p, r


class TruePoses:
    """Linear position and SLERP rotation between the truth poses (written at 100 Hz)."""

    def __init__(self, drive):
        poses = drive.table("poses")
        self.t = poses["t_ns"].to_numpy()
        self.p = poses[["x", "y", "z"]].to_numpy()
        self.slerp = Slerp((self.t - self.t[0]) * 1e-9,
                           Rotation.from_quat(poses[["qx", "qy", "qz", "qw"]].to_numpy()))

    def __call__(self, t_ns: np.ndarray):
        t_ns = np.asarray(t_ns, dtype=np.float64)
        p = np.stack([np.interp(t_ns, self.t, self.p[:, k]) for k in range(3)], 1)
        return p, self.slerp((t_ns - self.t[0]) * 1e-9)


def world_points(drive, *, per_point_time: bool = True):
    """Every LiDAR point in the world frame, with its time and the sensor position."""
    poses = TruePoses(drive)
    mount_p, mount_r = _extrinsic(drive, "velodyne")
    out = []
    for stamp, pts in drive.clouds():
        xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
        dt = pts["time"].astype(np.float64) if per_point_time else np.zeros(len(pts))
        t = stamp + dt * 1e9
        base_p, base_r = poses(t)
        world = base_p + base_r.apply(mount_r.apply(xyz) + mount_p)
        sensor = base_p + base_r.apply(mount_p)
        out.append((world, sensor, pts))
    return out


def _grid_lookup(drive, name: str, xy: np.ndarray, bilinear: bool = True):
    info = drive.truth_info()["grid"]
    T = np.asarray(info["T_world_grid"])
    grid = drive.grids()[name].astype(np.float64)
    col = (xy[:, 0] - T[0, 2]) / T[0, 0] - 0.5
    row = (xy[:, 1] - T[1, 2]) / T[1, 1] - 0.5
    if not bilinear:
        r = np.clip(np.floor(row + 0.5).astype(int), 0, grid.shape[0] - 1)
        c = np.clip(np.floor(col + 0.5).astype(int), 0, grid.shape[1] - 1)
        return grid[r, c]
    r0 = np.clip(np.floor(row).astype(int), 0, grid.shape[0] - 2)
    c0 = np.clip(np.floor(col).astype(int), 0, grid.shape[1] - 2)
    fr, fc = row - r0, col - c0
    return ((grid[r0, c0] * (1 - fc) + grid[r0, c0 + 1] * fc) * (1 - fr)
            + (grid[r0 + 1, c0] * (1 - fc) + grid[r0 + 1, c0 + 1] * fc) * fr)


def _inside_grid(drive, xy: np.ndarray) -> np.ndarray:
    info = drive.truth_info()["grid"]
    T = np.asarray(info["T_world_grid"])
    col = (xy[:, 0] - T[0, 2]) / T[0, 0]
    row = (xy[:, 1] - T[1, 2]) / T[1, 1]
    return (col > 1) & (col < info["width"] - 1) & (row > 1) & (row < info["height"] - 1)


def _near_obstacle(drive, xy: np.ndarray, pad: float) -> np.ndarray:
    obs = drive.table("obstacles")
    reach = np.maximum(obs["radius"], obs["crown_radius"]).to_numpy() + pad
    d2 = ((xy[:, None, :] - obs[["x", "y"]].to_numpy()[None]) ** 2).sum(-1)
    return (d2 < reach[None] ** 2).any(1)


def _near_pit(drive, xy: np.ndarray, pad: float) -> np.ndarray:
    pits = drive.table("pits")
    reach = np.maximum(pits["half_length"], pits["half_width"]).to_numpy() + pad
    d2 = ((xy[:, None, :] - pits[["x", "y"]].to_numpy()[None]) ** 2).sum(-1)
    return (d2 < reach[None] ** 2).any(1)


def test_points_placed_with_true_poses_land_on_the_true_terrain(drive_ros1):
    residuals = []
    for world, sensor, _ in world_points(drive_ros1):
        horiz = np.hypot(*(world[:, :2] - sensor[:, :2]).T)
        keep = (horiz > 4) & (horiz < 30)
        w = world[keep]
        w = w[_inside_grid(drive_ros1, w[:, :2])]
        keep = ~_near_obstacle(drive_ros1, w[:, :2], 0.5) & ~_near_pit(drive_ros1, w[:, :2], 0.3)
        w = w[keep]
        residuals.append(w[:, 2] - _grid_lookup(drive_ros1, "terrain", w[:, :2]))
    res = np.concatenate(residuals)
    assert len(res) > 100_000
    # Range noise is 2 cm along the ray; mostly grazing rays, so less vertically.
    assert abs(np.median(res)) < 0.005
    assert np.sqrt(np.mean(res**2)) < 0.015
    assert np.percentile(np.abs(res), 99.9) < 0.06


def _trunk_residuals(drive, per_point_time: bool):
    obs = drive.table("obstacles")
    trees = obs[obs["kind"] == "tree"]
    res, times = [], []
    for world, _, pts in world_points(drive, per_point_time=per_point_time):
        for _, tree in trees.iterrows():
            dxy = world[:, :2] - [tree["x"], tree["y"]]
            dist = np.hypot(*dxy.T)
            top = tree["height"] - 1.2 * tree["crown_radius"]
            sel = (dist < tree["radius"] + 0.6) & (world[:, 2] > tree["z"] + 0.4) & (
                world[:, 2] < tree["z"] + top - 0.3)
            res.append(dist[sel] - tree["radius"])
            times.append(pts["time"][sel])
    return np.concatenate(res), np.concatenate(times)


def test_sweep_timing_matters_trunks_sharp_only_with_per_point_time(drive_ros1):
    res, _ = _trunk_residuals(drive_ros1, per_point_time=True)
    assert len(res) > 300
    # A ten-sided trunk is up to 5 % of its radius inside the true circle; noise is 2 cm.
    assert abs(np.median(res)) < 0.02
    assert np.percentile(np.abs(res), 90) < 0.06
    late_res, t = _trunk_residuals(drive_ros1, per_point_time=False)
    late = t > 0.06  # the vehicle (>= 2 m/s) has moved >= 12 cm since the stamp
    assert late.sum() > 100
    assert np.median(np.abs(late_res[late])) > 0.08


def test_pits_show_as_low_or_missing_returns(drive_ros1):
    pits = drive_ros1.table("pits")
    worlds = np.concatenate([w for w, _, _ in world_points(drive_ros1)])
    sensors = np.concatenate([s for _, s, _ in world_points(drive_ros1)])
    seen = 0
    for _, pit in pits.iterrows():
        d_pit = np.hypot(sensors[:, 0] - pit["x"], sensors[:, 1] - pit["y"])
        if d_pit.min() > 20:
            continue  # never came close: not seen at useful range
        seen += 1
        dx, dy = worlds[:, 0] - pit["x"], worlds[:, 1] - pit["y"]
        c, s = np.cos(pit["yaw"]), np.sin(pit["yaw"])
        u = (dx * c + dy * s) / pit["half_length"]
        v = (-dx * s + dy * c) / pit["half_width"]
        inner = np.hypot(u, v) < 0.6
        rim = (np.hypot(u, v) > 1.3) & (np.hypot(u, v) < 2.0)
        assert rim.sum() > 20
        rim_z = np.median(worlds[rim, 2])
        if inner.sum() < 5:
            continue  # a shadow: no return from inside the pit
        # Whatever is seen inside the pit lies well below its rim.
        assert np.median(worlds[inner, 2]) < rim_z - 0.5 * pit["depth"]
        assert np.all(worlds[inner, 2] < rim_z + 0.05)
    assert seen >= 2


def test_gnss_fixes_back_in_the_local_frame_lie_within_the_noise(drive):
    cfg = drive.config.gnss
    fixes = drive.messages("/gnss/fix")
    lat = np.array([m.latitude for _, m in fixes])
    lon = np.array([m.longitude for _, m in fixes])
    alt = np.array([m.altitude for _, m in fixes])
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, cfg.datum_lat, cfg.datum_lon, cfg.datum_alt)
    enu = np.stack([e, n, u], 1)
    truth = drive.table("gnss")
    true = truth[["true_e", "true_n", "true_u"]].to_numpy()
    bias = truth[["bias_e", "bias_n", "bias_u"]].to_numpy()
    # The antenna truth agrees with the vehicle pose and the mount.
    poses = TruePoses(drive)
    mount_p, _ = _extrinsic(drive, "gnss_link")
    base_p, base_r = poses(truth["t_ns"].to_numpy())
    assert np.abs(base_p + base_r.apply(mount_p) - true).max() < 1e-6
    err = enu - true
    horiz = np.hypot(err[:, 0], err[:, 1])
    assert horiz.max() < 4 * np.hypot(cfg.bias, cfg.bias)
    white = err - bias
    assert np.std(white[:, 0]) < 1.5 * cfg.white_noise
    assert np.std(white[:, 0]) > 0.5 * cfg.white_noise
    cov = np.array([m.position_covariance for _, m in fixes])
    assert np.allclose(cov[:, 0], cfg.bias**2 + cfg.white_noise**2)
    assert {m.status.status for _, m in fixes} == {0}
    assert {m.position_covariance_type for _, m in fixes} == {2}


def test_imu_agrees_with_the_true_motion(drive):
    msgs = drive.messages("/imu/data")
    t = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs])
    q = np.array([[m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w]
                  for _, m in msgs])
    gyro = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                     for _, m in msgs])
    acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y,
                     m.linear_acceleration.z] for _, m in msgs])
    poses = TruePoses(drive)
    _, r_true = poses(t)
    err = (r_true.inv() * Rotation.from_quat(q)).magnitude()
    assert np.degrees(err).max() < 1.0
    # Yaw rate from the true headings.
    yaw = np.unwrap(r_true.as_euler("ZYX")[:, 0])
    yaw_rate = np.gradient(yaw, t * 1e-9)
    inner = slice(5, -5)
    assert np.abs(gyro[inner, 2] - yaw_rate[inner]).mean() < 0.01
    # At rest on gentle ground the specific force is about 1 g, mostly along z.
    assert np.abs(np.linalg.norm(acc[inner], axis=1) - 9.81).mean() < 0.3
    assert (acc[inner, 2] > 9.0).all()


def test_driver_steers_around_every_pit(drive_ros1):
    from offroad_data.sim.vehicle import Trajectory, wheel_tracks

    poses = drive_ros1.table("poses")
    traj = Trajectory(t=(poses["t_ns"] - poses["t_ns"][0]).to_numpy() * 1e-9,
                      position=poses[["x", "y", "z"]].to_numpy(),
                      quat=poses[["qx", "qy", "qz", "qw"]].to_numpy(),
                      speed=poses["speed"].to_numpy(), steer=poses["steer"].to_numpy(),
                      s=poses["s"].to_numpy())
    wheels = wheel_tracks(traj, drive_ros1.config).reshape(-1, 2)
    pits = drive_ros1.table("pits")
    passed = 0
    for _, pit in pits.iterrows():
        dx, dy = wheels[:, 0] - pit["x"], wheels[:, 1] - pit["y"]
        c, s = np.cos(pit["yaw"]), np.sin(pit["yaw"])
        rho = np.hypot((dx * c + dy * s) / pit["half_length"], (-dx * s + dy * c) / pit["half_width"])
        assert rho.min() > 1.0, f"a wheel enters the {pit['kind']} at s = {pit['s']:.1f} m"
        passed += np.hypot(dx, dy).min() < 4.0
    assert passed >= 1


def test_truth_masks_match_the_listed_pits_and_obstacles(drive_ros1):
    grids = drive_ros1.grids()
    info = drive_ros1.truth_info()["grid"]
    T = np.asarray(info["T_world_grid"])
    rows, cols = np.nonzero(grids["negative_obstacles"])
    xy = np.stack([T[0, 0] * (cols + 0.5) + T[0, 2], T[1, 1] * (rows + 0.5) + T[1, 2]], 1)
    assert len(xy) > 0
    assert _near_pit(drive_ros1, xy, 0.0).all()
    rows, cols = np.nonzero(grids["positive_obstacles"])
    xy = np.stack([T[0, 0] * (cols + 0.5) + T[0, 2], T[1, 1] * (rows + 0.5) + T[1, 2]], 1)
    obs = drive_ros1.table("obstacles")
    d2 = ((xy[:, None, :] - obs[["x", "y"]].to_numpy()[None]) ** 2).sum(-1)
    assert (d2 < obs["radius"].to_numpy()[None] ** 2).any(1).all()
    # Road cells carry the road's height profile: inside the pits, terrain is the lowest.
    terrain = grids["terrain"]
    assert terrain[grids["negative_obstacles"] == 1].mean() < terrain[grids["road"] == 1].mean()
