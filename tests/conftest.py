"""Shared fixtures: small simulated drives written into a temporary folder once per session."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rosbags.highlevel import AnyReader

from offroad_data.ingest.pointcloud import cloud_to_array
from offroad_data.ingest.rostypes import typestore
from offroad_data.sim.config import SimConfig
from offroad_data.sim.simulate import simulate

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

# A short drive through pits, with a tilted LiDAR mount so that extrinsics matter.
DRIVE = {
    "seed": 3,
    "scenario": "negative-obstacles",
    "duration": 4.0,
    "scan_rate": 2.5,
    "lidar": {"mount_rpy_deg": [1.5, -2.0, 3.0]},
    "pits": {"spacing_min": 6.0, "spacing_max": 8.0},
}


@dataclass
class Drive:
    bag: Path
    truth: Path
    config: SimConfig

    def truth_info(self) -> dict:
        return json.loads((self.truth / "truth.json").read_text())

    def grids(self) -> dict[str, np.ndarray]:
        with np.load(self.truth / "grid.npz") as z:
            return {k: z[k] for k in z.files}

    def table(self, name: str) -> pd.DataFrame:
        return pd.read_parquet(self.truth / f"{name}.parquet")

    def messages(self, topic: str):
        """(bag time ns, message) for every message on a topic."""
        with AnyReader([self.bag], default_typestore=typestore(self.config.format)) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            return [(t, reader.deserialize(raw, c.msgtype))
                    for c, t, raw in reader.messages(connections=conns)]

    def clouds(self):
        """(stamp ns, structured points) for every LiDAR sweep."""
        out = []
        for _, msg in self.messages(self.config.lidar.topic):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            out.append((stamp, cloud_to_array(msg)))
        return out


def _make(tmp_path_factory, fmt: str, name: str, **changes) -> Drive:
    cfg = SimConfig.from_dict({**DRIVE, "format": fmt,
                               "compression": "lz4" if fmt == "ros1" else "zstd", **changes})
    folder = tmp_path_factory.mktemp(name)
    out = folder / ("drive.bag" if fmt == "ros1" else "drive")
    summary = simulate(cfg, out, progress=False)
    return Drive(bag=summary.bag, truth=summary.truth, config=cfg)


@pytest.fixture(scope="session")
def drive_ros1(tmp_path_factory) -> Drive:
    return _make(tmp_path_factory, "ros1", "ros1")


@pytest.fixture(scope="session")
def drive_ros2(tmp_path_factory) -> Drive:
    return _make(tmp_path_factory, "ros2", "ros2")


@pytest.fixture(scope="session", params=["ros1", "ros2"])
def drive(request, drive_ros1, drive_ros2) -> Drive:
    return drive_ros1 if request.param == "ros1" else drive_ros2


# A full-rate drive for the mapping accuracy tests (16 s, 10 Hz sweeps, about 50 m).
MAP_DRIVE = {"seed": 3, "scenario": "mixed", "duration": 16.0, "scan_rate": 10.0,
             "compression": "none"}


@pytest.fixture(scope="session")
def map_drive(tmp_path_factory) -> Drive:
    cfg = SimConfig.from_dict(MAP_DRIVE)
    out = tmp_path_factory.mktemp("mapdrive") / "drive.bag"
    summary = simulate(cfg, out, progress=False)
    return Drive(bag=summary.bag, truth=summary.truth, config=cfg)


@pytest.fixture(scope="session")
def sample_shards(tmp_path_factory):
    """The dataset of the bundled sample bag, built with the defaults."""
    from offroad_data.dataset.build import build_dataset

    out = tmp_path_factory.mktemp("sample") / "shards"
    build_dataset([REPO / "sample_data" / "sample.bag"], out)
    return out


@pytest.fixture
def kitti_drive(tmp_path):
    """The six real HDL-64E scans as a KITTI raw drive in tmp_path (test_kitti.write_drive);
    the test skips where ../shared/data/kitti_hdl64 is absent."""
    if not (SHARED / "data" / "kitti_hdl64").exists():
        pytest.skip(f"{SHARED / 'data' / 'kitti_hdl64'} is not here")
    from test_kitti import write_drive

    return write_drive(tmp_path)
