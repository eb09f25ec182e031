"""The simulated bag as a ROS user sees it: topics, types, rates, frames, cloud layout."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from offroad_data.ingest.rostypes import typestore
from offroad_data.ingest.velodyne import read_calibration
from offroad_data.sim.lidar import hdl64e_calibration

TYPES = {
    "/velodyne_points": "sensor_msgs/msg/PointCloud2",
    "/gnss/fix": "sensor_msgs/msg/NavSatFix",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}


def test_bag_opens_with_anyreader_and_has_the_configured_topics(drive):
    with AnyReader([drive.bag], default_typestore=typestore(drive.config.format)) as reader:
        found = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert found == TYPES
    d = drive.config.duration
    assert counts["/imu/data"] == int(d * 100) + 1
    assert counts["/gnss/fix"] == int(d * 10) + 1
    assert counts["/tf_static"] == 1
    # Sweeps start every 1/scan_rate s and must end within the drive.
    assert counts["/velodyne_points"] == int((d - 0.1) * drive.config.scan_rate) + 1


@pytest.mark.parametrize(("topic", "rate"), [("/imu/data", 100.0), ("/gnss/fix", 10.0)])
def test_header_stamps_come_at_the_configured_rate(drive, topic, rate):
    msgs = drive.messages(topic)
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs])
    assert np.allclose(np.diff(stamps), 1e9 / rate, atol=2)
    assert all(t == s for (t, _), s in zip(msgs, stamps, strict=True))


def test_lidar_stamps_are_sweep_starts_and_bag_time_the_sweep_end(drive):
    msgs = drive.messages("/velodyne_points")
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs])
    assert np.allclose(np.diff(stamps), 1e9 / drive.config.scan_rate, atol=2)
    assert all(t - s == 100_000_000 for (t, _), s in zip(msgs, stamps, strict=True))
    assert {m.header.frame_id for _, m in msgs} == {"velodyne"}


def test_clouds_have_the_velodyne_driver_layout(drive):
    _, msg = drive.messages("/velodyne_points")[0]
    layout = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert layout == [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("intensity", 12, 7, 1),
                      ("ring", 16, 4, 1), ("time", 18, 7, 1)]
    assert msg.point_step == 22 and msg.height == 1
    assert msg.row_step == 22 * msg.width == len(msg.data)
    assert not msg.is_bigendian and msg.is_dense


def test_every_cloud_has_64_rings_and_every_downward_ray_returns(drive):
    calib = hdl64e_calibration()
    n_columns = round(360 / drive.config.lidar.azimuth_step_deg)
    ring_elev = np.empty(64)
    ring_elev[calib.ring] = np.degrees(calib.elevation)
    steep = ring_elev < -4.0  # these hit the ground within 26 m on any gentle terrain
    for _, pts in drive.clouds():
        per_ring = np.bincount(pts["ring"], minlength=64)
        assert len(per_ring) == 64 and (per_ring > 0).all()
        # A ray that finds no surface means a hole in the world mesh.
        assert (per_ring[steep] == n_columns).all(), per_ring[steep]
        assert per_ring.max() <= n_columns
        assert 0.8 * 64 * n_columns < len(pts) <= 64 * n_columns
        assert np.isfinite(pts["x"]).all()
        rng = np.sqrt(pts["x"] ** 2 + pts["y"] ** 2 + pts["z"] ** 2)
        assert rng.min() >= 0.9 and rng.max() <= 120.1
        assert 0 <= pts["time"].min() and pts["time"].max() < 0.1
        assert 0 <= pts["intensity"].min() and pts["intensity"].max() <= 255


def test_ring_follows_elevation(drive):
    """Seen from its own laser (about 20 cm above or below the head's centre: the
    calibration's vert_offset_correction), each ring's points lie at its elevation, and the
    rings go up with it."""
    _, pts = drive.clouds()[0]
    calib = read_calibration(None)
    lift = np.empty(64)
    lift[calib.ring()] = (calib.values("vert_offset_correction")
                          * np.cos(calib.values("vert_correction")))
    elev = np.degrees(np.arctan2(pts["z"] - lift[pts["ring"]], np.hypot(pts["x"], pts["y"])))
    med = np.array([np.median(elev[pts["ring"] == r]) for r in range(64)])
    expect = np.sort(np.degrees(calib.values("vert_correction")))
    assert np.abs(med - expect).max() < 0.15  # the offsets move near points by a few cm more
    assert (np.diff(med) > 0).all()
    assert -25.5 < med[0] < -24 and 4 < med[-1] < 5.5


def test_tf_static_carries_the_extrinsics(drive):
    (t, msg), = drive.messages("/tf_static")
    frames = {tr.child_frame_id: tr for tr in msg.transforms}
    assert set(frames) == {"velodyne", "gnss_link", "imu_link"}
    assert {tr.header.frame_id for tr in msg.transforms} == {"base_link"}
    v = frames["velodyne"].transform
    assert (v.translation.x, v.translation.y, v.translation.z) == pytest.approx((1.2, 0.0, 1.8))
    from scipy.spatial.transform import Rotation

    q = [v.rotation.x, v.rotation.y, v.rotation.z, v.rotation.w]
    assert Rotation.from_quat(q).as_euler("xyz", degrees=True) == pytest.approx([1.5, -2.0, 3.0])


def test_ros1_and_ros2_carry_the_same_content(drive_ros1, drive_ros2):
    for (s1, p1), (s2, p2) in zip(drive_ros1.clouds(), drive_ros2.clouds(), strict=True):
        assert s1 == s2
        assert np.array_equal(p1, p2)
    f1 = [m.latitude for _, m in drive_ros1.messages("/gnss/fix")]
    f2 = [m.latitude for _, m in drive_ros2.messages("/gnss/fix")]
    assert f1 == f2
