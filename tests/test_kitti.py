"""KITTI raw drives as input: a drive folder written into tmp_path from the six real HDL-64E
scans (../shared/data/kitti_hdl64/, never copied into the repository), with OXTS records of
a straight drive and a made-up calibration; map, build, inspect and every bad input."""

from __future__ import annotations

import json
from datetime import datetime, timezone

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from cli.data import main
from conftest import SHARED
from offroad_data.errors import OffroadDataError
from offroad_data.ingest import kitti
from offroad_data.mapping.chain import build_map
from offroad_data.mapping.geodesy import enu_to_geodetic, geodetic_to_enu

SCANS = SHARED / "data" / "kitti_hdl64"
needs_scans = pytest.mark.skipif(not SCANS.exists(), reason=f"{SCANS} is not here")

DATUM = (49.011, 8.4237, 112.0)  # lat, lon, alt of the ENU world the records are written in
YAW = np.radians(30.0)  # the Velodyne's heading, counter-clockwise from east
SPEED = 7.0  # m/s: 0.7 m between the 10 Hz scans, as the scans were recorded
C0 = np.array([5.0, -3.0, 2.0])  # the Velodyne at the first scan, ENU metres
# A made-up calibration, not symmetric: x_velo = R x_imu + T.
CAL_R = Rotation.from_euler("xyz", [1.5, -2.0, 3.0], degrees=True).as_matrix()
CAL_T = np.array([-0.81, 0.32, -0.80])
T0 = 1_317_042_145_964_389_445  # 2011-09-26 13:02:25.964389445 UTC: the first scan's stamp
GROUND_BELOW_VELO = 1.72  # the road 4-14 m ahead in scan 0, measured in the scan itself
NAME = "2011_09_26_drive_0001_sync"


def stamp_text(ns: int) -> str:
    s, frac = divmod(int(ns), 1_000_000_000)
    return datetime.fromtimestamp(s, timezone.utc).strftime("%Y-%m-%d %H:%M:%S") + f".{frac:09d}"


def rz(yaw: float) -> np.ndarray:
    return Rotation.from_euler("z", yaw).as_matrix()


def velo_at(t_ns, yaw: float = YAW) -> np.ndarray:
    """The Velodyne's ENU position: a straight line at SPEED along ``yaw``."""
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    return C0 + SPEED * ((np.asarray(t_ns) - T0) * 1e-9)[..., None] * fwd


def imu_pose(t_ns, yaw: float = YAW) -> tuple[np.ndarray, np.ndarray]:
    """The IMU's (base_link's) ENU position and world <- IMU rotation: the Velodyne level at
    ``yaw``, the IMU where the calibration puts it (x_world = R_wv (R x_imu + T) + c)."""
    return velo_at(t_ns, yaw) + rz(yaw) @ CAL_T, rz(yaw) @ CAL_R


def write_drive(root, *, name=NAME, oxts_hz=10, start_end=True, yaw=YAW, calib_r=CAL_R,
                before_s=0.3, after_s=1.0, text_scans=False):
    """A KITTI raw drive folder (and its date folder's calibration) under ``root``."""
    date = root / name[:10]
    drive = date / name
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    (drive / "oxts" / "data").mkdir(parents=True)
    (date / "calib_imu_to_velo.txt").write_text(
        "calib_time: 25-May-2012 14:33:18\nR: " + " ".join(f"{v:.9e}" for v in calib_r.ravel())
        + "\nT: " + " ".join(f"{v:.9e}" for v in CAL_T) + "\n")
    stamps = [T0 + k * 100_000_000 for k in range(6)]
    for k in range(6):
        data = (SCANS / f"{k:06d}.bin").read_bytes()
        if text_scans:  # _extract drives: a line "x y z reflectance" a point
            pts = np.frombuffer(data, "<f4").reshape(-1, 4)
            np.savetxt(drive / "velodyne_points" / "data" / f"{k:010d}.txt", pts, fmt="%.9g")
        else:
            (drive / "velodyne_points" / "data" / f"{k:010d}.bin").write_bytes(data)
    velo = drive / "velodyne_points"
    (velo / "timestamps.txt").write_text("".join(stamp_text(s) + "\n" for s in stamps))
    if start_end:  # a sweep of 104 ms, facing forward at the stamp
        (velo / "timestamps_start.txt").write_text(
            "".join(stamp_text(s - 52_000_000) + "\n" for s in stamps))
        (velo / "timestamps_end.txt").write_text(
            "".join(stamp_text(s + 52_000_000) + "\n" for s in stamps))
    step = 1_000_000_000 // oxts_hz
    t = np.arange(T0 - int(before_s * 1e9), T0 + int(after_s * 1e9) + 1, step)
    pos, rot = imu_pose(t, yaw)
    lat, lon, alt = enu_to_geodetic(pos, *DATUM)
    roll, pitch, head = Rotation.from_matrix(rot).as_euler("xyz")
    (drive / "oxts" / "timestamps.txt").write_text("".join(stamp_text(s) + "\n" for s in t))
    for k in range(len(t)):
        vals = [lat[k], lon[k], alt[k], roll, pitch, head, SPEED * np.sin(yaw),
                SPEED * np.cos(yaw), SPEED, 0, 0, 0, 0, 9.81, 0, 0, 9.81, 0, 0, 0, 0, 0, 0,
                0.05, 0.02, 4, 10, 5, 5, 6]
        (drive / "oxts" / "data" / f"{k:010d}.txt").write_text(
            " ".join(repr(float(v)) for v in vals) + "\n")
    return drive


