"""Ingest: formats, topic discovery, decoding, and every kind of bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.data import main
from conftest import SHARED
from offroad_data.mapping.chain import MapConfig, build_map
from offroad_data.mapping.heightmap import HeightMap, HeightMapConfig
from offroad_data.sim.bagwrite import BagSink
from offroad_data.sim.lidar import POINT_DTYPE

DATUM = (39.9925, 116.3055, 50.0)
T0 = 1_600_000_000_000_000_000


def _map(tmp_path, bags, *args):
    return CliRunner().invoke(main, ["map", *sum((["--bag", str(b)] for b in bags), []),
                                     "--out", str(tmp_path / "m"), "--quiet", *args])


def test_ros1_and_ros2_give_the_same_map(drive_ros1, drive_ros2, tmp_path):
    a = build_map([drive_ros1.bag], MapConfig(datum=DATUM))
    b = build_map([drive_ros2.bag], MapConfig(datum=DATUM))
    assert len(a.records) == len(b.records) == 10
    for ra, rb in zip(a.records, b.records, strict=True):
        assert ra.stamp_ns == rb.stamp_ns
        assert np.allclose(ra.pose, rb.pose, atol=1e-9)
    ga, _ = a.heightmap.to_grid()
    gb, _ = b.heightmap.to_grid()
    for k in ga:  # the same map up to float rounding (the poses agree to 1e-14 m)
        if ga[k].dtype.kind == "f":
            assert np.allclose(ga[k], gb[k], atol=1e-6, equal_nan=True), k
        else:
            assert np.array_equal(ga[k], gb[k]), k


def test_tilted_lidar_mount_from_tf_static_is_used(drive_ros1, tmp_path):
    """The fixture's LiDAR is mounted 1.5/-2/3 degrees off; a --calib without it tilts the map."""
    good = build_map([drive_ros1.bag], MapConfig(datum=DATUM))
    calib = tmp_path / "calib.toml"
    calib.write_text('[velodyne]\nparent = "base_link"\nxyz = [1.2, 0.0, 1.8]\n'
                     "rpy_deg = [0.0, 0.0, 0.0]\n")
    wrong = build_map([drive_ros1.bag], MapConfig(datum=DATUM, calib=str(calib)))

    def error(res):
        g, T = res.heightmap.to_grid()
        rows, cols = np.nonzero(g["count"] >= 3)
        x = T[0, 0] * (cols + 0.5) + T[0, 2]
        y = T[1, 1] * (rows + 0.5) + T[1, 2]
        TT = np.asarray(drive_ros1.truth_info()["grid"]["T_world_grid"])
        truth = drive_ros1.grids()
        tc = np.floor((x - TT[0, 2]) / TT[0, 0]).astype(int)
        tr = np.floor((y - TT[1, 2]) / TT[1, 1]).astype(int)
        ok = (tc >= 0) & (tc < truth["road"].shape[1]) & (tr >= 0) & (tr < truth["road"].shape[0])
        road = np.zeros(len(x), bool)
        road[ok] = truth["road"][tr[ok], tc[ok]] == 1
        d = g["mean"][rows, cols][road] - truth["terrain"][tr[road], tc[road]]
        return float(np.sqrt(np.mean((d - np.median(d)) ** 2)))

    e_good, e_wrong = error(good), error(wrong)
    assert e_good < 0.05, e_good
    assert e_wrong > 3 * e_good, (e_good, e_wrong)


def test_split_ros1_bag_reads_as_one(tmp_path):
    parts = []
    for k in range(2):
        path = tmp_path / f"part{k}.bag"
        sink = BagSink(path, "ros1", "none")
        _add_standard_topics(sink)
        _write_drive(sink, range(k * 10, k * 10 + 10))
        sink.close()
        parts.append(path)
    r = _map(tmp_path, parts, "--no-register")
    assert r.exit_code == 0, r.output
    info = json.loads((tmp_path / "m" / "map.json").read_text())
    assert info["summary"]["scans"] == 4


def _add_standard_topics(sink, lidar_topics=("/velodyne_points",)):
    sink.add_topic("/tf_static", "tf2_msgs/msg/TFMessage", latching=True)
    sink.add_topic("/imu/data", "sensor_msgs/msg/Imu")
    sink.add_topic("/gnss/fix", "sensor_msgs/msg/NavSatFix")
    for t in lidar_topics:
        sink.add_topic(t, "sensor_msgs/msg/PointCloud2")


