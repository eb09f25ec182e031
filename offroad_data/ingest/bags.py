"""Ingest: open ROS1/ROS2 bags, find the sensor topics, read poses sources, stream the scans.

Topics are found by message type (PointCloud2 or raw Velodyne packets, NavSatFix, Imu,
nav_msgs/Odometry, /tf_static) and can be named; when several topics fit and none is named,
the error lists them. PointCloud2 scans are decoded from point_step and the field offsets
without a per-point loop, packets by ingest/velodyne.py; one scan in memory at a time; NaN
and infinite points are dropped and counted.
"""

from __future__ import annotations

import glob
import os
import sqlite3
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import apsw
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Rosbag1Error
from rosbags.rosbag2 import ReaderError as Rosbag2Error
from rosbags.serde import SerdeError
from ruamel.yaml import YAMLError

from offroad_data.errors import OffroadDataError
from offroad_data.files import check_input
from offroad_data.ingest.pointcloud import cloud_to_array
from offroad_data.ingest.rostypes import typestore
from offroad_data.ingest.scan import Scan, stamp_ns
from offroad_data.ingest.velodyne import VELODYNESCAN, PacketDecoder

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
LIDAR_TYPES = (POINTCLOUD2, VELODYNESCAN)


def _zstd_error() -> type[Exception]:
    try:  # the zstd module rosbags decompresses with (Python 3.14 has it built in)
        from compression import zstd
    except ImportError:
        from backports import zstd
    return zstd.ZstdError


# What reading a damaged bag raises, measured by truncating, zeroing and flipping bytes of
# bags of every format, storage and compression: rosbags' own errors, the decompressors'
# (bz2: OSError, lz4: RuntimeError, zstd: ZstdError), sqlite's (apsw, sqlite3), YAML's (a
# garbled metadata.yaml) and the plain decoding errors of a byte stream. Anything else is a
# bug, not a damaged bag, and is not relabelled as one.
BAG_ERRORS: tuple[type[Exception], ...] = (
    AnyReaderError, Rosbag1Error, Rosbag2Error, SerdeError, YAMLError, apsw.Error,
    sqlite3.DatabaseError, _zstd_error(), OSError, EOFError, RuntimeError, ValueError,
    struct.error, KeyError, IndexError)


@dataclass(frozen=True)
class Topics:
    """The topics a mapping run reads; None where the bag has none of that kind."""

    lidar: str
    gnss: str | None
    imu: str | None
    odom: str | None
    tf_static: str | None


