"""Simulate a drive and write it as a ROS bag with its ground truth beside it.

Steps: build the world (road, pits, obstacles) -> drive the expert through it -> derive GNSS
and IMU measurements -> stream every message in time order into the bag, casting each LiDAR
sweep when its turn comes -> write the ground truth. The bag and truth are written into a
temporary folder next to the output and renamed into place at the end, so an interrupted run
never leaves a half-written bag under the requested name.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from offroad_data import __version__
from offroad_data.atomic import staged
from offroad_data.errors import OffroadDataError
from offroad_data.groundtruth import truth_dir_for
from offroad_data.ingest.velodyne import VELODYNESCAN
from offroad_data.sim.bagwrite import BagSink
from offroad_data.sim.config import SimConfig
from offroad_data.sim.lidar import Hdl64e
from offroad_data.sim.mesh import SceneCache
from offroad_data.sim.sensors import gnss_fixes, imu_samples
from offroad_data.sim.truthwriter import write_truth
from offroad_data.sim.vehicle import drive
from offroad_data.sim.world import World

TF_TOPIC = "/tf_static"
BASE_FRAME = "base_link"


@dataclass(frozen=True)
class SimSummary:
    bag: Path
    truth: Path
    scans: int
    points: int
    gnss: int
    imu: int
    distance_m: float
    pits: int
    wall_s: float
    bag_bytes: int


def _tree_size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def sweep_starts(config: SimConfig) -> np.ndarray:
    """Start times (s) of the published sweeps; each must end within the drive."""
    sweep = 1.0 / config.lidar.rotation_hz
    n = int(np.floor((config.duration - sweep) * config.scan_rate + 1e-9)) + 1
    return np.arange(max(n, 0)) / config.scan_rate


def simulate(config: SimConfig, out: str | Path, *, overwrite: bool = False,
             progress: bool = True) -> SimSummary:
    """Simulate the drive described by ``config`` into the bag ``out`` and its truth folder."""
    wall0 = time.perf_counter()
    out = Path(out)
    truth = truth_dir_for(out)
    for target in (out, truth):
        if target.exists() and not overwrite:
            raise OffroadDataError(f"{target} already exists; pass --overwrite to replace it")
    if not out.parent.exists():
        raise OffroadDataError(f"output folder {out.parent} does not exist")
    if len(sweep_starts(config)) == 0:
        raise OffroadDataError(
            f"duration {config.duration} s is shorter than one sweep ({1 / config.lidar.rotation_hz} s)"
        )
    with staged([out, truth]) as (bag_tmp, truth_tmp):
        summary = _simulate_into(config, bag_tmp, truth_tmp, progress)
    return SimSummary(bag=out, truth=truth, wall_s=time.perf_counter() - wall0,
                      bag_bytes=_tree_size(out), **summary)


def _simulate_into(config: SimConfig, bag_path: Path, truth_path: Path,
                   progress: bool) -> dict:
    v = config.vehicle
    world = World(config, road_length=v.speed_max * config.duration + 150.0)
    traj = drive(world, config.duration, 1.0 / config.imu.rate_hz)
    gnss = gnss_fixes(traj, config.gnss, config.seed)
    imu = imu_samples(traj, config.imu, config.seed)
    lidar = Hdl64e(config.lidar, config.seed)
    scenes = SceneCache(world, config.lidar.max_range)
    starts = sweep_starts(config)
    # the whole drive is known: the scenes of the tiles to come can share their building
    scenes.expect(np.array([lidar.scene_centre(float(t), traj.pose_at) for t in starts]))
    t0 = config.start_time_ns

    def ns(t: float) -> int:
        return t0 + int(round(t * 1e9))

    # Every message in order of its bag time: (time_ns, priority, kind, index).
    events = [(ns(0.0), 0, "tf", 0)]
    events += [(ns(t), 1, "imu", k) for k, t in enumerate(imu.t)]
    events += [(ns(t), 2, "gnss", k) for k, t in enumerate(gnss.t)]
    events += [(ns(t + lidar.sweep_time), 3, "scan", k) for k, t in enumerate(starts)]
    events.sort()

    sink = BagSink(bag_path, config.format, config.compression, config.storage)
    lc, gc, ic = config.lidar, config.gnss, config.imu
    sink.add_topic(TF_TOPIC, "tf2_msgs/msg/TFMessage", latching=True)
    sink.add_topic(ic.topic, "sensor_msgs/msg/Imu")
    sink.add_topic(gc.topic, "sensor_msgs/msg/NavSatFix")
    packets = lc.format == "packets"
    lidar_topic = lc.packets_topic if packets else lc.topic
    sink.add_topic(lidar_topic, VELODYNESCAN if packets else "sensor_msgs/msg/PointCloud2")
    lidar_quat = lidar.mount_rotation.as_quat()
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    transforms = [
        (BASE_FRAME, lc.frame_id, np.asarray(lc.mount_xyz), lidar_quat),
        (BASE_FRAME, gc.frame_id, np.asarray(gc.mount_xyz), identity),
        (BASE_FRAME, ic.frame_id, np.asarray(ic.mount_xyz), identity),
    ]
    scans: list[tuple[int, int]] = []
    points = 0
    bar = tqdm(total=len(starts), desc="simulate", unit="scan", disable=not progress,
               leave=False)
    try:
        for time_ns, _, kind, k in events:
            if kind == "tf":
                sink.write(TF_TOPIC, time_ns, sink.tf_static(time_ns, TF_TOPIC, transforms))
            elif kind == "imu":
                sink.write(ic.topic, time_ns, sink.imu(
                    time_ns, ic.frame_id, ic.topic, imu.quat[k], imu.angular_velocity[k],
                    imu.linear_acceleration[k], imu.orientation_var, imu.angular_velocity_var,
                    imu.linear_acceleration_var))
            elif kind == "gnss":
                sink.write(gc.topic, time_ns, sink.navsatfix(
                    time_ns, gc.frame_id, gc.topic, gnss.lat[k], gnss.lon[k], gnss.alt[k],
                    gnss.covariance_enu))
            else:
                readings = lidar.measure(scenes, float(starts[k]), traj.pose_at)
                stamp = ns(float(starts[k]))
                if packets:
                    msg = sink.velodynescan(stamp, lc.frame_id, lidar_topic,
                                            lidar.packets(readings, t0))
                    n = int(np.count_nonzero(readings.counts))
                else:
                    pts = lidar.points(readings)
                    msg = sink.pointcloud2(stamp, lc.frame_id, lidar_topic, pts)
                    n = len(pts)
                sink.write(lidar_topic, time_ns, msg)
                scans.append((stamp, n))
                points += n
                bar.update(1)
    finally:
        bar.close()
        sink.close()
    meta = {
        "tool": f"offroad-data {__version__}",
        "frames": {
            "world": "ENU at the datum",
            "base_link": "on the ground below the rear-axle centre, REP-103",
            **{child: {"parent": parent, "xyz": [float(a) for a in xyz],
                       "quat_xyzw": [float(a) for a in q]}
               for parent, child, xyz, q in transforms},
        },
        "topics": {"lidar": lidar_topic, "gnss": gc.topic, "imu": ic.topic, "tf_static": TF_TOPIC},
        "lidar": {"model": "Velodyne HDL-64E S2", "frame_id": lc.frame_id, "format": lc.format,
                  "columns": lidar.n_columns,
                  "lasers": lidar.calib.n_lasers, "sweep_s": lidar.sweep_time,
                  "stamp": "start of the sweep; point time = seconds after the stamp"},
    }
    write_truth(truth_path, world=world, traj=traj, gnss=gnss, scans=scans, start_ns=t0,
                meta=meta)
    step = np.hypot(*np.diff(traj.position[:, :2], axis=0).T)
    n_pits = json.loads((truth_path / "truth.json").read_text())["summary"]["pits"]
    return {"scans": len(scans), "points": points, "gnss": len(gnss.t), "imu": len(imu.t),
            "distance_m": float(step.sum()), "pits": n_pits}