def _map(drive, out, *args):
    return CliRunner().invoke(main, ["map", "--kitti", str(drive), "--out", str(out), "--quiet",
                                     *args])


def _tum(path):
    rows = np.loadtxt(path, ndmin=2)
    return rows[:, 0], rows[:, 1:4], rows[:, 4:8]


def ground(out, yaw=YAW):
    """The map's road 4-14 m ahead of the first scan, 2 m either side: the median of the
    cells' mean heights and the slope (degrees) of a plane fitted to them, forward and left."""
    info = json.loads((out / "map.json").read_text())
    T = np.asarray(info["grid"]["T_world_grid"])
    with np.load(out / "heightmap.npz") as z:
        mean, seen = z["mean"], z["observed"].astype(bool)
    rows, cols = np.nonzero(seen)
    x = T[0, 0] * (cols + 0.5) + T[0, 2] - C0[0]
    y = T[1, 1] * (rows + 0.5) + T[1, 2] - C0[1]
    fwd = x * np.cos(yaw) + y * np.sin(yaw)
    left = -x * np.sin(yaw) + y * np.cos(yaw)
    sel = (fwd > 4) & (fwd < 14) & (np.abs(left) < 2)
    zz = mean[rows[sel], cols[sel]]
    a = np.column_stack([fwd[sel], left[sel], np.ones(sel.sum())])
    coef, *_ = np.linalg.lstsq(a, zz, rcond=None)
    return float(np.median(zz)), np.degrees(np.arctan(coef[:2]))


def test_calibration_takes_imu_points_into_the_velodyne_frame(tmp_path):
    """read_calib gives the Velodyne's pose in the IMU frame: the inverse of x_velo = R x_imu
    + T, solved here directly (a transposed R or a sign error on T fails)."""
    path = tmp_path / "calib_imu_to_velo.txt"
    path.write_text("calib_time: x\nR: " + " ".join(map(str, CAL_R.ravel())) + "\nT: "
                    + " ".join(map(str, CAL_T)) + "\n")
    mount = kitti.read_calib(path)
    x_imu = np.random.default_rng(0).normal(0, 5, (20, 3))
    x_velo = x_imu @ CAL_R.T + CAL_T
    np.testing.assert_allclose(mount.r.apply(x_velo) + mount.t, x_imu, atol=1e-9)
    # the Velodyne origin lies at -R^T T in the IMU frame: 0.8 m above the IMU here
    np.testing.assert_allclose(mount.t, np.linalg.solve(CAL_R, -CAL_T), atol=1e-12)


def test_stamps_are_read_to_the_nanosecond_as_utc(tmp_path):
    want = int(datetime(2011, 9, 26, 13, 2, 25, tzinfo=timezone.utc).timestamp()) * 10**9
    assert kitti.parse_stamp("2011-09-26 13:02:25.964389445", "x") == want + 964_389_445 == T0
    assert kitti.parse_stamp("2011-09-26 13:02:25.5", "x") == want + 500_000_000
    assert kitti.parse_stamp("2011-09-26 13:02:25", "x") == want
    assert stamp_text(T0) == "2011-09-26 13:02:25.964389445"