def _cloud(n=2000, rng=None):
    rng = rng or np.random.default_rng(0)
    pts = np.zeros(n, POINT_DTYPE)
    ang = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(3, 20, n)
    pts["x"], pts["y"], pts["z"] = r * np.cos(ang), r * np.sin(ang), -1.8
    pts["ring"] = rng.integers(0, 64, n)
    pts["time"] = np.mod(np.pi - ang, 2 * np.pi) / (2 * np.pi) * 0.1
    return pts


def _write_drive(sink, steps, *, gnss_status=0, jump_at=None, imu_gap=None, clouds_every=5,
                 lidar_topic="/velodyne_points", back_in_time_at=None, step_from=None):
    """A vehicle going east at 2 m/s: GNSS at 10 Hz, IMU at 10 Hz here, a cloud every 0.5 s."""
    import pymap3d

    q = np.array([0.0, 0.0, 0.0, 1.0])
    if 0 in steps:
        sink.write("/tf_static", T0, sink.tf_static(T0, "/tf_static", [
            ("base_link", "velodyne", np.array([0.0, 0.0, 1.8]), q)]))
    for k in steps:
        t = T0 + k * 100_000_000
        x = 0.2 * k
        if jump_at is not None and k == jump_at:
            x += 500.0
        if step_from is not None and k >= step_from:  # a lasting 1 km step
            x += 1000.0
        lat, lon, alt = pymap3d.enu2geodetic(x, 0.0, 0.0, *DATUM)
        fix = sink.navsatfix(t, "base_link", "/gnss/fix", lat, lon, alt, np.full(3, 0.01))
        fix.status.status = gnss_status
        sink.write("/gnss/fix", t, fix)
        if imu_gap is None or not imu_gap[0] <= k < imu_gap[1]:
            sink.write("/imu/data", t, sink.imu(t, "base_link", "/imu/data", q, np.zeros(3),
                                                np.array([0, 0, 9.81]), np.full(3, 1e-4),
                                                1e-4, 1e-2))
        if k % clouds_every == 0:
            stamp = t if back_in_time_at != k else t - 2_000_000_000
            sink.write(lidar_topic, t, sink.pointcloud2(stamp, "velodyne", lidar_topic,
                                                        _cloud(rng=np.random.default_rng(k))))


def _bag(tmp_path, name="b.bag", steps=range(21), topics=("/velodyne_points",), **kw):
    path = tmp_path / name
    sink = BagSink(path, "ros1", "none")
    _add_standard_topics(sink, topics)
    _write_drive(sink, steps, **kw)
    sink.close()
    return path


def test_a_clean_synthetic_bag_maps(tmp_path):
    r = _map(tmp_path, [_bag(tmp_path)], "--no-register")
    assert r.exit_code == 0, r.output
    assert "mapped 5 scans" in r.output
    assert "skipped" not in r.output


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"gnss_status": -1}, "0 usable GNSS fix(es); at least 2 are needed"),
        ({"topics": ("/a/points", "/b/points"), "lidar_topic": "/a/points"},
         "several point cloud topics (/a/points, /b/points); choose one with --lidar-topic"),
        ({"steps": range(0)}, "topic /velodyne_points has no messages"),
    ],
)
def test_bad_bags_get_clear_errors(tmp_path, kwargs, message):
    r = _map(tmp_path, [_bag(tmp_path, **kwargs)])
    assert r.exit_code == 1
    assert message in r.output, r.output
    assert not (tmp_path / "m").exists()


def test_missing_topic_named_by_option(tmp_path):
    r = _map(tmp_path, [_bag(tmp_path)], "--lidar-topic", "/nope")
    assert r.exit_code == 1 and "no topic '/nope' (given by --lidar-topic)" in r.output
    r = _map(tmp_path, [_bag(tmp_path, name="c.bag")], "--imu-topic", "/gnss/fix")
    assert r.exit_code == 1 and "is sensor_msgs/msg/NavSatFix, not sensor_msgs/msg/Imu" in r.output


def test_bag_without_point_clouds(tmp_path):
    path = tmp_path / "nolidar.bag"
    sink = BagSink(path, "ros1", "none")
    sink.add_topic("/gnss/fix", "sensor_msgs/msg/NavSatFix")
    sink.close()
    r = _map(tmp_path, [path])
    assert r.exit_code == 1
    assert (f"{path}: no point cloud topic (sensor_msgs/msg/PointCloud2 or "
            "velodyne_msgs/msg/VelodyneScan) in the bag") in r.output


