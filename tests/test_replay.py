"""offroad-irl costmap --online: the drive replayed sweep by sweep into a bag of the input's
format, read back with rosbags (one grid, path and /tf a sweep, the input's messages kept,
the grid where the window is: the truth's pits under its dearer cells), the video read back
with opencv, and the geometry of the start, goal and grid origin."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rosbags.highlevel import AnyReader

from cli.irl import main
from conftest import REPO
from offroad_data.dataset.windows import WindowConfig, cell_centers_world, window_transform
from offroad_data.ingest.rostypes import typestore
from offroad_data.lattice import Lattice
from offroad_data.mapping.heightmap import HeightMap, HeightMapConfig
from offroad_irl.replay import _patch, goal_cell, grid_origin, occupancy, start_state

AVOID = REPO / "docs" / "results" / "models" / "F_avoid-obs"
SAMPLE = REPO / "sample_data" / "sample.bag"


def _replay(*args):
    return CliRunner().invoke(main, ["costmap", *map(str, args), "--online", "--quiet"])


@pytest.fixture(scope="module")
def sample_replay(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    res = _replay(AVOID, "--bag", SAMPLE, "--out", out / "r", "--video", out / "r.mp4")
    assert res.exit_code == 0, res.output
    return out


def _by_topic(bag: Path, fmt: str) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([bag], default_typestore=typestore(fmt)) as reader:
        for c, t, raw in reader.messages():
            out.setdefault(c.topic, []).append((t, c.msgtype, raw, c))
        return {k: [(t, reader.deserialize(raw, mt)) if k.startswith(("/traversability", "/tf"))
                    else (t, None) for t, mt, raw, _ in v] for k, v in out.items()}


def test_occupancy_scale():
    cost = np.array([[0.0, 10.0, 20.0, 45.0]], np.float32)
    seen = np.array([[True, True, True, False]])
    assert occupancy(cost, seen, 20.0).tolist() == [[0, 50, 100, -1]]


def test_the_grid_origin_puts_each_cell_where_the_window_has_it():
    """OccupancyGrid cell (i, j) lies at origin + R(yaw) (i + 1/2, j + 1/2) res; it must be
    the window's cell (row H - 1 - j, col i)."""
    cfg = WindowConfig()
    T = window_transform(np.array([12.0, -7.0]), 0.7, cfg)
    origin, yaw = grid_origin(T, cfg.size)
    n, res = cfg.size, cfg.resolution
    want = cell_centers_world(T, n).reshape(n, n, 2)  # [row, col]
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    for i, j in ((0, 0), (n - 1, 0), (0, n - 1), (37, 61)):
        got = origin + R @ (np.array([i + 0.5, j + 0.5]) * res)
        # float64 geometry on coordinates of tens of metres: rounding is about 1e-14 m, so
        # 1e-9 m leaves five orders of margin on any CPU (a wrong cell is 0.25 m off)
        assert np.allclose(got, want[n - 1 - j, i], atol=1e-9)


def test_the_labels_patch_holds_the_window_at_any_heading():
    """The online detectors' north-up patch (``PATCH_M`` a side) must hold every cell of the
    heading-up window, whatever the heading and wherever in its cell the vehicle is."""
    cfg = WindowConfig()
    hm = HeightMap(HeightMapConfig(resolution=cfg.resolution))
    rng = np.random.default_rng(5)
    for heading in np.linspace(-math.pi, math.pi, 73):
        xy = rng.uniform(-50.0, 50.0, 2)
        T = window_transform(xy, float(heading), cfg)
        grids, t_patch = _patch(hm, T, cfg.size)
        side = grids["observed"].shape[0]
        col, row = np.floor(np.linalg.solve(t_patch, np.vstack([
            cell_centers_world(T, cfg.size).T, np.ones(cfg.size ** 2)]))[:2]).astype(int)
        assert col.min() >= 0 and row.min() >= 0 and max(col.max(), row.max()) < side


