"""offroad-data map against the simulator's ground truth: poses and height map."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from trajectory_metrics import ate, read_tum, rpe, truth_at

from cli.data import main


def _datum(drive) -> str:
    g = drive.config.gnss
    return f"{g.datum_lat},{g.datum_lon},{g.datum_alt}"


@pytest.fixture(scope="session")
def maps(map_drive, tmp_path_factory):
    """The drive mapped with everything on, without registration, and without deskewing."""
    out = {}
    for name, flags in (("full", []), ("no_register", ["--no-register"]),
                        ("no_deskew", ["--no-deskew"])):
        folder = tmp_path_factory.mktemp("map") / name
        r = CliRunner().invoke(main, ["map", "--bag", str(map_drive.bag), "--out", str(folder),
                                      "--datum", _datum(map_drive), "--quiet", *flags])
        assert r.exit_code == 0, r.output
        out[name] = folder
    return out


def _errors(folder, truth, name="poses.tum"):
    t, p, r = read_tum(folder / name)
    tp, tr = truth_at(truth, t)
    return ate(p, r, tp, tr), rpe(p, r, tp, tr, 10.0)


def test_registered_poses_meet_the_bounds_and_beat_gnss_imu(maps, map_drive):
    (ate_m, ate_deg), (rpe_m, rpe_deg) = _errors(maps["full"], map_drive.truth)
    (g_ate_m, g_ate_deg), (g_rpe_m, g_rpe_deg) = _errors(maps["full"], map_drive.truth,
                                                         "poses_gnss_imu.tum")
    assert rpe_m <= 0.05 and rpe_deg <= 0.3, (rpe_m, rpe_deg)
    assert ate_m <= 0.30 and ate_deg <= 0.5, (ate_m, ate_deg)
    assert rpe_m < g_rpe_m and rpe_deg < g_rpe_deg
    assert ate_m < g_ate_m and ate_deg < g_ate_deg
    info = json.loads((maps["full"] / "map.json").read_text())
    assert info["summary"]["icp_used"] >= info["summary"]["scans"] - 1
    # Without ICP the poses are the GNSS/IMU poses.
    assert (maps["no_register"] / "poses.tum").read_text() == (
        maps["no_register"] / "poses_gnss_imu.tum").read_text()


def _map_error(folder, drive):
    info = json.loads((folder / "map.json").read_text())
    T = np.array(info["grid"]["T_world_grid"])
    grid = np.load(folder / "heightmap.npz")
    rows, cols = np.nonzero(grid["observed"])
    x = T[0, 0] * (cols + 0.5) + T[0, 2]
    y = T[1, 1] * (rows + 0.5) + T[1, 2]
    tinfo = drive.truth_info()["grid"]
    TT = np.array(tinfo["T_world_grid"])
    truth = drive.grids()
    c = (x - TT[0, 2]) / TT[0, 0] - 0.5
    r = (y - TT[1, 2]) / TT[1, 1] - 0.5
    h, w = truth["terrain"].shape
    ok = (c > 0) & (c < w - 2) & (r > 0) & (r < h - 2)
    c, r, rows, cols = c[ok], r[ok], rows[ok], cols[ok]
    c0, r0 = np.floor(c).astype(int), np.floor(r).astype(int)
    fc, fr = c - c0, r - r0
    G = truth["terrain"].astype(np.float64)
    tz = ((G[r0, c0] * (1 - fc) + G[r0, c0 + 1] * fc) * (1 - fr)
          + (G[r0 + 1, c0] * (1 - fc) + G[r0 + 1, c0 + 1] * fc) * fr)
    rc, cc = np.round(r).astype(int), np.round(c).astype(int)
    road = truth["road"][rc, cc].astype(bool) & ~truth["negative_obstacles"][rc, cc].astype(bool)
    d = grid["max"][rows, cols][road] - tz[road]
    assert road.sum() > 3000
    return float(np.sqrt(np.mean((d - np.median(d)) ** 2)))


def test_max_height_matches_the_true_road_within_5_cm(maps, map_drive):
    assert _map_error(maps["full"], map_drive) <= 0.05


def test_without_registration_the_map_is_worse(maps, map_drive):
    assert _map_error(maps["no_register"], map_drive) > 2 * _map_error(maps["full"], map_drive)


def test_deskewing_matters(maps, map_drive):
    (_, _), (rpe_m, rpe_deg) = _errors(maps["full"], map_drive.truth)
    (_, _), (raw_m, raw_deg) = _errors(maps["no_deskew"], map_drive.truth)
    assert raw_deg > 1.5 * rpe_deg and raw_m > rpe_m
    assert _map_error(maps["no_deskew"], map_drive) > _map_error(maps["full"], map_drive)


def test_map_outputs_are_complete(maps):
    folder = maps["full"]
    info = json.loads((folder / "map.json").read_text())
    assert info["format"] == "offroad-map" and info["version"] == 1
    assert info["grid"]["resolution"] == 0.25
    grid = np.load(folder / "heightmap.npz")
    assert set(info["grid"]["channels"]) == set(grid.files) >= {
        "max", "min", "mean", "std", "count", "observed", "pass_count", "pass_min"}
    shape = (info["grid"]["height"], info["grid"]["width"])
    assert all(grid[k].shape == shape for k in grid.files)
    obs = grid["observed"].astype(bool)
    assert np.isfinite(grid["max"][obs]).all() and np.isnan(grid["max"][~obs]).all()
    assert (grid["min"][obs] <= grid["mean"][obs] + 1e-5).all()
    assert (grid["mean"][obs] <= grid["max"][obs] + 1e-5).all()
    t, p, _ = read_tum(folder / "poses.tum")
    assert len(t) == info["summary"]["scans"] and (np.diff(t) > 0).all()
