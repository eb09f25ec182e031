"""Streaming bag writer for ROS1 and ROS2 with the messages the simulator publishes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from offroad_data.ingest.rostypes import typestore

POINTFIELD_FLOAT32 = 7
POINTFIELD_UINT16 = 4
_NUMPY_TO_POINTFIELD = {"<f4": POINTFIELD_FLOAT32, "<u2": POINTFIELD_UINT16}
_INFINITE = QosTime(sec=0, nsec=0)
# What a latched ROS2 publisher (tf2's static broadcaster) offers: reliable, transient local.
LATCHED_QOS = Qos(
    history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
    durability=QosDurability.TRANSIENT_LOCAL, deadline=_INFINITE, lifespan=_INFINITE,
    liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=_INFINITE,
    avoid_ros_namespace_conventions=False,
)


class BagSink:
    """Writes messages in time order to a ROS1 ``.bag`` file or a ROS2 bag folder."""

    def __init__(self, path: Path, fmt: str, compression: str, storage: str = "sqlite3") -> None:
        self.fmt = fmt
        self.store = typestore(fmt)
        self.types = self.store.types
        self._seq: dict[str, int] = {}
        if fmt == "ros1":
            self.writer: Any = Writer1(path)
            if compression == "lz4":
                self.writer.set_compression(Writer1.CompressionFormat.LZ4)
            elif compression == "bz2":
                self.writer.set_compression(Writer1.CompressionFormat.BZ2)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=8, storage_plugin=plugin)
            if compression == "zstd":
                self.writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        self.writer.open()
        self._conns: dict[str, Any] = {}

    def add_topic(self, topic: str, msgtype: str, *, latching: bool = False) -> None:
        if self.fmt == "ros1":
            conn = self.writer.add_connection(topic, msgtype, typestore=self.store,
                                              latching=1 if latching else None)
        else:
            conn = self.writer.add_connection(
                topic, msgtype, typestore=self.store,
                offered_qos_profiles=[LATCHED_QOS] if latching else [])
        self._conns[topic] = conn

    def write(self, topic: str, time_ns: int, msg: Any) -> None:
        conn = self._conns[topic]
        if self.fmt == "ros1":
            data = self.store.serialize_ros1(msg, conn.msgtype)
        else:
            data = self.store.serialize_cdr(msg, conn.msgtype)
        self.writer.write(conn, int(time_ns), data)

    def close(self) -> None:
        self.writer.close()

    # --- message builders ----------------------------------------------------------------
    def header(self, stamp_ns: int, frame_id: str, topic: str) -> Any:
        stamp = self.types["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
        )
        header_type = self.types["std_msgs/msg/Header"]
        if self.fmt == "ros1":
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return header_type(seq=seq, stamp=stamp, frame_id=frame_id)
        return header_type(stamp=stamp, frame_id=frame_id)

    def pointcloud2(self, stamp_ns: int, frame_id: str, topic: str, points: np.ndarray) -> Any:
        t = self.types
        dtype = points.dtype
        fields = [
            t["sensor_msgs/msg/PointField"](
                name=name, offset=dtype.fields[name][1],
                datatype=_NUMPY_TO_POINTFIELD[dtype.fields[name][0].str], count=1,
            )
            for name in dtype.names
        ]
        data = np.frombuffer(points.tobytes(), dtype=np.uint8)
        return t["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp_ns, frame_id, topic), height=1, width=len(points),
            fields=fields, is_bigendian=False, point_step=dtype.itemsize,
            row_step=dtype.itemsize * len(points), data=data, is_dense=True,
        )

    def velodynescan(self, stamp_ns: int, frame_id: str, topic: str,
                     packets: list[tuple[int, np.ndarray]]) -> Any:
        """velodyne_msgs/VelodyneScan of (stamp ns, 1206-byte packet) pairs."""
        t = self.types
        time_type, packet_type = t["builtin_interfaces/msg/Time"], t["velodyne_msgs/msg/VelodynePacket"]
        msgs = [packet_type(stamp=time_type(sec=int(ns // 1_000_000_000),
                                            nanosec=int(ns % 1_000_000_000)), data=data)
                for ns, data in packets]
        return t["velodyne_msgs/msg/VelodyneScan"](header=self.header(stamp_ns, frame_id, topic),
                                                   packets=msgs)

    def navsatfix(self, stamp_ns: int, frame_id: str, topic: str, lat: float, lon: float,
                  alt: float, variances: np.ndarray) -> Any:
        t = self.types
        status_type = t["sensor_msgs/msg/NavSatStatus"]
        status = status_type(status=status_type.STATUS_FIX, service=status_type.SERVICE_GPS)
        cov = np.zeros(9)
        cov[[0, 4, 8]] = variances
        fix_type = t["sensor_msgs/msg/NavSatFix"]
        return fix_type(
            header=self.header(stamp_ns, frame_id, topic), status=status, latitude=float(lat),
            longitude=float(lon), altitude=float(alt), position_covariance=cov,
            position_covariance_type=fix_type.COVARIANCE_TYPE_DIAGONAL_KNOWN,
        )

    def imu(self, stamp_ns: int, frame_id: str, topic: str, quat: np.ndarray, omega: np.ndarray,
            accel: np.ndarray, orientation_var: np.ndarray, omega_var: float,
            accel_var: float) -> Any:
        t = self.types
        q = t["geometry_msgs/msg/Quaternion"](x=float(quat[0]), y=float(quat[1]),
                                              z=float(quat[2]), w=float(quat[3]))
        v3 = t["geometry_msgs/msg/Vector3"]
        return t["sensor_msgs/msg/Imu"](
            header=self.header(stamp_ns, frame_id, topic),
            orientation=q,
            orientation_covariance=np.diag(orientation_var).ravel(),
            angular_velocity=v3(x=float(omega[0]), y=float(omega[1]), z=float(omega[2])),
            angular_velocity_covariance=np.eye(3).ravel() * omega_var,
            linear_acceleration=v3(x=float(accel[0]), y=float(accel[1]), z=float(accel[2])),
            linear_acceleration_covariance=np.eye(3).ravel() * accel_var,
        )

    def tf_static(self, stamp_ns: int, topic: str,
                  transforms: list[tuple[str, str, np.ndarray, np.ndarray]]) -> Any:
        """TFMessage of (parent, child, translation xyz, quaternion xyzw)."""
        t = self.types
        out = []
        for parent, child, xyz, quat in transforms:
            tr = t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](
                    x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                rotation=t["geometry_msgs/msg/Quaternion"](
                    x=float(quat[0]), y=float(quat[1]), z=float(quat[2]), w=float(quat[3])),
            )
            out.append(t["geometry_msgs/msg/TransformStamped"](
                header=self.header(stamp_ns, parent, topic), child_frame_id=child, transform=tr))
        return t["tf2_msgs/msg/TFMessage"](transforms=out)