@pytest.mark.parametrize(
    ("kwargs", "line"),
    [
        ({"jump_at": 7}, "/gnss/fix: fixes jumping faster than 40 m/s, skipped: 1"),
        ({"imu_gap": (3, 9)}, "/imu/data: gaps longer than 0.25 s (bridged by SLERP): 1"),
        ({"back_in_time_at": 15},
         "/velodyne_points: clouds whose stamp goes back in time, skipped: 1"),
    ],
)
def test_recoverable_faults_are_skipped_and_counted(tmp_path, kwargs, line):
    r = _map(tmp_path, [_bag(tmp_path, **kwargs)], "--no-register")
    assert r.exit_code == 0, r.output
    assert line in r.output


def test_a_bad_first_fix_is_dropped_not_trusted(tmp_path):
    """The first fix 500 m off: it alone is skipped, every cloud after it is placed (the one
    at its time is outside the span of good fixes), and the datum is the first good fix (the
    map's origin lies on the drive, not 500 m away)."""
    r = _map(tmp_path, [_bag(tmp_path, jump_at=0)], "--no-register")
    assert r.exit_code == 0, r.output
    assert "/gnss/fix: fixes jumping faster than 40 m/s, skipped: 1" in r.output
    assert "mapped 4 scans" in r.output
    assert "clouds outside the GNSS/IMU time span, skipped: 1" in r.output
    info = json.loads((tmp_path / "m" / "map.json").read_text())
    import pymap3d

    e, n, _ = pymap3d.geodetic2enu(*info["datum"].values(), *DATUM)
    assert abs(e - 0.2) < 0.01 and abs(n) < 0.01  # the fix of step 1, 0.2 m east


def test_a_drive_that_loses_most_of_its_fixes_is_an_error(tmp_path):
    """A lasting 1 km step from step 10 of 21: the larger consistent part (steps 10-20) is
    kept, and losing the other 10 of 21 fixes (over the 25 % allowed) is an error naming
    the topic."""
    r = _map(tmp_path, [_bag(tmp_path, step_from=10)], "--no-register")
    assert r.exit_code == 1
    assert "/gnss/fix: 10 of 21 GNSS fixes are unusable" in r.output, r.output
    assert not (tmp_path / "m").exists()


def test_point_step_that_does_not_fit_the_fields(tmp_path):
    path = tmp_path / "step.bag"
    sink = BagSink(path, "ros1", "none")
    _add_standard_topics(sink)
    _write_drive(sink, range(5), clouds_every=100)
    msg = sink.pointcloud2(T0 + 50_000_000, "velodyne", "/velodyne_points", _cloud())
    msg.point_step = 20
    sink.write("/velodyne_points", T0 + 50_000_000, msg)
    sink.close()
    r = _map(tmp_path, [path])
    assert r.exit_code == 1
    # Message 0 is the good cloud written at k = 0; the bad one is message 1.
    assert "/velodyne_points message 1: field 'time' (offset 18, 4 bytes) does not fit " \
           "point_step 20" in r.output


def test_truncated_and_corrupt_bags(drive_ros1, tmp_path):
    data = drive_ros1.bag.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    r = _map(tmp_path, [cut])
    assert r.exit_code == 1 and f"cannot open bag {cut}" in r.output
    bad = tmp_path / "bad.bag"
    mid = len(data) // 2
    bad.write_bytes(data[:mid] + bytes(4096) + data[mid + 4096:])
    r = _map(tmp_path, [bad])
    assert r.exit_code == 1
    assert "truncated or corrupt" in r.output or "cannot" in r.output, r.output
    assert not (tmp_path / "m").exists()


def test_existing_output_is_kept(tmp_path):
    bag = _bag(tmp_path)
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "keep.txt").write_text("x")
    r = _map(tmp_path, [bag])
    assert r.exit_code == 1 and "already exists; pass --overwrite" in r.output
    assert (tmp_path / "m" / "keep.txt").read_text() == "x"


def test_heightmap_matches_brute_force_per_cell():
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(-3, 20, 5000), rng.uniform(-20, 3, 5000),
                           rng.normal(0, 0.3, 5000)])
    hm = HeightMap(HeightMapConfig(max_range=100, min_range=0, free_space=False))
    hm.add(pts[:2500], np.zeros(3), 10)
    hm.add(pts[2500:], np.zeros(3), 20)
    cells = np.floor(pts[:, :2] / 0.25).astype(int)
    for i, j in {tuple(c) for c in cells[:200]}:
        sel = (cells[:, 0] == i) & (cells[:, 1] == j)
        z = pts[sel, 2]
        got = hm.sample(np.array([[(i + 0.5) * 0.25, (j + 0.5) * 0.25]]))
        assert got["count"][0] == len(z)
        # the grids are float32 (float64 sums): |z| < 1.5 rounds by < 1e-7
        assert got["max"][0] == pytest.approx(z.max(), abs=1e-6)
        assert got["min"][0] == pytest.approx(z.min(), abs=1e-6)
        assert got["mean"][0] == pytest.approx(z.mean(), abs=1e-6)
        assert got["std"][0] == pytest.approx(z.std(), abs=1e-5)
        assert got["first_seen_ns"][0] == (10 if sel[:2500].any() else 20)
    grids, T = hm.to_grid()
    i, j = cells[0]
    col = i - int(round(T[0, 2] / 0.25))
    row = int(round(T[1, 2] / 0.25)) - 1 - j
    assert grids["count"][row, col] == ((cells[:, 0] == i) & (cells[:, 1] == j)).sum()