def test_start_and_goal():
    lat = Lattice.kinematic()
    cfg = WindowConfig()
    heading = 0.3
    pose = np.eye(4)
    pose[:2, :2] = [[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]]
    T = window_transform(np.array([5.0, 2.0]), heading, cfg)
    # the vehicle 0.1 m right of the window's entry point (which lies on a cell boundary)
    right = np.array([math.sin(heading), -math.cos(heading)])
    pose[:2, 3] = np.array([5.0, 2.0]) + 0.1 * right
    r, c, k = start_state(lat, T, pose, cfg.size)
    # the vehicle 1 m above the middle of the bottom edge, facing up the picture
    assert (r, c) == (cfg.size - 4, cfg.size // 2) and k == 2
    # a straight trajectory along the heading: 20 m ahead lies inside the 25 m window
    s = np.linspace(0, 40, 401)
    xy = pose[:2, 3] + s[:, None] * np.array([math.cos(heading), math.sin(heading)])
    assert goal_cell(T, cfg.size, s, xy, 0.0, 20.0) == (cfg.size - 4 - 80, cfg.size // 2)
    # 30 m ahead does not: the farthest point inside the window is taken
    g = goal_cell(T, cfg.size, s, xy, 0.0, 30.0)
    assert g[0] == 0 and g[1] == cfg.size // 2


def test_the_replay_bag_reads_back(sample_replay):
    rep = json.loads((sample_replay / "r" / "replay.json").read_text())
    bag = sample_replay / "r" / "replay.bag"
    got = _by_topic(bag, "ros1")
    src = _by_topic(SAMPLE, "ros1")
    for topic, msgs in src.items():  # every input message kept
        assert len(got[topic]) == len(msgs), topic
    sweeps = rep["sweeps"]
    assert sweeps == len(src["/velodyne_points"])
    grids, paths, tfs = (got[t] for t in ("/traversability/costmap", "/traversability/path",
                                          "/tf"))
    assert len(grids) == len(paths) == len(tfs) == sweeps
    for (_, g), (_, tf) in zip(grids, tfs, strict=True):
        assert g.info.resolution == pytest.approx(0.25) and (g.info.width, g.info.height) == (100, 100)
        assert g.header.frame_id == "map" and len(g.data) == 100 * 100
        assert g.data.min() >= -1 and g.data.max() <= 100
        (t,) = tf.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("map", "base_link")
    assert sum(len(p.poses) > 1 for _, p in paths) >= sweeps // 2


@pytest.fixture(scope="module")
def depth_replay(tmp_path_factory):
    """The sample replayed with a cost the test knows: 1 + 40 x ``below_ground`` (metres),
    so that the LiDAR's own pit evidence is the cost; the grid's placement is then checked
    against the truth whatever a learned model makes of the online map (which tells pits
    from road poorly: docs/irl.md)."""
    from offroad_data.dataset.scenes import CHANNELS
    from offroad_irl import replay as replay_mod
    from offroad_irl.costmap import CostModel

    k = CHANNELS.index("below_ground")
    stub = CostModel(list(CHANNELS), lambda x: 1.0 + 40.0 * x[:, k], 7, "depth", "torch")
    out = tmp_path_factory.mktemp("depth") / "r"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(replay_mod, "load_model", lambda *a, **k: stub)
        mp.setattr(replay_mod, "_planning", lambda *a: (Lattice.kinematic(), "length"))
        res = _replay(AVOID, "--bag", SAMPLE, "--out", out)
    assert res.exit_code == 0, res.output
    return out


def test_the_truth_pits_lie_under_dearer_cells(depth_replay):
    """Each grid's cells, placed by its origin and yaw (as RViz places them), read the
    simulator's true masks (moved onto the map by the true-minus-estimated pose offset, as
    the scenes' truth labels are): over every sweep, seen pit cells must hold a higher
    occupancy than seen road cells. A grid flipped or turned wrong reads other cells."""
    from offroad_data.dataset.build import map_drive
    from offroad_data.dataset.labels import TruthLabels, read_grid
    from offroad_data.groundtruth import Truth
    from offroad_data.mapping.chain import MapConfig

    result = map_drive([SAMPLE], MapConfig())
    labels = TruthLabels.of(Truth.of_bag(SAMPLE), result)
    offset, T_truth, grids = labels.offset, labels.T_grid, labels.grids
    neg, road = grids[0], grids[2]
    got = _by_topic(depth_replay / "replay.bag", "ros1")
    pit_vals, road_vals, flipped = [], [], []
    jj, ii = np.mgrid[0:100, 0:100]
    for t, g in got["/traversability/costmap"]:
        o = g.info.origin
        yaw = 2 * math.atan2(o.orientation.z, o.orientation.w)
        R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        local = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5]) * g.info.resolution
        true_xy = (R @ local).T + [o.position.x, o.position.y] + offset(float(t))
        occ = np.asarray(g.data, np.int16)  # row-major: index j * width + i
        is_pit = read_grid(neg, T_truth, true_xy) > 0
        is_road = (read_grid(road, T_truth, true_xy) > 0) & ~is_pit
        seen = occ >= 0
        pit_vals.append(occ[is_pit & seen])
        road_vals.append(occ[is_road & seen])
        # the same cells with the grid's rows read the other way round
        flip = occ.reshape(100, 100)[::-1].ravel()
        flipped.append(flip[is_pit & (flip >= 0)])
    pits, roads = np.concatenate(pit_vals), np.concatenate(road_vals)
    assert len(pits) > 20
    # a pit's cells hold its depth below the ground (tenths of a metre and more, 4 or more
    # occupancy points each), the road's almost none: here 22 against 7, and 9 flipped
    assert pits.mean() > 1.5 * roads.mean(), (pits.mean(), roads.mean())
    assert np.concatenate(flipped).mean() < 0.6 * pits.mean()


