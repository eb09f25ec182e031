"""What is in a bag: topics, types, counts, rates, point-cloud layout, and its ground truth."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from offroad_data.errors import OffroadDataError
from offroad_data.groundtruth import Truth
from offroad_data.ingest.bags import BAG_ERRORS, bag_paths, one_line
from offroad_data.ingest.rostypes import typestore
from offroad_data.ingest.velodyne import PACKET_SIZE, VELODYNESCAN, block_ids

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"


@dataclass
class TopicInfo:
    topic: str
    msgtype: str
    count: int
    rate_hz: float | None  # mean message rate from bag times, None for fewer than 2 messages
    first_ns: int | None
    last_ns: int | None
    points: dict[str, Any] | None = None  # PointCloud2 only: fields, point_step, per-scan counts


@dataclass
class BagInfo:
    path: str
    format: str
    start_ns: int
    end_ns: int
    duration_s: float
    topics: list[TopicInfo]
    truth: dict[str, Any] | None = field(default=None)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def bag_format(path: Path) -> str:
    """'ros1' for a .bag file, 'ros2' for a bag folder with metadata.yaml."""
    return bag_paths([path])[1]


def bag_info(path: str | Path, *, scan_points: bool = True) -> BagInfo:
    """Summarise a ROS1 or ROS2 bag; with ``scan_points`` reads every cloud's size."""
    path = Path(path)
    fmt = bag_format(path)
    try:
        with AnyReader([path], default_typestore=typestore(fmt)) as reader:
            topics = []
            for conn in sorted(reader.connections, key=lambda c: c.topic):
                times = [t for _, t, _ in reader.messages(connections=[conn])]
                info = TopicInfo(
                    topic=conn.topic, msgtype=conn.msgtype, count=len(times),
                    rate_hz=(len(times) - 1) / ((times[-1] - times[0]) * 1e-9)
                    if len(times) > 1 and times[-1] > times[0] else None,
                    first_ns=times[0] if times else None, last_ns=times[-1] if times else None,
                )
                if conn.msgtype == POINTCLOUD2 and scan_points and times:
                    info.points = _cloud_layout(reader, conn)
                elif conn.msgtype == VELODYNESCAN and scan_points and times:
                    info.points = _packet_layout(reader, conn)
                topics.append(info)
            start, end = reader.start_time, reader.end_time
    except BAG_ERRORS as err:
        raise OffroadDataError(f"cannot read bag {path}: damaged ({type(err).__name__}: "
                               f"{one_line(err)})") from err
    truth = _truth_summary(path)
    return BagInfo(path=str(path), format=fmt, start_ns=start, end_ns=end,
                   duration_s=(end - start) * 1e-9, topics=topics, truth=truth)


def _cloud_layout(reader: AnyReader, conn: Any) -> dict[str, Any]:
    counts, rings = [], set()
    fields: list[str] = []
    step = 0
    for _, _, raw in reader.messages(connections=[conn]):
        msg = reader.deserialize(raw, conn.msgtype)
        counts.append(int(msg.width) * int(msg.height))
        step = int(msg.point_step)
        fields = [f"{f.name}@{f.offset}" for f in msg.fields]
        ring = next((f for f in msg.fields if f.name == "ring"), None)
        if ring is not None and len(rings) < 64 and counts[-1]:
            data = np.asarray(msg.data).reshape(-1, step)
            rings.update(np.unique(data[:, ring.offset:ring.offset + 2].copy().view("<u2")))
    return {"fields": fields, "point_step": step, "points_min": min(counts),
            "points_mean": float(np.mean(counts)), "points_max": max(counts),
            "rings": len(rings) if rings else None}


def _packet_layout(reader: AnyReader, conn: Any) -> dict[str, Any]:
    """Packets and returns (distance > 0) per VelodyneScan, and the firing blocks seen."""
    packets, returns, blocks = [], [], set()
    for _, _, raw in reader.messages(connections=[conn]):
        msg = reader.deserialize(raw, conn.msgtype)
        data = [np.asarray(p.data, np.uint8) for p in msg.packets]
        data = [d for d in data if d.size == PACKET_SIZE]
        packets.append(len(msg.packets))
        if not data:
            returns.append(0)
            continue
        packets_data = np.stack(data)
        blocks.update(int(b) for b in np.unique(block_ids(packets_data)))
        dist = packets_data[:, :1200].reshape(-1, 12, 100)[:, :, 4:].reshape(-1, 12, 32, 3)
        returns.append(int(np.count_nonzero(dist[..., 0] | dist[..., 1])))
    names = {0xEEFF: "upper", 0xDDFF: "lower"}
    return {"packets_min": min(packets), "packets_mean": float(np.mean(packets)),
            "packets_max": max(packets), "points_min": min(returns),
            "points_mean": float(np.mean(returns)), "points_max": max(returns),
            "blocks": [names.get(b, f"0x{b:04X}") for b in sorted(blocks, reverse=True)]}


def _truth_summary(path: Path) -> dict[str, Any] | None:
    truth = Truth.of_bag(path)
    if truth is None:
        return None
    return {"folder": str(truth.folder), **truth.info["summary"]}


def format_bag_info(info: BagInfo) -> str:
    """Human-readable table of a BagInfo."""
    # columns as wide as their longest entry, two spaces apart (at least the usual widths)
    wt = max([20, *(len(t.topic) for t in info.topics)]) + 2
    wm = max([30, *(len(t.msgtype) for t in info.topics)]) + 2
    lines = [
        f"bag       {info.path} ({info.format})",
        f"duration  {info.duration_s:.2f} s   start {info.start_ns} ns",
        "",
        f"{'topic':<{wt}}{'type':<{wm}}{'count':>7}{'rate Hz':>10}",
    ]
    for t in info.topics:
        rate = f"{t.rate_hz:.2f}" if t.rate_hz is not None else "-"
        lines.append(f"{t.topic:<{wt}}{t.msgtype:<{wm}}{t.count:>7}{rate:>10}")
        if t.points and "packets_min" in t.points:
            p = t.points
            lines.append(f"{'':<{wt}}packets/scan min {p['packets_min']} mean "
                         f"{p['packets_mean']:.0f} max {p['packets_max']}, returns/scan min "
                         f"{p['points_min']} mean {p['points_mean']:.0f} max {p['points_max']}, "
                         f"firing blocks {' '.join(p['blocks'])}")
        elif t.points:
            p = t.points
            lines.append(f"{'':<{wt}}points/scan min {p['points_min']} mean {p['points_mean']:.0f}"
                         f" max {p['points_max']}, rings {p['rings']}, point_step "
                         f"{p['point_step']}, fields {' '.join(p['fields'])}")
    if info.truth:
        tr = info.truth
        lines += ["", f"ground truth  {tr['folder']}",
                  f"  scenario {tr.get('scenario')}, seed {tr.get('seed')}, "
                  f"{tr.get('distance_m', 0):.1f} m driven in {tr.get('duration_s', 0):.1f} s, "
                  f"{tr.get('pits')} pits, {tr.get('obstacles')} positive obstacles"]
    return "\n".join(lines)
