"""offroad-data simulate and inspect from the command line: determinism and bad input."""

from __future__ import annotations

import filecmp
import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from rosbags.highlevel import AnyReader

from cli.data import main
from conftest import REPO, Drive
from offroad_data.ingest.bags import stamp_ns
from offroad_data.ingest.pointcloud import cloud_to_array
from offroad_data.ingest.rostypes import typestore
from offroad_data.sim.config import SimConfig

TINY = ["--duration", "0.6", "--scan-rate", "5", "--quiet"]


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_seed_gives_identical_bags_and_truth(tmp_path):
    for name in ("a", "b"):
        r = _run("simulate", "--out", str(tmp_path / f"{name}.bag"), "--seed", "5", *TINY)
        assert r.exit_code == 0, r.output
    assert _sha(tmp_path / "a.bag") == _sha(tmp_path / "b.bag")
    cmp = filecmp.dircmp(tmp_path / "a.truth", tmp_path / "b.truth")
    assert cmp.left_only == cmp.right_only == [] and cmp.diff_files == []
    r = _run("simulate", "--out", str(tmp_path / "c.bag"), "--seed", "6", *TINY)
    assert r.exit_code == 0
    assert _sha(tmp_path / "a.bag") != _sha(tmp_path / "c.bag")


def test_same_seed_gives_identical_ros2_bags(tmp_path):
    drives = []
    for name in ("a", "b"):
        r = _run("simulate", "--out", str(tmp_path / name), "--seed", "5", "--format", "ros2",
                 *TINY)
        assert r.exit_code == 0, r.output
        cfg = SimConfig(seed=5, format="ros2", compression="zstd")
        drives.append(Drive(bag=tmp_path / name, truth=tmp_path / f"{name}.truth", config=cfg))
    a, b = (d.clouds() for d in drives)
    assert len(a) == len(b) == 3
    for (sa, pa), (sb, pb) in zip(a, b, strict=True):
        assert sa == sb and np.array_equal(pa, pb)
    assert (tmp_path / "a" / "metadata.yaml").exists()


def test_inspect_reports_the_bag(tmp_path):
    out = tmp_path / "x.bag"
    assert _run("simulate", "--out", str(out), *TINY).exit_code == 0
    r = _run("inspect", str(out), "--json")
    info = json.loads(r.output)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/imu/data"]["count"] == 61
    assert topics["/velodyne_points"]["points"]["rings"] == 64
    assert info["truth"]["scenario"] == "mixed"
    png = tmp_path / "x.png"
    r = _run("inspect", str(out), "--png", str(png))
    assert r.exit_code == 0 and png.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scan-rate", "0"], "scan rate must be in (0, 10]"),
        (["--scan-rate", "20"], "scan rate must be in (0, 10]"),
        (["--duration", "-1"], "duration must be in (0, 3600]"),
        (["--duration", "0.05"], "shorter than one sweep"),
        (["--format", "ros3"], "Invalid value for '--format'"),
        (["--scenario", "swamp"], "Invalid value for '--scenario'"),
        (["--seed", "-2"], "Invalid value for '--seed'"),
        (["--format", "ros2", "--compression", "bz2"], "does not fit format ros2"),
    ],
)
def test_bad_options_get_a_clear_error(tmp_path, args, message):
    r = CliRunner().invoke(main, ["simulate", "--out", str(tmp_path / "x.bag"), *args])
    assert r.exit_code != 0
    assert message in r.output
    assert not (tmp_path / "x.bag").exists()
    assert list(tmp_path.iterdir()) == []


