"""Drive sources of the mapping chain: what its loop reads of a drive, whatever the format.

A ``DriveSource`` is a pose stream (base_link in the ENU world at any time), the LiDAR's
mount in base_link and the sweeps in recorded order, one in memory at a time. ``open_source``
opens one from ROS bags (topics found by type; GNSS and IMU, or odometry; /tf_static or
``--calib``) or from a KITTI raw drive (OXTS records; calib_imu_to_velo.txt). Both give
positions through the same geodesy, datum and jump checks (``poses.geodetic_track``).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from offroad_data.errors import OffroadDataError
from offroad_data.ingest import kitti
from offroad_data.ingest.bags import (
    IngestReport,
    Scan,
    find_topics,
    messages,
    messages_of,
    open_bag,
    read_tf_static,
    scan_decoder,
)
from offroad_data.ingest.extrinsics import Extrinsic, resolve_extrinsic
from offroad_data.mapping.deskew import azimuth_times
from offroad_data.mapping.mapconfig import MapConfig
from offroad_data.mapping.poses import (
    Datum,
    OrientationTrack,
    PoseStream,
    geodetic_track,
    read_gnss,
    read_imu,
    read_odometry,
)

# What the chain maps: the file(s) of one ROS bag, or a KITTI raw drive.
MapInput = Sequence[str | Path] | kitti.KittiDrive
# Options that name bag topics or raw packets: a KITTI drive has none of them.
BAG_ONLY = {"lidar_topic": "--lidar-topic", "gnss_topic": "--gnss-topic",
            "imu_topic": "--imu-topic", "odom_topic": "--odom-topic",
            "lidar_calib": "--lidar-calib"}


@dataclass
class DriveSource:
    """What the chain's loop reads of one drive."""

    lidar_name: str  # the LiDAR topic, or the drive's velodyne folder: named in the report
    stream: PoseStream  # base_link in the world at any time
    lidar: Extrinsic  # the LiDAR's pose in base_link
    scans: Iterator[Scan]  # in recorded order
    total: int  # sweeps the drive holds
    seconds: float  # the recording's length
    topics: dict[str, Any]  # sources and frames, for map.json


def input_names(inputs: MapInput) -> list[str]:
    """The file(s) or folder an input is, for errors and map.json."""
    if isinstance(inputs, kitti.KittiDrive):
        return [str(inputs.folder)]
    return [str(b) for b in inputs]


@contextmanager
def open_source(inputs: MapInput, cfg: MapConfig, report: IngestReport
                ) -> Iterator[DriveSource]:
    """The drive source of a bag (its files) or a KITTI drive, open while in the block."""
    if isinstance(inputs, kitti.KittiDrive):
        yield kitti_source(inputs, cfg, report)
    else:
        with bag_source(inputs, cfg, report) as source:
            yield source


@contextmanager
def bag_source(bags: Sequence[str | Path], cfg: MapConfig, report: IngestReport
               ) -> Iterator[DriveSource]:
    """GNSS/IMU (or odometry) poses, extrinsics and the decoded LiDAR topic of ROS bag(s)."""
    with open_bag(bags) as reader:
        topics = find_topics(reader, lidar=cfg.lidar_topic, gnss=cfg.gnss_topic,
                             imu=cfg.imu_topic, odom=cfg.odom_topic)
        side = read_side_topics(reader, topics)
        tf = read_tf_static(side[topics.tf_static]) if topics.tf_static else {}
        frames = {"lidar": _first_frame(reader, topics.lidar),
                  "gnss": side[topics.gnss][0][2].header.frame_id if topics.gnss else None,
                  "imu": side[topics.imu][0][2].header.frame_id if topics.imu else None}
        datum = Datum(*cfg.datum) if cfg.datum else None
        if topics.gnss is not None:
            positions = read_gnss(side[topics.gnss], topics.gnss, report, datum,
                                  cfg.max_lost_share)
            position_frame = resolve_extrinsic(frames["gnss"], tf, cfg.calib, topics.gnss)
        else:
            positions, _ = read_odometry(side[topics.odom], topics.odom, report)
            position_frame = Extrinsic.identity()
        if topics.imu is not None:
            orientations = read_imu(side[topics.imu], topics.imu, report)
            orientation_frame = resolve_extrinsic(frames["imu"], tf, cfg.calib, topics.imu)
        else:
            _, orientations = read_odometry(side[topics.odom], topics.odom, report)
            orientation_frame = Extrinsic.identity()
        stream = PoseStream(positions, orientations, position_frame=position_frame,
                            orientation_frame=orientation_frame)
        lidar = resolve_extrinsic(frames["lidar"], tf, cfg.calib, topics.lidar)
        decode = scan_decoder(reader, topics.lidar, cfg.lidar_calib)
        scans = (decode(msg, index, topics.lidar)
                 for index, _, msg in messages(reader, topics.lidar))
        yield DriveSource(
            lidar_name=topics.lidar, stream=stream, lidar=lidar, scans=scans,
            total=next(c.msgcount for c in reader.connections if c.topic == topics.lidar),
            seconds=(reader.end_time - reader.start_time) * 1e-9,
            topics={**asdict(topics), "frames": frames})


