"""offroad-data build: scenes with demonstrations as Parquet shards, checked against truth."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from trajectory_metrics import read_tum, truth_at, umeyama

from cli.data import main
from conftest import REPO
from offroad_data.dataset.shards import read_scenes, tensor_numpy
from offroad_data.dataset.windows import grid_to_world, world_to_grid
from offroad_data.lattice import Lattice

SAMPLE = REPO / "sample_data" / "sample.bag"
GOLDEN = REPO / "tests" / "golden" / "scenes-v2"


@pytest.fixture(scope="session")
def dataset(map_drive, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "scenes"
    r = CliRunner().invoke(main, ["build", "--bag", str(map_drive.bag), "--out", str(out),
                                  "--quiet"])
    assert r.exit_code == 0, r.output
    return out


def _rows(folder):
    return read_scenes(folder).to_pylist()


def _alignment(map_drive, dataset, tmp_path_factory):  # noqa: ARG001 - dataset built first
    """Rigid map -> truth alignment from the poses (the map sits where GNSS put it)."""
    folder = tmp_path_factory.mktemp("m") / "map"
    r = CliRunner().invoke(main, ["map", "--bag", str(map_drive.bag), "--out", str(folder),
                                  "--quiet", "--datum", "39.9925,116.3055,50.0"])
    assert r.exit_code == 0
    t, p, _ = read_tum(folder / "poses.tum")
    tp, _ = truth_at(map_drive.truth, t)
    return umeyama(p, tp)


def test_dataset_validates_and_reads_back(dataset):
    r = CliRunner().invoke(main, ["validate", str(dataset)])
    assert r.exit_code == 0 and "valid: " in r.output, r.output
    info = json.loads((dataset / "info.json").read_text())
    assert info["channels"][0] == "max_height" and info["grid"]["height"] == 100
    assert Lattice.from_dict(info["lattice"]).same_as(Lattice.kinematic())
    assert info["counts"]["scenes"] >= 3
    shard = dataset / info["shards"][0]["file"]
    df = pd.read_parquet(shard)
    assert {"scene_id", "features", "labels", "T_world_grid", "lattice_path"} <= set(df.columns)
    table = pq.read_table(shard)
    feats = tensor_numpy(table, "features")
    assert feats.shape[1:] == (len(info["channels"]), 100, 100) and np.isfinite(feats).all()


def test_start_goal_and_lattice_path_follow_the_true_crossing(dataset, map_drive,
                                                             tmp_path_factory):
    R, t = _alignment(map_drive, dataset, tmp_path_factory)
    truth = pd.read_parquet(map_drive.truth / "poses.parquet")
    true_xy = truth[["x", "y"]].to_numpy()
    # The true path in the map's frame: invert the map -> truth alignment.
    true_in_map = (np.column_stack([true_xy, truth["z"]]) - t) @ R
    lat = Lattice.kinematic()
    rows = _rows(dataset)
    assert len(rows) >= 3
    for rec in rows:
        T = np.array(rec["T_world_grid"]).reshape(3, 3)
        g = world_to_grid(T, true_in_map[:, :2])
        inside = (g[:, 0] >= 0) & (g[:, 0] < 100) & (g[:, 1] >= 0) & (g[:, 1] < 100)
        flips = np.flatnonzero(np.diff(inside.astype(int)))
        enter = g[[f + 1 for f in flips if inside[f + 1]]]
        leave = g[[f for f in flips if inside[f]]]
        start = np.array([rec["start"]["col"] + 0.5, rec["start"]["row"] + 0.5])
        goal = np.array([rec["goal"]["col"] + 0.5, rec["goal"]["row"] + 0.5])
        assert np.hypot(*(enter - start).T).min() <= 1.0  # one cell, from the cell centre
        assert np.hypot(*(leave - goal).T).min() <= 1.0
        path = np.array([[s["row"], s["col"], s["orientation"]] for s in rec["lattice_path"]])
        assert lat.is_feasible(path)
        assert rec["quality"]["lattice_fit_mean_cells"] <= 1.0


def test_grid_cells_map_to_the_right_world_points(dataset, map_drive, tmp_path_factory):
    """max_height + z_ref at road cells, taken to the truth frame, lies on the true terrain."""
    R, t = _alignment(map_drive, dataset, tmp_path_factory)
    info = json.loads((dataset / "info.json").read_text())
    grids = map_drive.grids()
    TT = np.array(map_drive.truth_info()["grid"]["T_world_grid"])
    table = read_scenes(dataset)
    feats = tensor_numpy(table, "features")
    errs = []
    for k, rec in enumerate(table.select(["T_world_grid", "z_ref"]).to_pylist()):
        T = np.array(rec["T_world_grid"]).reshape(3, 3)
        obs = feats[k, info["channels"].index("observed")] > 0
        rr, cc = np.nonzero(obs)
        xy = grid_to_world(T, np.stack([cc + 0.5, rr + 0.5], 1))
        z = feats[k, 0][rr, cc] + rec["z_ref"]
        w = np.column_stack([xy, z]) @ R.T + t
        col = np.floor((w[:, 0] - TT[0, 2]) / TT[0, 0]).astype(int)
        row = np.floor((w[:, 1] - TT[1, 2]) / TT[1, 1]).astype(int)
        h, w_ = grids["road"].shape
        ok = (row >= 0) & (row < h) & (col >= 0) & (col < w_)
        road = grids["road"][row[ok], col[ok]] == 1
        ok[ok] &= road & (grids["negative_obstacles"][row[ok], col[ok]] == 0)
        errs.append(w[ok, 2] - grids["terrain"][row[ok], col[ok]])
    e = np.concatenate(errs)
    assert len(e) > 2000
    assert np.sqrt(np.mean((e - np.median(e)) ** 2)) < 0.05


def test_same_input_gives_the_same_dataset(dataset, map_drive, tmp_path):
    out = tmp_path / "again"
    r = CliRunner().invoke(main, ["build", "--bag", str(map_drive.bag), "--out", str(out),
                                  "--quiet"])
    assert r.exit_code == 0
    a = json.loads((dataset / "info.json").read_text())
    b = json.loads((out / "info.json").read_text())
    assert [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]
    assert read_scenes(dataset).column("scene_id").to_pylist() == \
        read_scenes(out).column("scene_id").to_pylist()


def test_existing_dataset_and_non_datasets_are_refused(dataset, tmp_path):
    r = CliRunner().invoke(main, ["build", "--bag", str(SAMPLE), "--out",
                                  str(dataset), "--quiet"])
    assert r.exit_code == 1 and "already holds a dataset; pass --overwrite" in r.output
    (tmp_path / "data").mkdir()
    r = CliRunner().invoke(main, ["validate", str(tmp_path)])
    assert r.exit_code == 1 and "is not a dataset (no info.json" in r.output
    r = CliRunner().invoke(main, ["inspect", str(tmp_path)])
    assert r.exit_code == 1 and "is not a dataset" in r.output


def test_inspect_and_render(dataset, tmp_path):
    r = CliRunner().invoke(main, ["inspect", str(dataset), "--json"])
    s = json.loads(r.output)
    assert s["counts"]["by_behavior"] == {"expert": s["scenes"]}
    assert set(s["channels"]) >= {"max_height", "observed"}
    png = tmp_path / "sheet.png"
    r = CliRunner().invoke(main, ["render", str(dataset), "--out", str(png), "--grid", "2x2"])
    assert r.exit_code == 0 and png.stat().st_size > 10_000
    r = CliRunner().invoke(main, ["render", str(dataset), "--out", str(png), "--scene", "nope"])
    assert r.exit_code == 1 and "no scene 'nope'" in r.output


@pytest.fixture(scope="session")
def second_drive(tmp_path_factory):
    out = tmp_path_factory.mktemp("second") / "second.bag"
    r = CliRunner().invoke(main, ["simulate", "--out", str(out), "--seed", "21", "--duration",
                                  "18", "--scan-rate", "1", "--scenario", "flat-road",
                                  "--quiet"])
    assert r.exit_code == 0, r.output
    return out


def test_a_killed_build_resumes_to_the_same_dataset(second_drive, tmp_path):
    import subprocess
    import sys
    import time

    bags = ["--bag", str(SAMPLE), "--bag", str(second_drive)]
    whole = tmp_path / "whole"  # uninterrupted, and two bags mapped at once
    r = CliRunner().invoke(main, ["build", *bags, "--out", str(whole), "--quiet", "--jobs", "2"])
    assert r.exit_code == 0, r.output
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "cli.data", "build", *bags, "--out", str(killed), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not list((killed / ".build-cache").glob("*.json")) and time.time() < deadline:
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    assert list((killed / ".build-cache").glob("*.json")), "the build never finished a bag"
    assert not (killed / "info.json").exists()  # never a partial dataset that looks whole
    r = CliRunner().invoke(main, ["validate", str(killed)])
    assert r.exit_code == 1 and "is not a dataset" in r.output
    r = CliRunner().invoke(main, ["build", *bags, "--out", str(killed), "--quiet"])
    assert r.exit_code == 0, r.output
    a = json.loads((whole / "info.json").read_text())
    b = json.loads((killed / "info.json").read_text())
    assert [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]
    assert a["counts"] == b["counts"] and not (killed / ".build-cache").exists()
    assert a["counts"]["by_tag"].get("flat-road", 0) >= 1


def test_bags_by_glob(tmp_path):
    r = CliRunner().invoke(main, ["build", "--bag", str(REPO / "sample_data" / "sam*.bag"), "--out",
                                  str(tmp_path / "g"), "--quiet"])
    assert r.exit_code == 0 and "from 1 bag(s)" in r.output, r.output
    r = CliRunner().invoke(main, ["build", "--bag", str(REPO / "sample_data" / "none*.bag"), "--out",
                                  str(tmp_path / "h")])
    assert r.exit_code == 1 and "no bag matches" in r.output


def test_the_same_bag_twice_is_refused(tmp_path):
    r = CliRunner().invoke(main, ["build", "--bag", str(SAMPLE), "--bag",
                                  str(SAMPLE), "--out", str(tmp_path / "x")])
    assert r.exit_code == 1 and "are the same bag; give it once" in r.output


def test_golden_dataset_still_reads():
    """A dataset written by an earlier build (tests/golden/make_golden.py) still loads."""
    r = CliRunner().invoke(main, ["validate", str(GOLDEN)])
    assert r.exit_code == 0, r.output
    table = read_scenes(GOLDEN)
    assert table.column("scene_id").to_pylist() == ["golden-0000", "golden-0001"]
    feats = tensor_numpy(table, "features")
    labels = tensor_numpy(table, "labels")
    assert feats.dtype == np.float32 and labels.dtype == np.uint8
    # The pit of scene 0: 0.5 m deep, radius 4 cells around (row 50, col 45), labelled.
    # make_golden computes the heights in float32: 0.01 * 50 - 0.5 rounds to within eps32 of 0
    assert feats[0, 0, 50, 45] == pytest.approx(0.01 * 50 - 0.5, abs=np.finfo(np.float32).eps)
    assert feats[0, 0, 50, 40] == pytest.approx(0.01 * 50)
    assert labels[0, 0, 50, 45] == 1 and labels[0, 0].sum() == labels[0, 0][46:55, 41:50].sum()
    assert feats[1, 0].max() == 0.0 and labels[1, 0].sum() == 0
    info = json.loads((GOLDEN / "info.json").read_text())
    assert info["version"] == 2 and info["counts"]["by_tag"] == {"negative-obstacles": 1,
                                                                "flat-road": 1}


def test_a_shard_with_other_channels_is_refused(tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(GOLDEN, copy)
    info = json.loads((copy / "info.json").read_text())
    n = len(info["channels"])
    info["channels"] = info["channels"][:-1]
    (copy / "info.json").write_text(json.dumps(info))
    r = CliRunner().invoke(main, ["validate", str(copy)])  # stats.json lists n channels
    assert r.exit_code == 1 and "stats.json: its channels" in r.output
    stats = json.loads((copy / "stats.json").read_text())
    stats["channels"].pop(list(stats["channels"])[-1])
    (copy / "stats.json").write_text(json.dumps(stats))
    r = CliRunner().invoke(main, ["validate", str(copy)])  # now the shard's schema differs
    assert r.exit_code == 1 and f"schema differs from the dataset's ({n - 1} channels" in r.output
    info["channels"] = json.loads((GOLDEN / "info.json").read_text())["channels"]
    info["version"] = 7
    (copy / "info.json").write_text(json.dumps(info))
    r = CliRunner().invoke(main, ["validate", str(copy)])
    assert r.exit_code == 1 and "offroad-scenes version 7; this toolkit reads version 2" in r.output


def test_full_map_mode_sees_at_least_what_the_online_view_saw(tmp_path):
    """--map full samples the finished map: every cell seen on entering is seen, and more."""
    out = {}
    for mode in ("online", "full"):
        folder = tmp_path / mode
        r = CliRunner().invoke(main, ["build", "--bag", str(SAMPLE), "--out",
                                      str(folder), "--map", mode, "--quiet"])
        assert r.exit_code == 0, r.output
        t = read_scenes(folder)
        out[mode] = tensor_numpy(t, "features")
    obs = 5  # the `observed` channel
    online, full = out["online"][:, obs] > 0, out["full"][:, obs] > 0
    assert online.shape == full.shape and not (online & ~full).any()
    assert full.sum() > 1.2 * online.sum()


def test_cost_truth_label_holds_the_true_cost_by_place(dataset, map_drive):
    """cost_truth decodes to the true cost of docs/simulator.md: pit cells dearer than the
    pit cost, plain road between 1 and 1 + centre_weight, obstacles at least their cost."""
    from offroad_data.dataset.labels import COST_LABEL, decode_cost

    info = json.loads((dataset / "info.json").read_text())
    names = info["labels"]
    assert COST_LABEL in names
    dr = map_drive.config.driver
    rows = _rows(dataset)
    table = pq.read_table(dataset / info["shards"][0]["file"])
    labels = tensor_numpy(table, "labels")
    assert len(rows) >= 3
    for lab in labels:
        cost = decode_cost(lab[names.index(COST_LABEL)])
        neg, pos, road = (lab[names.index(n)] > 0 for n in
                          ("negative_obstacle_truth", "positive_obstacle_truth", "road_truth"))
        known = np.isfinite(cost)
        assert known.mean() > 0.9
        assert (cost[neg & known] >= (1 + dr.pit_cost) / 1.013).all()
        assert (cost[pos & known] >= dr.obstacle_cost / 1.013).all()
        plain = road & ~neg & known & (cost < dr.pit_cost)
        assert plain.sum() > 500
        assert cost[plain].min() >= 1.0 and cost[plain].max() <= (1 + dr.centre_weight) * 1.013


def _move_first_fix(src, dst, metres_north=1000.0):
    """A copy of a ROS1 bag whose first GNSS fix lies ``metres_north`` off."""
    from rosbags.rosbag1 import Reader, Writer

    from offroad_data.ingest.rostypes import typestore

    ts = typestore("ros1")
    moved = False
    with Reader(src) as r, Writer(dst) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts, msgdef=c.msgdef.data,
                                        md5sum=c.digest, callerid=c.ext.callerid,
                                        latching=c.ext.latching) for c in r.connections}
        for c, t, raw in r.messages():
            if c.msgtype == "sensor_msgs/msg/NavSatFix" and not moved:
                msg = ts.deserialize_ros1(raw, c.msgtype)
                msg.latitude += metres_north / 111_000.0
                raw, moved = ts.serialize_ros1(msg, c.msgtype), True
            w.write(conns[c.id], t, raw)
    truth = src.with_suffix(".truth")
    if truth.exists():
        import shutil

        shutil.copytree(truth, dst.with_suffix(".truth"))
    return dst


def test_build_reports_what_mapping_skipped(second_drive, tmp_path):
    """The mapping stage's summary (a bad first fix skipped) is printed by build, as by map,
    and recorded in info.json's provenance."""
    bag = _move_first_fix(second_drive, tmp_path / "moved.bag")
    r = CliRunner().invoke(main, ["build", "--bag", str(bag), "--out", str(tmp_path / "d"),
                                  "--quiet"])
    assert r.exit_code == 0, r.output
    line = "/gnss/fix: fixes jumping faster than 40 m/s, skipped: 1"
    assert f"moved.bag: skipped or fixed: {line}" in r.output, r.output
    info = json.loads((tmp_path / "d" / "info.json").read_text())
    assert info["provenance"]["ingest"][str(bag)][line.removesuffix(": 1")] == 1