def test_points_get_the_time_of_their_azimuth_facing_forward_at_the_stamp(tmp_path):
    """Deskew times of a sweep with no per-point time: a clockwise spin from straight behind,
    the stamp when it faces forward; over the sweep's own start/end stamps (104 ms) where the
    drive has them, else over sweep_s."""
    from offroad_data.ingest.bags import Scan
    from offroad_data.mapping.sources import _timed

    az = np.radians([0.0, 90.0, 179.0, -90.0, -179.0])  # ahead, left, behind, right, behind
    xyz = np.column_stack([10 * np.cos(az), 10 * np.sin(az), np.zeros(5)])
    scan = Scan(0, T0, xyz, None, None, None, 0)
    drive = kitti.KittiDrive(tmp_path, (tmp_path / "a.bin",), np.array([T0]),
                             np.array([T0 - 52_000_000]), np.array([T0 + 52_000_000]),
                             (tmp_path / "a.txt",), np.array([T0]), None)
    got = _timed(scan, drive, 0.1).time
    np.testing.assert_allclose(got, 0.104 * np.array([0, -1 / 4, -179 / 360, 1 / 4, 179 / 360]),
                               atol=1e-9)
    drive = kitti.KittiDrive(tmp_path, drive.scan_files, drive.scan_ns, None, None,
                             drive.oxts_files, drive.oxts_ns, None)
    got = _timed(scan, drive, 0.1).time
    np.testing.assert_allclose(got, 0.1 * np.array([0, -1 / 4, -179 / 360, 1 / 4, 179 / 360]),
                               atol=1e-9)


@needs_scans
@pytest.mark.parametrize(("name", "oxts_hz", "start_end", "text_scans"),
                         [(NAME, 10, True, False),
                          ("2011_09_26_drive_0001_extract", 100, False, True)])
def test_map_gives_the_oxts_poses_and_the_ground_below_the_sensor(tmp_path, name, oxts_hz,
                                                                   start_end, text_scans):
    """GNSS/IMU poses (no ICP) are the IMU poses written, at the scan stamps: on the straight
    line at 30 degrees, 0.7 m apart, oriented as written (a wrong yaw sign fails); the map's
    road lies 1.72 m below the Velodyne and level (a mount applied wrongly tilts or lifts it)."""
    drive = write_drive(tmp_path, name=name, oxts_hz=oxts_hz, start_end=start_end,
                        text_scans=text_scans)
    out = tmp_path / "m"
    r = _map(drive, out, "--datum", ",".join(map(str, DATUM)), "--no-register")
    assert r.exit_code == 0, r.output
    assert "mapped 6 scans (0 refined by ICP)" in r.output and "skipped" not in r.output
    t, xyz, quat = _tum(out / "poses_gnss_imu.tum")
    stamps = T0 + np.arange(6) * 100_000_000
    # float64 seconds near 1.3e9 are 2.4e-7 apart: parsing, int to float and * 1e-9 < 4e-7
    np.testing.assert_allclose(t, stamps * 1e-9, atol=1e-6)
    want_xyz, want_rot = imu_pose(stamps)
    np.testing.assert_allclose(xyz, want_xyz, atol=2e-3)
    step = np.diff(xyz[:, :2], axis=0)
    np.testing.assert_allclose(np.hypot(*step.T), 0.7, atol=2e-3)
    np.testing.assert_allclose(np.arctan2(step[:, 1], step[:, 0]), YAW, atol=1e-3)
    err = (Rotation.from_quat(quat).inv() * Rotation.from_matrix(want_rot)).magnitude()
    assert np.degrees(err).max() < 0.01
    z, slope = ground(out)
    assert abs(z - (C0[2] - GROUND_BELOW_VELO)) < 0.05, z
    assert np.abs(slope).max() < 0.5, slope
    info = json.loads((out / "map.json").read_text())
    assert info["sources"] == [str(drive)]
    assert info["topics"]["kitti"] == str(drive)
    assert info["datum"] == dict(zip(("lat", "lon", "alt"), DATUM, strict=True))