def kitti_source(drive: kitti.KittiDrive, cfg: MapConfig, report: IngestReport
                 ) -> DriveSource:
    """OXTS poses, the calibrated Velodyne mount and the sweeps of a KITTI raw drive.

    base_link is the OXTS IMU frame. The sweeps carry no per-point time: with deskewing on,
    each point gets the time its azimuth implies for a clockwise spin that starts straight
    behind and faces forward at the stamp, over the sweep's period (its end minus start stamp
    where the drive has them, else ``sweep_s``).
    """
    given = [opt for key, opt in BAG_ONLY.items() if getattr(cfg, key) is not None]
    if given:
        raise OffroadDataError(f"{drive.folder}: {', '.join(given)} name bag topics or raw "
                               "packets; a KITTI drive has none")
    if drive.calib is None:
        raise OffroadDataError(f"{drive.folder}: no calibration (calib_imu_to_velo.txt) given")
    name = str(drive.folder / kitti.OXTS)
    if drive.lost_scans:
        report.add(f"{drive.folder / kitti.VELO}: scans lost in recording (an empty "
                   "timestamp line and no file)", drive.lost_scans)
    if drive.lost_oxts:
        report.add(f"{name}: records lost in recording (an empty timestamp line and no file)",
                   drive.lost_oxts)
    positions, orientations = oxts_tracks(kitti.read_oxts(drive), name, report,
                                          Datum(*cfg.datum) if cfg.datum else None,
                                          cfg.max_lost_share)
    # KITTI's OXTS records and Velodyne sweeps are not stamped together: the last sweep
    # ends after the last record (and the first begins before the first), so the poses go
    # on for one OXTS period past either end, at the end's velocity and turn rate
    period = int(np.median(np.diff(orientations.t_ns)))
    stream = PoseStream(positions, orientations, position_frame=Extrinsic.identity(),
                        orientation_frame=Extrinsic.identity(), extrapolate_ns=period)
    lidar = kitti.read_calib(drive.calib)
    first = min(int(drive.scan_ns[0]), int(drive.oxts_ns[0]))
    last = max(int(drive.scan_ns[-1]), int(drive.oxts_ns[-1]))
    scans = kitti.scans(drive)
    if cfg.deskew:
        scans = (_timed(scan, drive, cfg.sweep_s) for scan in scans)
    return DriveSource(
        lidar_name=str(drive.folder / kitti.VELO), stream=stream, lidar=lidar, scans=scans,
        total=len(drive.scan_files), seconds=(last - first) * 1e-9,
        topics={"kitti": str(drive.folder), "lidar": kitti.VELO, "gnss": kitti.OXTS,
                "imu": kitti.OXTS, "odom": None, "tf_static": None, "calib": str(drive.calib),
                "frames": {"lidar": "velodyne", "gnss": "imu", "imu": "imu"}})


def _timed(scan: Scan, drive: kitti.KittiDrive, sweep_s: float) -> Scan:
    """The scan with per-point times (s after its stamp) from the azimuths: a clockwise spin
    from straight behind, facing forward at the stamp, over the sweep's own period where the
    drive has its start and end stamps."""
    k = scan.index
    if drive.sweep_start_ns is not None and drive.sweep_end_ns is not None \
            and 0 < drive.sweep_end_ns[k] - drive.sweep_start_ns[k] < 1e9:
        sweep_s = (drive.sweep_end_ns[k] - drive.sweep_start_ns[k]) * 1e-9
    return replace(scan, time=azimuth_times(scan.xyz, sweep_s) - sweep_s / 2)


def oxts_tracks(rec: kitti.OxtsRecords, name: str, report: IngestReport,
                datum: Datum | None, max_lost_share: float
                ) -> tuple[Any, OrientationTrack]:
    """OXTS records as a position track (ENU at the datum, the toolkit's geodesy and jump
    checks) and an orientation track (roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll),
    already relative to ENU); records with NaN or out of time order are skipped, counted."""
    ok = np.isfinite(np.column_stack([rec.lat_deg, rec.lon_deg, rec.alt_m, rec.rpy_rad]))
    ok = ok.all(axis=1)
    if (~ok).any():
        report.add(f"{name}: records with NaN, skipped", int((~ok).sum()))
    ordered = np.ones(len(ok), bool)
    last = None
    for k in np.flatnonzero(ok):  # strictly increasing stamps among the finite records
        if last is not None and rec.t_ns[k] <= last:
            ordered[k] = False
        else:
            last = rec.t_ns[k]
    if (ok & ~ordered).any():
        report.add(f"{name}: records out of time order, skipped", int((ok & ~ordered).sum()))
    keep = ok & ordered
    t = rec.t_ns[keep]
    positions = geodetic_track(t, rec.lat_deg[keep], rec.lon_deg[keep], rec.alt_m[keep], name,
                               report, datum=datum, received=len(keep),
                               max_lost_share=max_lost_share)
    rot = Rotation.from_euler("xyz", rec.rpy_rad[keep])  # extrinsic x, y, z: Rz Ry Rx
    return positions, OrientationTrack(t, rot, rec.gyro_rad_s[keep])


def read_side_topics(reader: Any, topics: Any) -> dict[str, list]:
    """All GNSS, IMU, odometry and /tf_static messages, read in one pass over the bag."""
    names = [t for t in (topics.gnss, topics.imu, topics.odom, topics.tf_static) if t]
    out: dict[str, list] = {t: [] for t in names}
    for topic, index, t, msg in messages_of(reader, names):
        out[topic].append((index, t, msg) if topic != topics.tf_static else msg)
    for topic in names:
        if not out[topic] and topic != topics.tf_static:
            raise OffroadDataError(f"topic {topic} has no messages")
    return out


def _first_frame(reader: Any, topic: str) -> str:
    for _, _, msg in messages(reader, topic):
        return msg.header.frame_id
    raise OffroadDataError(f"topic {topic} has no messages")