def test_the_pipelined_replay_is_the_sequential_one(sample_replay, tmp_path):
    """Made beside the next sweep's mapping or after it, each sweep's cost map and path are
    the same: each sweep's work reads only its own copies of the map."""
    from offroad_data.dataset.build import BuildConfig
    from offroad_irl.replay import replay

    replay(AVOID, [SAMPLE], tmp_path / "seq", BuildConfig(), pipelined=False)
    a = _by_topic(sample_replay / "r" / "replay.bag", "ros1")
    b = _by_topic(tmp_path / "seq" / "replay.bag", "ros1")
    for topic in ("/traversability/costmap", "/traversability/path"):
        assert len(a[topic]) == len(b[topic])
        for (ta, ma), (tb, mb) in zip(a[topic], b[topic], strict=True):
            assert ta == tb
            if topic.endswith("costmap"):
                assert np.array_equal(ma.data, mb.data)
            else:
                assert [(p.pose.position.x, p.pose.position.y) for p in ma.poses] == \
                       [(p.pose.position.x, p.pose.position.y) for p in mb.poses]


def test_the_video_has_a_frame_per_sweep(sample_replay):
    import cv2

    rep = json.loads((sample_replay / "r" / "replay.json").read_text())
    cap = cv2.VideoCapture(str(sample_replay / "r.mp4"))
    assert cap.isOpened()
    frames = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames += 1
        assert frame.shape == (300, 900, 3)
    assert frames == rep["sweeps"] == rep["video"]["frames"]


def test_the_report_holds_timings_and_pits(sample_replay):
    rep = json.loads((sample_replay / "r" / "replay.json").read_text())
    for part in ("map", "read", "channels", "labels", "network", "path"):
        assert rep["timings_ms"][part]["median"] > 0
    assert rep["timings_ms"]["costmap_hz"] > 0
    assert rep["pits"]["pits"] >= 1
    assert all(isinstance(p["entered_5m"], (bool, type(None))) for p in rep["pits"]["by_pit"])


def test_a_ros2_bag_gives_a_ros2_replay(drive_ros2, tmp_path):
    out = tmp_path / "r"
    res = _replay(AVOID, "--bag", drive_ros2.bag, "--out", out)
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "replay.json").read_text())
    assert rep["format"] == "ros2" and rep["storage"] == "sqlite3"
    assert (out / "replay" / "metadata.yaml").exists()
    got = _by_topic(out / "replay", "ros2")
    assert len(got["/traversability/costmap"]) == rep["sweeps"] > 0
    src = _by_topic(drive_ros2.bag, "ros2")
    assert all(len(got[k]) == len(v) for k, v in src.items())


def test_online_options_are_checked(tmp_path):
    res = CliRunner().invoke(main, ["costmap", str(AVOID), "--bag", str(SAMPLE), "--out",
                                    str(tmp_path / "o"), "--video", str(tmp_path / "v.mp4")])
    assert res.exit_code == 1 and "--online" in res.output
    res = _replay(AVOID, "--bag", tmp_path / "missing.bag", "--out", tmp_path / "o")
    assert res.exit_code == 1 and "missing.bag" in res.output
    assert not (tmp_path / "o").exists()


def test_a_kitti_drive_replays_into_a_ros2_bag(kitti_drive, tmp_path):
    out = tmp_path / "r"
    res = _replay(AVOID, "--kitti", kitti_drive, "--out", out)
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "replay.json").read_text())
    assert rep["format"] == "ros2" and rep["copied_messages"] == 0 and rep["sweeps"] == 6
    got = _by_topic(out / "replay", "ros2")
    assert sorted(got) == ["/tf", "/traversability/costmap", "/traversability/path"]
    assert all(len(v) == 6 for v in got.values())