@needs_scans
def test_a_transposed_calibration_is_seen_by_the_ground_check(tmp_path):
    """The control of the check above: the calibration's R transposed tilts the mapped road
    by about twice the mount's pitch, and the ground test fails on it."""
    drive = write_drive(tmp_path, calib_r=CAL_R.T)
    out = tmp_path / "m"
    assert _map(drive, out, "--datum", ",".join(map(str, DATUM)), "--no-register").exit_code == 0
    z, slope = ground(out)
    assert abs(z - (C0[2] - GROUND_BELOW_VELO)) > 0.2 or np.abs(slope).max() > 2.0, (z, slope)


@needs_scans
def test_registered_deskewed_map_keeps_the_line_and_the_ground(tmp_path):
    """The default chain (deskew by azimuth, ICP anchored to OXTS): poses stay on the written
    line within what the real scans' own motion allows (0.68-0.74 m a scan and 1.2 degrees
    of turn over the six, by ICP), the road below the sensor and level."""
    drive = write_drive(tmp_path)
    out = tmp_path / "m"
    r = _map(drive, out, "--datum", ",".join(map(str, DATUM)))
    assert r.exit_code == 0, r.output
    assert "mapped 6 scans (" in r.output
    _, xyz, quat = _tum(out / "poses.tum")
    want_xyz, want_rot = imu_pose(T0 + np.arange(6) * 100_000_000)
    assert np.linalg.norm(xyz - want_xyz, axis=1).max() < 0.2
    err = (Rotation.from_quat(quat).inv() * Rotation.from_matrix(want_rot)).magnitude()
    assert np.degrees(err).max() < 2.0
    z, slope = ground(out)
    assert abs(z - (C0[2] - GROUND_BELOW_VELO)) < 0.06, z
    assert np.abs(slope).max() < 1.0, slope


@needs_scans
def test_the_datum_is_the_first_oxts_record_unless_given(tmp_path):
    drive = write_drive(tmp_path)
    out = tmp_path / "m"
    assert _map(drive, out, "--no-register").exit_code == 0
    first = np.loadtxt(drive / "oxts" / "data" / "0000000000.txt")[:3]
    info = json.loads((out / "map.json").read_text())
    assert [info["datum"][k] for k in ("lat", "lon", "alt")] == pytest.approx(first.tolist())
    _, xyz, _ = _tum(out / "poses_gnss_imu.tum")
    origin = geodetic_to_enu(*first, *DATUM).reshape(3)  # the first record, in the test's world
    want_xyz, _ = imu_pose(T0 + np.arange(6) * 100_000_000)
    np.testing.assert_allclose(xyz, want_xyz - origin, atol=2e-3)


BUILD_TOML = """
[build.scenes.windows]
size = 20
spacing = 0.5
entry_margin = 0.5
min_length = 3.0
"""


@needs_scans
def test_build_from_kitti_drives_gives_a_valid_dataset(tmp_path):
    """Two drives (the second heading another way; mapped in two processes) build one
    dataset that validates; its sources name each drive folder with the digest of its
    files; no truth labels."""
    a = write_drive(tmp_path / "a")
    b = write_drive(tmp_path / "b", name="2011_09_26_drive_0002_sync", yaw=np.radians(-60.0))
    cfg = tmp_path / "build.toml"
    cfg.write_text(BUILD_TOML)
    out = tmp_path / "d"
    r = CliRunner().invoke(main, ["build", "--kitti", str(a), "--kitti", str(b), "--out",
                                  str(out), "--config", str(cfg), "--jobs", "2", "--quiet"])
    assert r.exit_code == 0, r.output
    assert "from 2 KITTI drive(s)" in r.output
    v = CliRunner().invoke(main, ["validate", str(out)])
    assert v.exit_code == 0, v.output
    info = json.loads((out / "info.json").read_text())
    srcs = info["provenance"]["sources"]
    assert [s["kitti"] for s in srcs] == [str(a), str(b)]
    for s, d in zip(srcs, (a, b), strict=True):
        assert s["sha256"] == kitti.drive_digest(kitti.open_drive(d))
        assert s["calib"] == str(d.parent / kitti.CALIB_NAME)
    assert info["labels"] == ["negative_obstacle", "road"]
    from offroad_data.dataset.shards import read_scenes

    table = read_scenes(out)
    ids = table.column("scene_id").to_pylist()
    assert ids and {i.rsplit("-", 2)[0] for i in ids} == {a.name, b.name}
    assert set(table.column("source").to_pylist()) == {a.name, b.name}
    # the windows face each drive's heading: T_world_grid's "up" (-row) is the heading
    for tw, src in zip(table.column("T_world_grid").to_pylist(),
                       table.column("source").to_pylist(), strict=True):
        T = np.asarray(tw).reshape(3, 3)
        up = -T[:2, 1] / np.hypot(*T[:2, 1])
        want = YAW if src == a.name else np.radians(-60.0)
        heading_imu = want + np.radians(3.0)  # base_link is the IMU, yawed 3 degrees
        assert abs(np.arctan2(up[1], up[0]) - heading_imu) < np.radians(2.0)