def test_the_map_can_be_read_as_it_was_during_the_drive(drive_ros1):
    seen = []

    def on_scan(rec, hm):
        g, _ = hm.to_grid()
        seen.append(int(g["observed"].sum()))

    build_map([drive_ros1.bag], MapConfig(datum=DATUM), on_scan=on_scan)
    assert len(seen) == 10 and all(b >= a for a, b in zip(seen, seen[1:], strict=False))
    assert seen[-1] > seen[0]


KITTI = SHARED / "data" / "kitti_hdl64"


@pytest.mark.skipif(not KITTI.exists(), reason="../shared/data/kitti_hdl64 is not here")
def test_real_hdl64_scans_decode_and_map_a_flat_road(tmp_path):
    """Six KITTI scans wrapped with x, y, z, intensity only (point_step 16), no time field."""
    from offroad_data.ingest.bags import decode_scan, messages, open_bag

    path = tmp_path / "kitti.bag"
    sink = BagSink(path, "ros1", "none")
    _add_standard_topics(sink)
    files = sorted(KITTI.glob("*.bin"))
    counts = []
    xyzi_dtype = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": ["<f4"] * 4,
                           "offsets": [0, 4, 8, 12], "itemsize": 16})
    import pymap3d

    q = np.array([0.0, 0.0, 0.0, 1.0])
    sink.write("/tf_static", T0, sink.tf_static(T0, "/tf_static", [
        ("base_link", "velodyne", np.array([0.0, 0.0, 1.73]), q)]))
    for k in range(61):  # GNSS/IMU at 10 Hz, 0.7 m between scans (7 m/s forward, east)
        t = T0 + k * 100_000_000
        lat, lon, alt = pymap3d.enu2geodetic(0.7 * k, 0.0, 0.0, *DATUM)
        sink.write("/gnss/fix", t, sink.navsatfix(t, "base_link", "/gnss/fix", lat, lon, alt,
                                                  np.full(3, 0.01)))
        sink.write("/imu/data", t, sink.imu(t, "base_link", "/imu/data", q, np.zeros(3),
                                            np.array([0, 0, 9.81]), np.full(3, 1e-4), 1e-4,
                                            1e-2))
    for k, f in enumerate(files):
        pts = np.fromfile(f, dtype=xyzi_dtype)
        counts.append(len(pts))
        t = T0 + (k + 1) * 100_000_000
        sink.write("/velodyne_points", t, sink.pointcloud2(t, "velodyne", "/velodyne_points",
                                                           pts))
    sink.close()
    with open_bag([path]) as reader:
        decoded = [decode_scan(m, i, "/velodyne_points")
                   for i, _, m in messages(reader, "/velodyne_points")]
    assert [len(s.xyz) + s.dropped for s in decoded] == counts
    assert all(s.time is None and s.ring is None for s in decoded)
    assert all(f.stat().st_size == 16 * c for f, c in zip(files, counts, strict=True))
    result = build_map([path], MapConfig(datum=DATUM))
    grids, T = result.heightmap.to_grid()
    # The road ahead of the car: 4-14 m forward, 2 m either side of the first pose.
    cols = np.arange(grids["max"].shape[1])
    rows = np.arange(grids["max"].shape[0])
    x = T[0, 0] * (cols + 0.5) + T[0, 2]
    y = T[1, 1] * (rows + 0.5) + T[1, 2]
    patch = grids["max"][np.ix_((y > -2) & (y < 2), (x > 4) & (x < 14))]
    z = patch[np.isfinite(patch)]
    assert z.size > 200
    xx, yy = np.meshgrid(x[(x > 4) & (x < 14)], y[(y > -2) & (y < 2)])
    ok = np.isfinite(patch)
    A = np.column_stack([xx[ok], yy[ok], np.ones(ok.sum())])
    coef, *_ = np.linalg.lstsq(A, patch[ok], rcond=None)
    resid = patch[ok] - A @ coef
    assert np.sqrt(np.mean(resid**2)) < 0.04
    assert abs(np.median(patch[ok])) < 0.3  # the road lies at the ground below base_link