@dataclass
class IngestReport:
    """What was skipped and why, for the printed summary."""

    counts: dict[str, int] = field(default_factory=dict)

    def add(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + n

    def lines(self) -> list[str]:
        return [f"{what}: {n}" for what, n in sorted(self.counts.items()) if n]


ROS1_MAGIC = b"#ROSBAG V2.0\n"


def expand_bags(paths: Sequence[str | Path], option: str = "--bag") -> list[Path]:
    """The bags (or, for ``--kitti``, drive folders) named, with quoted globs
    (``'runs/*.bag'``) expanded in name order."""
    out: list[Path] = []
    for p in map(Path, paths):
        if any(ch in str(p) for ch in "*?[") and not p.exists():
            hits = sorted(glob.glob(str(p)))
            if not hits:
                raise OffroadDataError(f"{option} {p}: no {option.strip('-')} matches")
            out += [Path(h) for h in hits]
        else:
            out.append(p)
    return out


def bag_paths(paths: Sequence[str | Path]) -> tuple[list[Path], str]:
    """Check the inputs: ROS1 .bag files (several: a split bag) or one ROS2 bag folder."""
    out = [Path(p) for p in paths]
    if not out:
        raise OffroadDataError("no bag given")
    for p in out:  # before anything opens them: opening a FIFO waits for a writer
        check_input(p, "bag", folder=True)
    dirs = [p for p in out if p.is_dir()]
    if dirs:
        if len(out) > 1:
            raise OffroadDataError("give one ROS2 bag folder at a time, or ROS1 .bag files")
        if not os.path.lexists(dirs[0] / "metadata.yaml"):
            raise OffroadDataError(f"{dirs[0]} is a folder without metadata.yaml: not a ROS2 bag")
        for f in sorted(dirs[0].iterdir()):  # metadata.yaml and the storage files
            check_input(f, "bag file", folder=True)
        return out, "ros2"
    for p in out:
        with open(p, "rb") as f:
            head = f.read(len(ROS1_MAGIC))
        if head != ROS1_MAGIC:
            raise OffroadDataError(f"{p}: not a ROS bag (a ROS1 bag starts with "
                                   f"{ROS1_MAGIC.decode().strip()!r}, a ROS2 bag is a folder "
                                   "with metadata.yaml)")
    return out, "ros1"


def one_line(err: BaseException) -> str:
    """An error message on one line (YAML errors span several), at most 300 characters."""
    text = "; ".join(ln.strip() for ln in str(err).splitlines() if ln.strip() and
                     ln.strip() != "^")
    return text if len(text) <= 300 else text[:297] + "..."


@contextmanager
def open_bag(paths: Sequence[str | Path]) -> Iterator[AnyReader]:
    """AnyReader over the bag(s), with errors that name the bag."""
    files, fmt = bag_paths(paths)
    names = ", ".join(str(p) for p in files)
    try:
        reader = AnyReader(files, default_typestore=typestore(fmt))
        reader.open()
    except AnyReaderError as err:
        hint = (" (a truncated ROS1 bag can be repaired with 'rosbag reindex')"
                if fmt == "ros1" else "")
        raise OffroadDataError(f"cannot open bag {names}: {one_line(err)}{hint}") from err
    except BAG_ERRORS as err:  # on a damaged file
        raise OffroadDataError(f"cannot open bag {names}: damaged ({type(err).__name__}: "
                               f"{one_line(err)})") from err
    try:
        yield reader
    finally:
        reader.close()


def _pick(reader: AnyReader, kind: str, msgtypes: tuple[str, ...], named: str | None,
          option: str, required: bool, bag: str) -> str | None:
    by_topic = {c.topic: c.msgtype for c in reader.connections}
    if named is not None:
        if named not in by_topic:
            raise OffroadDataError(f"{bag}: no topic {named!r} (given by {option}); topics: "
                                   f"{', '.join(sorted(by_topic))}")
        if by_topic[named] not in msgtypes:
            raise OffroadDataError(f"{bag}: topic {named!r} is {by_topic[named]}, not "
                                   f"{' or '.join(msgtypes)}")
        return named
    fits = sorted(t for t, m in by_topic.items() if m in msgtypes)
    if len(fits) > 1:
        raise OffroadDataError(f"{bag}: several {kind} topics ({', '.join(fits)}); choose one "
                               f"with {option}")
    if not fits:
        if required:
            raise OffroadDataError(f"{bag}: no {kind} topic ({' or '.join(msgtypes)}) in the bag")
        return None
    return fits[0]


def find_topics(reader: AnyReader, *, lidar: str | None = None, gnss: str | None = None,
                imu: str | None = None, odom: str | None = None) -> Topics:
    """Choose the topics by type (or by the names given) and check a pose source exists."""
    bag = ", ".join(str(p) for p in reader.paths)
    t = Topics(
        lidar=_pick(reader, "point cloud", LIDAR_TYPES, lidar, "--lidar-topic", True, bag),
        gnss=_pick(reader, "GNSS", (NAVSATFIX,), gnss, "--gnss-topic", False, bag),
        imu=_pick(reader, "IMU", (IMU,), imu, "--imu-topic", False, bag),
        odom=_pick(reader, "odometry", (ODOMETRY,), odom, "--odom-topic", False, bag),
        tf_static=next((c.topic for c in reader.connections
                        if c.topic == "/tf_static" and c.msgtype == TFMESSAGE), None),
    )
    if t.gnss is None and t.odom is None:
        raise OffroadDataError(f"{bag}: no position source: neither NavSatFix nor Odometry")
    if t.imu is None and t.odom is None:
        raise OffroadDataError(f"{bag}: no orientation source: neither Imu nor Odometry")
    count = {c.topic: c.msgcount for c in reader.connections}
    if count.get(t.lidar, 0) == 0:
        raise OffroadDataError(f"{bag}: topic {t.lidar} has no messages")
    return t


def messages(reader: AnyReader, topic: str) -> Iterator[tuple[int, int, Any]]:
    """(message index, bag time ns, message) of one topic, errors naming topic and index."""
    for _, index, t, msg in messages_of(reader, [topic]):
        yield index, t, msg


def messages_of(reader: AnyReader, topics: Sequence[str]
                ) -> Iterator[tuple[str, int, int, Any]]:
    """(topic, index within the topic, bag time ns, message) of several topics in one pass."""
    conns = [c for c in reader.connections if c.topic in topics]
    index = dict.fromkeys(topics, -1)
    topic = topics[0] if topics else ""
    try:
        for conn, t, raw in reader.messages(connections=conns):
            topic = conn.topic
            index[topic] += 1
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except BAG_ERRORS as err:
                raise OffroadDataError(
                    f"{_names(reader)}: {topic} message {index[topic]}: cannot be decoded as "
                    f"{conn.msgtype} ({err})") from err
            yield topic, index[topic], t, msg
    except BAG_ERRORS as err:
        where = (f"after message {index[topic]}" if index.get(topic, -1) >= 0
                 else "before its first message")
        raise OffroadDataError(
            f"{_names(reader)}: {topic}: the bag breaks off {where} "
            f"({type(err).__name__}: {err}); it is truncated or corrupt"
        ) from err


def _names(reader: AnyReader) -> str:
    """The bag file(s) a reader reads, for error messages."""
    return ", ".join(str(p) for p in getattr(reader, "paths", [])) or "the bag"


def read_tf_static(msgs: Iterable[Any]) -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
    """child frame -> (parent, translation xyz, quaternion xyzw) from TFMessages."""
    out: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
    for msg in msgs:
        for tr in msg.transforms:
            tt, q = tr.transform.translation, tr.transform.rotation
            out[tr.child_frame_id] = (tr.header.frame_id, np.array([tt.x, tt.y, tt.z]),
                                      np.array([q.x, q.y, q.z, q.w]))
    return out


# Per-point time fields seen in common drivers: name -> (scale to seconds).
_TIME_FIELDS = (("time", 1.0), ("t", 1e-9), ("timestamp", 1.0), ("time_stamp", 1.0),
                ("offset_time", 1e-9))


def scan_decoder(reader: AnyReader, topic: str, lidar_calib: str | Path | None = None
                 ) -> Callable[[Any, int, str], Scan]:
    """The decoder of the LiDAR topic's messages: PointCloud2, or raw Velodyne packets with
    the per-laser calibration ``lidar_calib`` (default: the shipped HDL-64E S2)."""
    msgtype = next(c.msgtype for c in reader.connections if c.topic == topic)
    if msgtype == VELODYNESCAN:
        return PacketDecoder(lidar_calib).decode
    return decode_scan


def decode_scan(msg: Any, index: int, topic: str) -> Scan:
    """A PointCloud2 message as a Scan; per-point times made relative to the stamp."""
    with np.errstate(invalid="ignore", over="ignore"):  # damaged values: counted later
        return _decode_scan(msg, index, topic)


def _decode_scan(msg: Any, index: int, topic: str) -> Scan:
    try:
        pts = cloud_to_array(msg)
    except OffroadDataError as err:
        raise OffroadDataError(f"{topic} message {index}: {err}") from err
    names = pts.dtype.names or ()
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise OffroadDataError(f"{topic} message {index}: the cloud has no {axis!r} field "
                                   f"(fields: {', '.join(names)})")
    xyz = np.empty((len(pts), 3))
    xyz[:, 0], xyz[:, 1], xyz[:, 2] = pts["x"], pts["y"], pts["z"]
    # One pass finds NaN and inf in any coordinate (inf - inf is NaN too).
    ok = np.isfinite(pts["x"] + pts["y"] + pts["z"])
    dropped = len(ok) - int(np.count_nonzero(ok))
    stamp = stamp_ns(msg)
    time = None
    for name, scale in _TIME_FIELDS:
        if name in names:
            time = pts[name].astype(np.float64)
            if scale != 1.0:
                time *= scale
            if time.size and abs(time[time.size // 2]) > 1e6:  # absolute seconds: relative
                time -= stamp * 1e-9
            break
    if dropped:
        xyz = xyz[ok]
    sel = (lambda a: a[ok]) if dropped else (lambda a: a)
    return Scan(
        index=index, stamp_ns=stamp, xyz=xyz,
        intensity=sel(pts["intensity"].astype(np.float32)) if "intensity" in names else None,
        ring=sel(pts["ring"].astype(np.uint16)) if "ring" in names else None,
        time=sel(time) if time is not None else None,
        dropped=dropped,
    )