@needs_scans
@pytest.mark.parametrize("edit", ["velodyne_points/data/0000000003.bin", "oxts/data/0000000002.txt",
                                  "velodyne_points/timestamps.txt", "oxts/timestamps.txt",
                                  "../calib_imu_to_velo.txt"])
def test_the_digest_changes_with_any_file_read(tmp_path, edit):
    drive = write_drive(tmp_path)
    before = kitti.drive_digest(kitti.open_drive(drive))
    path = drive / edit
    data = bytearray(path.read_bytes())
    k = {"bin": 1000}.get(path.suffix[1:], len(data) - 3)  # a digit of the last number
    data[k] = ord("7") if data[k] != ord("7") else ord("8")
    path.write_bytes(bytes(data))
    assert kitti.drive_digest(kitti.open_drive(drive)) != before


@needs_scans
def test_inspect_summarises_a_drive(tmp_path):
    drive = write_drive(tmp_path, oxts_hz=100)
    r = CliRunner().invoke(main, ["inspect", str(drive)])
    assert r.exit_code == 0, r.output
    assert "scans     6 at 10.00 Hz, sweep 104.0 ms" in r.output
    assert "oxts      131 records at 100.00 Hz" in r.output
    assert f"calib     {drive.parent / kitti.CALIB_NAME}: Velodyne in the IMU frame" in r.output
    info = json.loads(CliRunner().invoke(main, ["inspect", str(drive), "--json"]).output)
    assert info["scans"] == 6 and info["points_max"] == max(
        (SCANS / f"{k:06d}.bin").stat().st_size // 16 for k in range(6))
    np.testing.assert_allclose(info["velodyne_in_imu_xyz"], np.linalg.solve(CAL_R, -CAL_T))


def _truncate_bin(drive):
    path = drive / "velodyne_points" / "data" / "0000000002.bin"
    path.write_bytes(path.read_bytes()[:-5])
    return path, "bytes is not a whole number of 16-byte points"


def _short_oxts(drive):
    path = drive / "oxts" / "data" / "0000000004.txt"
    path.write_text(" ".join(path.read_text().split()[:29]) + "\n")
    return path, "29 numbers, an OXTS record has 30"


def _stamp_missing(drive):
    path = drive / "velodyne_points" / "timestamps.txt"
    path.write_text("".join(path.read_text().splitlines(True)[:5]))
    return path, "5 timestamps for 6 scans"


def _bad_stamp(drive):
    path = drive / "oxts" / "timestamps.txt"
    lines = path.read_text().splitlines(True)
    lines[2] = "2011-09-26 13:02:25,1\n"
    path.write_text("".join(lines))
    return path, "line 3: '2011-09-26 13:02:25,1' is not a time"


def _stamp_without_file(drive):
    path = drive / "oxts" / "timestamps.txt"
    lines = path.read_text().splitlines(True)
    path.write_text("".join(lines + lines[-1:]))
    return path, f"line {len(lines) + 1} has no file of index {len(lines)}"


def _no_calib(drive):
    path = drive.parent / kitti.CALIB_NAME
    path.unlink()
    return path, "no calibration found"


def _no_velodyne(drive):
    import shutil

    shutil.rmtree(drive / "velodyne_points" / "data")
    return drive / "velodyne_points" / "data", "does not exist: not a KITTI raw drive"


def _no_oxts(drive):
    import shutil

    shutil.rmtree(drive / "oxts")
    return drive / "oxts" / "data", "does not exist: not a KITTI raw drive"


def _bad_calib(drive):
    path = drive.parent / kitti.CALIB_NAME
    path.write_text("R: 1 0 0 0 1 0 0 0 1\n")
    return path, "needs a line 'R: ' with 9 numbers and 'T: ' with 3"


@needs_scans
@pytest.mark.parametrize("damage", [_truncate_bin, _short_oxts, _stamp_missing, _bad_stamp,
                                    _stamp_without_file, _no_calib, _no_velodyne, _no_oxts,
                                    _bad_calib])
def test_bad_drives_give_errors_naming_the_file(tmp_path, damage):
    drive = write_drive(tmp_path)
    path, message = damage(drive)
    out = tmp_path / "m"
    r = _map(drive, out, "--no-register")
    assert r.exit_code == 1, r.output
    assert "ERROR: " in r.output and str(path) in r.output and message in r.output, r.output
    assert not out.exists()
    with pytest.raises(OffroadDataError, match=message):
        build_map(kitti.open_drive(drive))


@needs_scans
def test_options_of_bags_are_refused_with_a_drive(tmp_path):
    drive = write_drive(tmp_path)
    r = _map(drive, tmp_path / "m", "--lidar-topic", "/velodyne_points")
    assert r.exit_code == 1 and "--lidar-topic name bag topics or raw packets" in r.output
    r = CliRunner().invoke(main, ["map", "--kitti", str(drive), "--bag", "x.bag", "--out",
                                  str(tmp_path / "m")])
    assert r.exit_code == 1 and "one of them" in r.output
    r = CliRunner().invoke(main, ["build", "--kitti", str(drive), "--out", str(tmp_path / "d"),
                                  "--gnss-topic", "/fix"])
    assert r.exit_code == 1 and "--gnss-topic name bag topics" in r.output, r.output
    calib = drive.parent / kitti.CALIB_NAME
    r = CliRunner().invoke(main, ["build", "--kitti", str(drive), "--bag", str(tmp_path / "x"),
                                  "--calib", str(calib), "--out", str(tmp_path / "d")])
    assert r.exit_code == 1 and "build bags and drives with --calib separately" in r.output


@needs_scans
def test_calib_option_names_the_calibration(tmp_path):
    """--calib replaces the date folder's file: a drive without one maps with it."""
    drive = write_drive(tmp_path)
    calib = tmp_path / "elsewhere.txt"
    (drive.parent / kitti.CALIB_NAME).rename(calib)
    out = tmp_path / "m"
    r = _map(drive, out, "--calib", str(calib), "--datum", ",".join(map(str, DATUM)),
             "--no-register")
    assert r.exit_code == 0, r.output
    z, slope = ground(out)
    assert abs(z - (C0[2] - GROUND_BELOW_VELO)) < 0.05 and np.abs(slope).max() < 0.5
    assert json.loads((out / "map.json").read_text())["topics"]["calib"] == str(calib)


@needs_scans
def test_records_kitti_lost_in_recording_are_counted(tmp_path):
    """KITTI marks a record lost in recording by an empty timestamp line and no file of its
    index (2011_09_26_drive_0009_sync has such): the drive maps without it, and says so."""
    drive = write_drive(tmp_path)
    velo = drive / "velodyne_points"
    for name in ("timestamps.txt", "timestamps_start.txt", "timestamps_end.txt"):
        lines = (velo / name).read_text().splitlines(True)
        lines[3] = "\n"
        (velo / name).write_text("".join(lines))
    (velo / "data" / "0000000003.bin").unlink()
    oxts = drive / "oxts"
    lines = (oxts / "timestamps.txt").read_text().splitlines(True)
    lines[5] = "\n"
    (oxts / "timestamps.txt").write_text("".join(lines))
    (oxts / "data" / "0000000005.txt").unlink()
    out = tmp_path / "m"
    r = _map(drive, out, "--datum", ",".join(map(str, DATUM)), "--no-register")
    assert r.exit_code == 0, r.output
    assert "mapped 5 scans" in r.output
    assert "scans lost in recording (an empty timestamp line and no file): 1" in r.output
    assert "records lost in recording (an empty timestamp line and no file): 1" in r.output
    t, xyz, _ = _tum(out / "poses_gnss_imu.tum")
    stamps = T0 + np.array([0, 1, 2, 4, 5]) * 100_000_000  # the stamps stay with their files
    np.testing.assert_allclose(t, stamps * 1e-9, atol=1e-6)
    np.testing.assert_allclose(xyz, imu_pose(stamps)[0], atol=2e-3)
