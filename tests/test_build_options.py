"""Every mapping option on build (issue #14): topics, extrinsics, per-laser calibration, datum,
deskew, a config file of every stage; each one in the effective config of info.json, in the
resume cache's key, and in every worker of --jobs."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from cli.data import main
from offroad_data.config import from_dict
from offroad_data.dataset import build as build_mod
from offroad_data.dataset.build import CACHE, build_dataset, cache_key, map_file_digests
from offroad_data.dataset.buildconfig import BuildConfig, load_build_config
from offroad_data.dataset.shards import read_info, read_scenes, tensor_numpy
from offroad_data.errors import OffroadDataError
from offroad_data.mapping.negobs import DetectorConfig
from offroad_data.sim.bagwrite import BagSink
from offroad_data.sim.lidar import POINT_DTYPE

DATUM = (39.9925, 116.3055, 50.0)
T0 = 1_600_000_000_000_000_000
LIDAR_Z = 1.8  # the LiDAR's height above base_link, which sits on the ground
# Two clouds of the same drive: the ground as the main LiDAR sees it, and a plane 1 m higher
# on the other topic, so a scene's heights (relative to base_link at entry) tell which was used.
TOPICS = {"/velodyne_points": 0.0, "/other_points": 1.0}
CALIB = f'[velodyne]\nparent = "base_link"\nxyz = [0.0, 0.0, {LIDAR_Z}]\nrpy_deg = [0, 0, 0]\n'


def _cloud(k: int, ground_z: float, n: int = 2000) -> np.ndarray:
    rng = np.random.default_rng(k)
    pts = np.zeros(n, POINT_DTYPE)
    ang = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(3, 20, n)
    pts["x"], pts["y"], pts["z"] = r * np.cos(ang), r * np.sin(ang), ground_z - LIDAR_Z
    pts["ring"] = rng.integers(0, 64, n)
    pts["time"] = np.mod(np.pi - ang, 2 * np.pi) / (2 * np.pi) * 0.1
    return pts


def write_bag(path, *, topics=("/velodyne_points",), tf_static=True, steps=300, east=0.0):
    """A 30 s drive east at 2 m/s (GNSS and IMU at 10 Hz, a cloud every 0.5 s on each topic),
    ``east`` metres further east; /tf_static with the LiDAR mount only if ``tf_static``."""
    import pymap3d

    sink = BagSink(path, "ros1", "none")
    if tf_static:
        sink.add_topic("/tf_static", "tf2_msgs/msg/TFMessage", latching=True)
    sink.add_topic("/imu/data", "sensor_msgs/msg/Imu")
    sink.add_topic("/gnss/fix", "sensor_msgs/msg/NavSatFix")
    for t in topics:
        sink.add_topic(t, "sensor_msgs/msg/PointCloud2")
    q = np.array([0.0, 0.0, 0.0, 1.0])
    if tf_static:
        sink.write("/tf_static", T0, sink.tf_static(T0, "/tf_static", [
            ("base_link", "velodyne", np.array([0.0, 0.0, LIDAR_Z]), q)]))
    for k in range(steps):
        t = T0 + k * 100_000_000
        lat, lon, alt = pymap3d.enu2geodetic(east + 0.2 * k, 0.0, 0.0, *DATUM)
        sink.write("/gnss/fix", t, sink.navsatfix(t, "base_link", "/gnss/fix", lat, lon, alt,
                                                  np.full(3, 0.01)))
        sink.write("/imu/data", t, sink.imu(t, "base_link", "/imu/data", q, np.zeros(3),
                                            np.array([0, 0, 9.81]), np.full(3, 1e-4), 1e-4,
                                            1e-2))
        if k % 5 == 0:
            for topic in topics:
                sink.write(topic, t, sink.pointcloud2(t, "velodyne", topic,
                                                      _cloud(k, TOPICS[topic])))
    sink.close()
    return path


@pytest.fixture(scope="module")
def plain_bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("plain") / "plain.bag")


@pytest.fixture(scope="module")
def awkward_bags(tmp_path_factory):
    """Two drives with two cloud topics and no /tf_static, and the extrinsics they need."""
    folder = tmp_path_factory.mktemp("awkward")
    bags = [write_bag(folder / f"awkward{k}.bag", topics=tuple(TOPICS), tf_static=False,
                      east=100.0 * k) for k in range(2)]
    calib = folder / "calib.toml"
    calib.write_text(CALIB)
    return bags, calib


def _build(*args):
    return CliRunner().invoke(main, ["build", "--quiet", "--no-register", *args])


def _ground(folder):
    """Per scene: the median mean_height of its observed cells (metres above base_link)."""
    info = read_info(folder)
    feats = tensor_numpy(read_scenes(folder), "features")
    mean, obs = (feats[:, info["channels"].index(c)] for c in ("mean_height", "observed"))
    return np.array([np.median(m[o > 0]) for m, o in zip(mean, obs, strict=True)])


def test_a_bag_with_two_clouds_and_no_tf_static_builds_with_the_options(awkward_bags, tmp_path):
    """What `map` could map and `build` could not: each option is needed, and used."""
    (bag, _), calib = awkward_bags
    r = _build("--bag", str(bag), "--out", str(tmp_path / "a"), "--calib", str(calib))
    assert r.exit_code == 1 and "several point cloud topics" in r.output
    assert "choose one with --lidar-topic" in r.output
    r = _build("--bag", str(bag), "--out", str(tmp_path / "a"), "--lidar-topic", "/other_points")
    assert r.exit_code == 1 and "give one with --calib FILE" in r.output, r.output
    for topic, ground in TOPICS.items():
        out = tmp_path / topic.strip("/")
        r = _build("--bag", str(bag), "--out", str(out), "--lidar-topic", topic,
                   "--calib", str(calib))
        assert r.exit_code == 0, r.output
        z = _ground(out)
        assert len(z) >= 3 and np.allclose(z, ground, atol=0.05), (topic, z)
        info = read_info(out)
        assert info["provenance"]["config"]["map"]["lidar_topic"] == topic


def test_jobs_give_every_worker_the_options(awkward_bags, tmp_path):
    """Two bags mapped in two processes: each worker needs --lidar-topic and --calib (without
    them it fails, see above), and the chosen topic's ground is in every scene."""
    bags, calib = awkward_bags
    out = tmp_path / "jobs"
    r = _build(*sum((["--bag", str(b)] for b in bags), []), "--out", str(out), "--jobs", "2",
               "--lidar-topic", "/other_points", "--calib", str(calib))
    assert r.exit_code == 0, r.output
    sources = read_scenes(out).column("source").to_pylist()
    assert set(sources) == {b.name for b in bags}
    assert np.allclose(_ground(out), TOPICS["/other_points"], atol=0.05)