def test_odometry_can_replace_gnss_and_imu(tmp_path):
    """nav_msgs/Odometry as the only pose source: positions and orientations from it."""
    path = tmp_path / "odom.bag"
    sink = BagSink(path, "ros1", "none")
    sink.add_topic("/odom", "nav_msgs/msg/Odometry")
    sink.add_topic("/velodyne_points", "sensor_msgs/msg/PointCloud2")
    t = sink.types
    for k in range(21):
        stamp = T0 + k * 100_000_000
        pose = t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=0.2 * k, y=0.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            covariance=np.zeros(36))
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](x=2.0, y=0.0, z=0.0),
                angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        sink.write("/odom", stamp, t["nav_msgs/msg/Odometry"](
            header=sink.header(stamp, "odom", "/odom"), child_frame_id="base_link",
            pose=pose, twist=twist))
        if k % 5 == 0:
            sink.write("/velodyne_points", stamp, sink.pointcloud2(
                stamp, "base_link", "/velodyne_points", _cloud(rng=np.random.default_rng(k))))
    sink.close()
    result = build_map([path], MapConfig())
    assert len(result.records) == 5
    xs = [r.prior[0, 3] for r in result.records]
    assert np.allclose(xs, [0.0, 1.0, 2.0, 3.0, 4.0], atol=1e-9)


def test_ros2_mcap_bags_map(tmp_path):
    out = tmp_path / "m2"
    r = CliRunner().invoke(main, ["simulate", "--out", str(out), "--format", "ros2", "--storage",
                                  "mcap", "--duration", "0.6", "--scan-rate", "5", "--quiet"])
    assert r.exit_code == 0, r.output
    result = build_map([out], MapConfig(datum=DATUM))
    assert len(result.records) == 3 and result.heightmap.chunks > 0


@pytest.mark.parametrize("bad", [[0], [0, 1, 2], [5], [7, 8], [0, 30, 31, 59]])
def test_consistent_fixes_drop_exactly_the_outliers(bad):
    """A 6 m/s drive with fixes 300-900 m off at the given indices (the first ones
    included): exactly those are dropped."""
    from offroad_data.mapping.poses import consistent_fixes

    rng = np.random.default_rng(len(bad))
    t = (np.arange(60) * 1e8).astype(np.int64)
    xyz = np.column_stack([0.6 * np.arange(60), rng.normal(0, 0.05, 60), np.zeros(60)])
    for k in bad:
        xyz[k, :2] += rng.uniform(300, 900) * np.array([np.cos(k), np.sin(k)])
    keep = consistent_fixes(t, xyz)
    assert np.flatnonzero(~keep).tolist() == bad


def test_build_reports_what_mapping_skipped(tmp_path):
    """build says what the mapping stage skipped, as map does (here in its error: the 4 m
    drive gives no window)."""
    r = CliRunner().invoke(main, ["build", "--bag", str(_bag(tmp_path, jump_at=7)), "--out",
                                  str(tmp_path / "d"), "--no-register", "--quiet"])
    assert "/gnss/fix: fixes jumping faster than 40 m/s, skipped: 1" in r.output, r.output


def test_points_no_lidar_returns_are_dropped_and_counted():
    """A damaged cloud's points 5 km away, or timed NaN or 3 s from the stamp, are dropped
    and counted before deskewing (whose time bins they would blow up)."""
    from offroad_data.ingest.bags import IngestReport, Scan
    from offroad_data.mapping.chain import _plausible

    xyz = np.array([[1.0, 2, 0], [5000.0, 0, 0], [3.0, 0, 1], [4.0, 1, 0], [2.0, 2, 2]])
    t = np.array([0.01, 0.02, np.nan, 3.0, 0.05])
    scan = Scan(index=0, stamp_ns=0, xyz=xyz, intensity=np.arange(5.0, dtype=np.float32),
                ring=np.arange(5, dtype=np.uint16), time=t, dropped=0)
    report = IngestReport()
    out = _plausible(scan, "/pts", report)
    np.testing.assert_array_equal(out.xyz, xyz[[0, 4]])
    np.testing.assert_array_equal(out.ring, [0, 4])
    assert report.counts == {"/pts: points farther than 1000 m, dropped": 1,
                             "/pts: points timed over 1 s from the stamp, dropped": 2}
