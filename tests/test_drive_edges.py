"""The edges of a drive: the first and last sweeps of a KITTI raw drive, which lie past its
OXTS records, GNSS fixes whose stamps run against the bag's record order, and topic names
too long for inspect's usual column."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation
from test_kitti import DATUM as KITTI_DATUM
from test_kitti import T0 as KITTI_T0
from test_kitti import _map as map_kitti
from test_kitti import _tum, imu_pose, needs_scans, write_drive
from test_map_inputs import DATUM, T0, _add_standard_topics, _cloud

from cli.data import main
from offroad_data.sim.bagwrite import BagSink


@needs_scans
def test_every_sweep_of_a_kitti_drive_is_placed(tmp_path):
    """OXTS at 10 Hz, 50 ms before each sweep's stamp (as in the raw layout): the last sweep
    lies 50 ms past the last record, and is placed on the line the records describe."""
    drive = write_drive(tmp_path, before_s=0.05, after_s=0.5)  # records at -50 ms ... 450 ms
    out = tmp_path / "m"
    r = map_kitti(drive, out, "--datum", ",".join(map(str, KITTI_DATUM)), "--no-register")
    assert r.exit_code == 0, r.output
    assert "mapped 6 scans" in r.output and "skipped" not in r.output, r.output
    t, xyz, quat = _tum(out / "poses_gnss_imu.tum")
    want_xyz, want_rot = imu_pose(KITTI_T0 + np.arange(6) * 100_000_000)
    # the records are written to 1e-9 degrees (0.1 mm) and the line is straight: the
    # extrapolated pose is as good as the interpolated ones (test_kitti's 2 mm)
    np.testing.assert_allclose(xyz, want_xyz, atol=2e-3)
    err = (Rotation.from_quat(quat).inv() * Rotation.from_matrix(want_rot)).magnitude()
    assert np.degrees(err).max() < 0.01


@needs_scans
def test_a_sweep_more_than_one_oxts_period_past_the_records_is_skipped(tmp_path):
    drive = write_drive(tmp_path, before_s=0.05, after_s=0.4)  # the last sweep 150 ms past
    r = map_kitti(drive, tmp_path / "m", "--datum", ",".join(map(str, KITTI_DATUM)),
                  "--no-register")
    assert r.exit_code == 0, r.output
    assert "mapped 5 scans" in r.output, r.output
    assert "clouds outside the GNSS/IMU time span, skipped: 1" in r.output, r.output


def test_fixes_stamped_against_the_record_order_say_so(tmp_path):
    """Each fix's header stamp runs forward, but the bag records them in reverse: read in the
    bag's order every fix but one goes back in time."""
    bag = tmp_path / "back.bag"
    sink = BagSink(bag, "ros1", "none")
    _add_standard_topics(sink)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    sink.write("/tf_static", T0, sink.tf_static(T0, "/tf_static", [
        ("base_link", "velodyne", np.array([0.0, 0.0, 1.8]), q)]))
    n = 20
    for k in range(n):
        t = T0 + k * 100_000_000
        lat, lon, alt = pymap3d.enu2geodetic(0.2 * k, 0.0, 0.0, *DATUM)
        fix = sink.navsatfix(t, "base_link", "/gnss/fix", lat, lon, alt, np.full(3, 0.01))
        sink.write("/gnss/fix", T0 + (n - k) * 100_000_000, fix)  # recorded backwards
        sink.write("/imu/data", t, sink.imu(t, "base_link", "/imu/data", q, np.zeros(3),
                                            np.array([0, 0, 9.81]), np.full(3, 1e-4), 1e-4,
                                            1e-2))
        if k % 5 == 0:
            sink.write("/velodyne_points", t, sink.pointcloud2(
                t, "velodyne", "/velodyne_points", _cloud(rng=np.random.default_rng(k))))
    sink.close()
    r = CliRunner().invoke(main, ["map", "--bag", str(bag), "--out", str(tmp_path / "m"),
                                  "--quiet", "--no-register"])
    assert r.exit_code == 1, r.output
    assert ("/gnss/fix: 1 usable GNSS fix(es); at least 2 are needed (20 received; fixes out "
            "of time order, skipped: 19): their header stamps run backwards in the order the "
            "bag records them") in r.output, r.output


@pytest.mark.parametrize("topic", ["/kitti/velo/pointcloud", "/a/very/long/namespace/of/"
                                   "the/vehicle/lidar/points"])
def test_inspect_keeps_long_topic_names_apart_from_their_type(tmp_path, topic):
    bag = tmp_path / "t.bag"
    sink = BagSink(bag, "ros1", "none")
    sink.add_topic(topic, "sensor_msgs/msg/PointCloud2")
    for k in range(3):
        t = T0 + k * 100_000_000
        sink.write(topic, t, sink.pointcloud2(t, "velodyne", topic,
                                              _cloud(rng=np.random.default_rng(k))))
    sink.close()
    r = CliRunner().invoke(main, ["inspect", str(bag)])
    assert r.exit_code == 0, r.output
    (line,) = [ln for ln in r.output.splitlines() if ln.startswith(topic)]
    assert line.split()[:3] == [topic, "sensor_msgs/msg/PointCloud2", "3"], line
    header = next(ln for ln in r.output.splitlines() if ln.startswith("topic"))
    assert header.index("type") == line.index("sensor_msgs")  # the columns line up