def _options(calib, lidar_calib):
    """One build config per option of build (each differing from the defaults in it)."""
    return {
        "lidar_topic": load_build_config(None, map_options={"lidar_topic": "/other_points"}),
        "gnss_topic": load_build_config(None, map_options={"gnss_topic": "/gnss/fix"}),
        "imu_topic": load_build_config(None, map_options={"imu_topic": "/imu/data"}),
        "odom_topic": load_build_config(None, map_options={"odom_topic": "/odom"}),
        "calib": load_build_config(None, map_options={"calib": str(calib)}),
        "lidar_calib": load_build_config(None, map_options={"lidar_calib": str(lidar_calib)}),
        "datum": load_build_config(None, map_options={"datum": DATUM}),
        "no_deskew": load_build_config(None, map_options={"deskew": False}),
        "no_register": load_build_config(None, register=False),
        "map": load_build_config(None, map_mode="full"),
        "spacing": load_build_config(None, spacing=7.0),
        "detector": replace(BuildConfig(), detector=DetectorConfig(depth=0.3)),
    }


def test_every_option_changes_the_cache_key(tmp_path):
    calib, lidar_calib = tmp_path / "calib.toml", tmp_path / "lasers.yaml"
    calib.write_text(CALIB)
    lidar_calib.write_text("lasers: []\n")
    base = cache_key("0" * 64, BuildConfig(), ["negative_obstacle"], {})
    keys = {name: cache_key("0" * 64, cfg, ["negative_obstacle"], map_file_digests(cfg.map))
            for name, cfg in _options(calib, lidar_calib).items()}
    assert base not in keys.values()
    assert len(set(keys.values())) == len(keys), keys  # and no two options share a key
    # the same file name with other content is another key
    cfg = load_build_config(None, map_options={"lidar_calib": str(lidar_calib)})
    before = cache_key("0" * 64, cfg, ["negative_obstacle"], map_file_digests(cfg.map))
    lidar_calib.write_text("lasers: [{laser_id: 0}]\n")
    after = cache_key("0" * 64, cfg, ["negative_obstacle"], map_file_digests(cfg.map))
    assert before != after