def test_views_mapped_once_are_the_datasets_built_one_by_one(tmp_path, map_drive):
    """build_views (the study's full and online views of a drive) maps the bag once and
    writes exactly the datasets that build_dataset writes for each view on its own: the same
    info.json (sources, config) and the same scenes, cell for cell (one mapping, so the same
    float operations: compared exactly)."""
    from dataclasses import replace

    from offroad_data.dataset.build import BuildConfig, build_dataset, build_views
    from offroad_data.dataset.scenes import SceneConfig
    from offroad_data.errors import OffroadDataError

    cfgs = {m: BuildConfig(scenes=SceneConfig(map_mode=m)) for m in ("full", "online")}
    summaries = build_views(map_drive.bag, [(tmp_path / "v" / m, c) for m, c in cfgs.items()])
    assert [s.scenes for s in summaries] == [len(read_scenes(tmp_path / "v" / m)) for m in cfgs]
    for mode, cfg in cfgs.items():
        build_dataset([map_drive.bag], tmp_path / "one" / mode, cfg)
        a, b = read_scenes(tmp_path / "v" / mode), read_scenes(tmp_path / "one" / mode)
        assert len(a) > 0 and a.column_names == b.column_names
        assert a.column("scene_id").to_pylist() == b.column("scene_id").to_pylist()
        for name in ("features", "labels", "lattice_path", "trajectory"):
            assert a.column(name).equals(b.column(name)), (mode, name)
        info_a = json.loads((tmp_path / "v" / mode / "info.json").read_text())
        info_b = json.loads((tmp_path / "one" / mode / "info.json").read_text())
        for key in ("provenance", "counts", "labels", "channels"):
            assert info_a.get(key) == info_b.get(key), key
        assert not (tmp_path / "v" / mode / ".build-cache").exists()  # finished, cache gone
    with pytest.raises(OffroadDataError, match="share its"):
        build_views(map_drive.bag, [(tmp_path / "x", cfgs["full"]), (tmp_path / "y", BuildConfig(
            map=replace(cfgs["full"].map, deskew=False), scenes=cfgs["online"].scenes))])
