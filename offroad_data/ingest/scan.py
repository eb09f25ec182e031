"""A decoded LiDAR sweep (``Scan``) and a message's header stamp: what every reader of the
ingest stage (bags, Velodyne packets, KITTI scans) produces."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Scan:
    """One LiDAR sweep in the sensor frame. Times in seconds after ``stamp_ns``."""

    index: int  # position among the lidar topic's messages
    stamp_ns: int  # header stamp
    xyz: np.ndarray  # (N, 3) float64 metres
    intensity: np.ndarray | None  # (N,) float32
    ring: np.ndarray | None  # (N,) uint16
    time: np.ndarray | None  # (N,) float64 seconds after the stamp; None: not in the cloud
    dropped: int  # NaN or infinite points left out


def stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