def test_bad_config_file_names_the_file_and_key(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[lidar]\nmax_rnge = 100\n")
    r = CliRunner().invoke(main, ["simulate", "--out", str(tmp_path / "x.bag"), "--config",
                                  str(cfg)])
    assert r.exit_code == 1
    assert "bad.toml [lidar]: unknown key(s) max_rnge" in r.output
    cfg.write_text("[lidar]\nmax_range = 'far'\n")
    r = CliRunner().invoke(main, ["simulate", "--out", str(tmp_path / "x.bag"), "--config",
                                  str(cfg)])
    assert "max_range must be a number" in r.output
    cfg.write_text("seed = \n")
    r = CliRunner().invoke(main, ["simulate", "--out", str(tmp_path / "x.bag"), "--config",
                                  str(cfg)])
    assert "is not valid TOML" in r.output


def test_existing_output_is_kept_unless_overwrite(tmp_path):
    out = tmp_path / "x.bag"
    assert _run("simulate", "--out", str(out), *TINY).exit_code == 0
    before = _sha(out)
    r = CliRunner().invoke(main, ["simulate", "--out", str(out), "--seed", "9", *TINY])
    assert r.exit_code == 1 and "already exists; pass --overwrite" in r.output
    assert _sha(out) == before
    r = _run("simulate", "--out", str(out), "--seed", "9", "--overwrite", *TINY)
    assert r.exit_code == 0 and _sha(out) != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.bag", "x.truth"]


def test_missing_output_folder_is_an_error(tmp_path):
    r = CliRunner().invoke(main, ["simulate", "--out", str(tmp_path / "no" / "x.bag"), *TINY])
    assert r.exit_code == 1 and "does not exist" in r.output


def test_inspect_of_a_missing_bag_is_an_error(tmp_path):
    r = CliRunner().invoke(main, ["inspect", str(tmp_path / "none.bag")])
    assert r.exit_code == 1 and "does not exist" in r.output


SAMPLE = REPO / "sample_data"


def _bag_content(bag: Path) -> dict[str, list]:
    """Every message of a ROS1 bag by topic: (bag time, message), clouds decoded."""
    out: dict[str, list] = {}
    with AnyReader([bag], default_typestore=typestore("ros1")) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == "sensor_msgs/msg/PointCloud2":
                msg = (stamp_ns(msg), msg.header.frame_id, cloud_to_array(msg))
            out.setdefault(conn.topic, []).append((t, msg))
    return out


def _same(a, b) -> bool:
    """Messages equal field by field (arrays element by element)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if hasattr(a, "__dataclass_fields__"):
        return type(a).__name__ == type(b).__name__ and all(_same(getattr(a, f), getattr(b, f))
                                          for f in a.__dataclass_fields__)
    return a == b


def _assert_sweeps_close(a: np.ndarray, b: np.ndarray, where: str) -> None:
    """The same sweep up to the simulator's 2 mm range step on a few points: ray casting's
    floating-point results differ across CPUs (on another x86_64 CPU, 6 to 16 of about
    120,000 points a sweep moved by one step)."""
    assert a.dtype == b.dtype and a.shape == b.shape, where
    assert np.array_equal(a["ring"], b["ring"]) and np.array_equal(a["time"], b["time"]), where
    xyz_a = np.stack([a[k] for k in "xyz"], 1).astype(np.float64)
    xyz_b = np.stack([b[k] for k in "xyz"], 1).astype(np.float64)
    moved = np.linalg.norm(xyz_a - xyz_b, axis=1)
    assert (moved > 1e-5).mean() <= 1e-3, f"{where}: {(moved > 1e-5).sum()} points moved"
    assert moved.max() <= 0.002 + 1e-4, f"{where}: a point moved {moved.max():.4f} m"
    assert (a["intensity"] != b["intensity"]).mean() <= 1e-3, where


def _assert_truth_close(new: Path, old: Path) -> None:
    """The same truth files with the same content (float columns to 1e-9 relative)."""
    assert sorted(p.name for p in new.iterdir()) == sorted(p.name for p in old.iterdir())
    for p in sorted(old.iterdir()):
        q = new / p.name
        if p.suffix == ".parquet":
            pd.testing.assert_frame_equal(pd.read_parquet(q), pd.read_parquet(p), rtol=1e-9)
        elif p.suffix == ".npz":
            with np.load(q) as zq, np.load(p) as zp:
                assert sorted(zq.files) == sorted(zp.files)
                for k in zp.files:
                    np.testing.assert_allclose(zq[k], zp[k], rtol=1e-6, atol=1e-6, err_msg=k)
        elif p.suffix == ".json":
            assert json.loads(q.read_text()).keys() == json.loads(p.read_text()).keys()
        else:  # poses.tum: text of rounded numbers
            a, b = (np.loadtxt(f) for f in (q, p))
            np.testing.assert_allclose(a, b, rtol=0, atol=2e-6)


def test_sample_bag_regenerates_with_the_same_content(tmp_path):
    """The committed sample is what the documented command makes: every message the same,
    LiDAR points to the simulator's 2 mm range step (the bytes depend on the CPU)."""
    r = _run("simulate", "--config", str(SAMPLE / "sample.toml"), "--out",
             str(tmp_path / "sample.bag"), "--quiet")
    assert r.exit_code == 0, r.output
    hint = ("the sample no longer regenerates (a numpy or open3d upgrade?); refresh it with: "
            "offroad-data simulate --config sample_data/sample.toml --out "
            "sample_data/sample.bag --overwrite")
    new, old = _bag_content(tmp_path / "sample.bag"), _bag_content(SAMPLE / "sample.bag")
    assert new.keys() == old.keys(), hint
    for topic in old:
        assert [t for t, _ in new[topic]] == [t for t, _ in old[topic]], f"{topic}: {hint}"
        for k, ((_, m), (_, n)) in enumerate(zip(new[topic], old[topic], strict=True)):
            where = f"{topic} message {k}: {hint}"
            if isinstance(m, tuple):
                assert m[:2] == n[:2], where
                _assert_sweeps_close(m[2], n[2], where)
            else:  # GNSS, IMU, tf: computed without ray casting, the same to the bit
                assert _same(m, n), where
    _assert_truth_close(tmp_path / "sample.truth", SAMPLE / "sample.truth")


def test_sample_holds_a_flat_stretch_and_pits_within_22_mb():
    # 22 MB: the sweeps of the calibrated beams (per-laser offsets, decoder-timed points)
    # compress less than the earlier centre-ray ones did (21.6 MB now, 18.6 MB before)
    total = sum(p.stat().st_size for p in SAMPLE.rglob("*") if p.is_file())
    assert total <= 22_000_000
    info = json.loads((SAMPLE / "sample.truth" / "truth.json").read_text())
    assert info["summary"]["distance_m"] >= 50
    import pandas as pd

    poses = pd.read_parquet(SAMPLE / "sample.truth" / "poses.parquet")
    pits = pd.read_parquet(SAMPLE / "sample.truth" / "pits.parquet")
    s_end = poses["s"].iloc[-1]
    on_drive = pits[(pits["s"] > 0) & (pits["s"] < s_end)]
    assert len(on_drive) >= 2
    assert on_drive["s"].min() > 15  # the drive starts with a flat stretch


def test_ros2_mcap_storage_holds_the_same_messages_and_latches_tf_static(tmp_path):
    drives = {}
    for storage in ("sqlite3", "mcap"):
        out = tmp_path / storage
        r = _run("simulate", "--out", str(out), "--format", "ros2", "--storage", storage, *TINY)
        assert r.exit_code == 0, r.output
        drives[storage] = Drive(bag=out, truth=tmp_path / f"{storage}.truth",
                                config=SimConfig(format="ros2", compression="zstd"))
    assert (tmp_path / "mcap" / "mcap.mcap").exists()
    a, b = drives["sqlite3"].clouds(), drives["mcap"].clouds()
    assert len(a) == len(b) == 3
    assert all(sa == sb and np.array_equal(pa, pb) for (sa, pa), (sb, pb) in zip(a, b, strict=True))
    meta = (tmp_path / "mcap" / "metadata.yaml").read_text()
    tf_block = meta[meta.index("name: /tf_static"):][:400]
    assert "durability: 1" in tf_block  # TRANSIENT_LOCAL, as tf2's static broadcaster offers