def _interrupted(monkeypatch, bags, out, cfg):
    """A build stopped after its bags' scenes reached the cache, before the dataset."""
    def stop(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(build_mod, "write_built", stop)
        with pytest.raises(KeyboardInterrupt):
            build_dataset(bags, out, cfg)
    assert list((out / CACHE).glob("*.json")), "the first run left no cache entry"


def _shards(folder):
    return [s["sha256"] for s in read_info(folder)["shards"]]


def test_a_rebuild_with_another_option_never_reuses_the_old_scenes(awkward_bags, tmp_path,
                                                                   monkeypatch):
    (bag, _), calib = awkward_bags
    base = load_build_config(None, register=False, map_options={"calib": str(calib)})
    first = replace(base, map=replace(base.map, lidar_topic="/velodyne_points"))
    second = replace(base, map=replace(base.map, lidar_topic="/other_points"))
    clean = tmp_path / "clean"
    build_dataset([bag], clean, second)
    out = tmp_path / "d"
    _interrupted(monkeypatch, [bag], out, first)
    build_dataset([bag], out, second)
    assert _shards(out) == _shards(clean)
    assert np.allclose(_ground(out), TOPICS["/other_points"], atol=0.05)
    # the control: the same config again does reuse the cache (the run cannot map the bag)
    again = tmp_path / "again"
    _interrupted(monkeypatch, [bag], again, second)
    monkeypatch.setattr(build_mod, "build_map", lambda *a, **k: pytest.fail("mapped again"))
    build_dataset([bag], again, second)
    assert _shards(again) == _shards(clean)


def test_an_edited_calibration_file_builds_the_bag_again(awkward_bags, tmp_path, monkeypatch):
    """--calib names the same file, whose LiDAR height changed: the scenes are new. (The
    resumed build runs as its own command: the ingest stage keeps a file it read once per
    process.)"""
    import subprocess
    import sys

    from conftest import REPO

    (bag, _), _ = awkward_bags
    calib = tmp_path / "calib.toml"
    calib.write_text(CALIB)
    cfg = load_build_config(None, register=False, map_options={
        "calib": str(calib), "lidar_topic": "/velodyne_points"})
    out = tmp_path / "d"
    _interrupted(monkeypatch, [bag], out, cfg)
    calib.write_text(CALIB.replace(f"{LIDAR_Z}]", f"{LIDAR_Z + 0.5}]"))
    done = subprocess.run([sys.executable, "-m", "cli.data", "build", "--bag", str(bag), "--out",
                           str(out), "--quiet", "--no-register", "--calib", str(calib),
                           "--lidar-topic", "/velodyne_points"], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert np.allclose(_ground(out), 0.5, atol=0.05)  # the LiDAR 0.5 m higher: so the ground
    info = read_info(out)
    assert info["provenance"]["map_files"]["calib"]["sha256"] == map_file_digests(cfg.map)["calib"]


def test_info_json_holds_the_effective_config_of_every_stage(plain_bag, tmp_path):
    """Options from a config file and the command line (which wins) land in info.json, which
    reads back into the same BuildConfig; validate and inspect still read the dataset."""
    (tmp_path / "cal").mkdir()
    lasers = tmp_path / "cal" / "lasers.yaml"
    lasers.write_text("lasers: []\n")
    cfg_file = tmp_path / "build.toml"
    cfg_file.write_text('[build]\nshard_size = 2\n[build.map]\nlidar_topic = "/nope"\n'
                        'lidar_calib = "cal/lasers.yaml"\ndeskew = true\n'
                        '[build.map.register]\nenabled = false\n'
                        "[build.detector]\nmin_cells = 7\ndepth = 0.25\n"
                        "[build.scenes.windows]\nspacing = 6.0\n")
    out = tmp_path / "d"
    r = CliRunner().invoke(main, [
        "build", "--bag", str(plain_bag), "--out", str(out), "--quiet", "--config", str(cfg_file),
        "--lidar-topic", "/velodyne_points", "--gnss-topic", "/gnss/fix", "--imu-topic",
        "/imu/data", "--datum", ",".join(map(str, DATUM)), "--no-deskew"])
    assert r.exit_code == 0, r.output
    info = read_info(out)
    saved = info["provenance"]["config"]
    cfg = from_dict(BuildConfig, saved, where="info.json")
    assert cfg.map.lidar_topic == "/velodyne_points"  # the option over the file
    assert cfg.map.gnss_topic == "/gnss/fix" and cfg.map.imu_topic == "/imu/data"
    assert cfg.map.datum == DATUM and cfg.map.deskew is False
    assert cfg.map.lidar_calib == str(lasers)  # relative to the config file's folder
    assert cfg.map.register.enabled is False and cfg.scenes.windows.spacing == 6.0
    assert cfg.detector == DetectorConfig(min_cells=7, depth=0.25) and cfg.shard_size == 2
    assert info["provenance"]["map_files"] == {
        "lidar_calib": {"path": str(lasers), "sha256": map_file_digests(cfg.map)["lidar_calib"]}}
    assert len(info["shards"]) == -(-info["counts"]["scenes"] // 2)
    r = CliRunner().invoke(main, ["validate", str(out)])
    assert r.exit_code == 0 and "valid: " in r.output, r.output
    r = CliRunner().invoke(main, ["inspect", str(out), "--json"])
    assert r.exit_code == 0 and json.loads(r.output)["scenes"] == info["counts"]["scenes"]


def test_the_detector_gets_its_config(plain_bag, tmp_path, monkeypatch):
    seen = []
    real = build_mod.detect_negative_obstacles

    def spy(grids, T, path, config=None):
        seen.append(config)
        return real(grids, T, path, config)

    monkeypatch.setattr(build_mod, "detect_negative_obstacles", spy)
    cfg = replace(load_build_config(None, register=False),
                  detector=DetectorConfig(min_depth=0.5, path_distance=3.0))
    build_dataset([plain_bag], tmp_path / "d", cfg)
    assert seen == [DetectorConfig(min_depth=0.5, path_distance=3.0)]


@pytest.mark.parametrize(("text", "message"), [
    ("[build.detector]\nmin_cels = 3", r"cfg.toml \[build.detector\]: unknown key\(s\) min_cels"),
    ("[build.detector]\ndepth = -0.1", r"cfg.toml \[build.detector\]: depth must not be negative"),
    ("[build.detector]\nmin_cells = 2.5", r"\[build.detector\]: min_cells must be an integer"),
    ("[build.map]\nlidar_calib = 3", r"cfg.toml \[build.map\]: lidar_calib must be a string"),
    ("[build.map]\ndatum = [95.0, 0.0, 0.0]", r"cfg.toml \[build.map\]: datum must be latitude"),
    ("[build.map]\ndatum = [1.0, 2.0]", r"\[build.map\]: datum must be a list of 3 numbers"),
    ("[build.map]\ndeskew = 0", r"cfg.toml \[build.map\]: deskew must be true or false"),
    ('[build.map]\nlidar_calib = "nope.yaml"',
     r"cfg.toml \[build.map\]: lidar_calib: per-laser calibration file .*nope.yaml does not "),
    ('[build.map]\ncalib = "."', r"cfg.toml \[build.map\]: calib: extrinsics file .* is not a"),
    ("[map]\ndeskew = false", r"cfg.toml: unknown section \[map\]"),
])
def test_a_bad_build_config_names_file_section_and_key(tmp_path, text, message):
    path = tmp_path / "cfg.toml"
    path.write_text(text + "\n")
    with pytest.raises(OffroadDataError, match=message):
        load_build_config(path)


def test_an_option_overrides_a_missing_file_of_the_config(tmp_path):
    """The file's calib does not exist, but --calib replaces it: no error, the option's."""
    path = tmp_path / "cfg.toml"
    path.write_text('[build.map]\ncalib = "gone.toml"\nlidar_topic = "/a"\n')
    calib = tmp_path / "real.toml"
    calib.write_text(CALIB)
    cfg = load_build_config(path, map_options={"calib": str(calib), "lidar_topic": None})
    assert cfg.map.calib == str(calib) and cfg.map.lidar_topic == "/a"


@pytest.mark.parametrize("command", ["map", "build"])
def test_a_missing_calibration_file_is_named_with_its_option(plain_bag, tmp_path, command):
    for option, what in (("--lidar-calib", "per-laser calibration file"),
                         ("--calib", "extrinsics file")):
        out = tmp_path / f"{command}{option}"
        r = CliRunner().invoke(main, [command, "--bag", str(plain_bag), "--out", str(out),
                                      "--quiet", option, str(tmp_path / "missing.file")])
        assert r.exit_code == 1, r.output
        assert f"ERROR: {option}: {what} {tmp_path / 'missing.file'} does not exist" in r.output
        assert not out.exists()


def test_map_passes_the_per_laser_calibration_through(plain_bag, tmp_path):
    lasers = tmp_path / "lasers.yaml"
    lasers.write_text("lasers: []\n")
    r = CliRunner().invoke(main, ["map", "--bag", str(plain_bag), "--out", str(tmp_path / "m"),
                                  "--quiet", "--no-register", "--lidar-calib", str(lasers)])
    assert r.exit_code == 0, r.output
    info = json.loads((tmp_path / "m" / "map.json").read_text())
    assert info["config"]["lidar_calib"] == str(lasers)


@pytest.mark.parametrize("value", ["39.9,116.3", "north,116.3,50", "91,116.3,50"])
def test_a_bad_datum_option_is_named(plain_bag, tmp_path, value):
    r = _build("--bag", str(plain_bag), "--out", str(tmp_path / "d"), "--datum", value)
    assert r.exit_code == 2 and "--datum" in r.output, r.output
    assert not (tmp_path / "d").exists()
