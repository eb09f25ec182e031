"""Damaged inputs: every command that reads a bag or a dataset, on copies damaged in fixed
ways (truncated at 10 places, 4 KB zeroed at 10 places, random bytes flipped, metadata
deleted), exits 0 or 1 with an error naming the file, never with a traceback, and changes
no byte of its input nor of an earlier output it was asked to replace (``--overwrite``).

Every damage of every bag (the 16 MB sample bag, small ROS2 sqlite3 and mcap bags) goes
through ``inspect``; six of each (two truncations, two zeroed blocks, flipped bytes, and the
deleted metadata of a ROS2 bag) also through ``map`` and ``build``, which read every message
(all of them would take minutes). The small dataset goes through every command that reads a
dataset on every damage.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.data import main as data_cli
from cli.irl import main as irl_cli
from conftest import REPO

SAMPLE = REPO / "sample_data" / "sample.bag"
FRACTIONS = np.linspace(0.03, 0.97, 10)


def _digests(root: Path) -> dict[str, str]:
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return {str(p.relative_to(root.parent)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in files}


def _damages(data: bytes, *, metadata: bool):
    """(name, damaged bytes or None for 'delete the metadata') of one file."""
    n = len(data)
    for f in FRACTIONS:
        yield f"truncate-{f:.2f}", data[: int(f * n)]
    for f in FRACTIONS:
        at = int(f * max(n - 4096, 0))
        yield f"zero-{f:.2f}", data[:at] + bytes(min(4096, n - at)) + data[at + 4096:]
    for seed in range(3):
        rng = np.random.default_rng(seed)
        b = bytearray(data)
        for at in rng.integers(0, n, 32):
            b[at] ^= int(rng.integers(1, 256))
        yield f"flip-{seed}", bytes(b)
    if metadata:
        yield "no-metadata", None


def _damaged_bag(src: Path, tmp: Path, name: str, data: bytes | None) -> Path:
    """A copy of the bag with its main file (ROS1: the bag; ROS2: its storage file) replaced
    by ``data``, or its metadata.yaml deleted (``data`` None)."""
    out = tmp / name / src.name
    out.parent.mkdir(parents=True)
    if src.is_file():
        out.write_bytes(data)
        return out
    shutil.copytree(src, out)
    if data is None:
        (out / "metadata.yaml").unlink()
    else:
        (storage,) = [p for p in out.iterdir() if p.suffix in (".db3", ".mcap")]
        storage.write_bytes(data)
    return out


def _check(result, where: str, names: str) -> None:
    assert result.exit_code in (0, 1), f"{where}: exit {result.exit_code}\n{result.output}"
    crashed = result.exception is not None and not isinstance(result.exception, SystemExit)
    assert not crashed, f"{where}: {type(result.exception).__name__}: {result.exception}"
    assert "Traceback" not in result.output, where
    if result.exit_code == 1:
        assert "ERROR:" in result.output and names in result.output, \
            f"{where}: the error does not name {names}: {result.output}"


@pytest.fixture(scope="module")
def ros2_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("ros2")
    bags = {}
    for storage in ("sqlite3", "mcap"):
        out = root / storage
        r = CliRunner().invoke(data_cli, ["simulate", "--out", str(out), "--format", "ros2",
                                          "--storage", storage, "--duration", "3",
                                          "--scan-rate", "2", "--seed", "8", "--quiet"])
        assert r.exit_code == 0, r.output
        bags[storage] = out
    return bags


@pytest.fixture(scope="module")
def earlier(tmp_path_factory, ros2_bags):
    """Good outputs of map and build that a failed --overwrite must leave as they are."""
    import synth_scenes

    root = tmp_path_factory.mktemp("earlier")
    r = CliRunner().invoke(data_cli, ["map", "--bag", str(ros2_bags["sqlite3"]), "--out",
                                      str(root / "map"), "--no-register", "--quiet"])
    assert r.exit_code == 0, r.output
    synth_scenes.write(root / "ds", [synth_scenes.scene(k, "side") for k in range(3)])
    return root


FULL = {"truncate-0.24", "truncate-0.76", "zero-0.13", "zero-0.66", "flip-0", "no-metadata"}


def _bag_commands(bag: Path, earlier: Path, full: bool):
    yield "inspect", ["inspect", str(bag)]
    if full:
        yield "map", ["map", "--bag", str(bag), "--out", str(earlier / "map"), "--no-register",
                      "--overwrite", "--quiet"]
        yield "build", ["build", "--bag", str(bag), "--out", str(earlier / "ds"),
                        "--no-register", "--overwrite", "--quiet"]


def _run_bag(src: Path, tmp_path: Path, earlier: Path, full_for) -> int:
    main_file = src if src.is_file() else next(p for p in src.iterdir()
                                               if p.suffix in (".db3", ".mcap"))
    data = main_file.read_bytes()
    runs = 0
    for name, damaged in _damages(data, metadata=src.is_dir()):
        bag = _damaged_bag(src, tmp_path, name, damaged)
        before, kept = _digests(bag), _digests(earlier)
        for cmd, args in _bag_commands(bag, earlier, full_for(name)):
            r = CliRunner().invoke(data_cli, args)
            _check(r, f"{cmd} on {src.name} {name}", str(bag))
            runs += 1
            assert _digests(bag) == before, f"{cmd} changed its input ({name})"
            if r.exit_code == 1:
                # Nothing earlier is lost or changed; a build that failed after mapping a bag
                # may leave that bag's scenes in the resume cache (.build-cache), as designed.
                after = _digests(earlier)
                new = {k: v for k, v in after.items() if k not in kept}
                assert {k: after.get(k) for k in kept} == kept, \
                    f"{cmd} lost an earlier output ({name})"
                assert all("/.build-cache/" in k for k in new), f"{cmd} left {sorted(new)}"
            else:  # a damage it read through (a counted skip or a harmless byte): restore
                kept = _digests(earlier)
        shutil.rmtree(bag.parent)
    return runs


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_damaged_ros2_bags(ros2_bags, earlier, tmp_path, storage):
    assert _run_bag(ros2_bags[storage], tmp_path, earlier, lambda name: name in FULL) == 24 + 12


def test_damaged_sample_bag(earlier, tmp_path):
    assert _run_bag(SAMPLE, tmp_path, earlier, lambda name: name in FULL) == 23 + 10


def test_random_bytes_are_not_a_bag(tmp_path, earlier):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    for cmd, args in _bag_commands(junk, earlier, True):
        r = CliRunner().invoke(data_cli, args)
        _check(r, cmd, str(junk))
        assert r.exit_code == 1
        assert f"{junk}: not a ROS bag" in r.output and "UnicodeDecodeError" not in r.output


def test_ros2_errors_give_no_ros1_hint(ros2_bags, tmp_path):
    bag = _damaged_bag(ros2_bags["mcap"], tmp_path, "cut", ros2_bags["mcap"].joinpath(
        next(p.name for p in ros2_bags["mcap"].iterdir() if p.suffix == ".mcap")).read_bytes()[:300])
    r = CliRunner().invoke(data_cli, ["inspect", str(bag)])
    assert r.exit_code == 1 and "rosbag reindex" not in r.output


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    import synth_scenes

    root = tmp_path_factory.mktemp("ds")
    rows = [synth_scenes.scene(k, kind, y0=100.0 * k)
            for k, kind in enumerate([None, "side", "gap", "blocking", "two"] * 2)]
    rows = [replace(r, scene_id=f"{r.scene_id}-{k}", split="test" if k >= 8 else "train")
            for k, r in enumerate(rows)]
    return synth_scenes.write(root / "d", rows)


@pytest.fixture(scope="module")
def small_run(small_dataset, tmp_path_factory):
    """A run trained for one step on the small dataset: what eval and plan read."""
    out = tmp_path_factory.mktemp("run") / "r"
    r = CliRunner().invoke(irl_cli, ["train", str(small_dataset), "--out", str(out),
                                     "--iterations", "1", "--quiet"])
    assert r.exit_code == 0, r.output
    return out


def test_damaged_datasets(small_dataset, small_run, tmp_path):
    shard = small_dataset / "data" / "shard-00000.parquet"
    data = shard.read_bytes()
    cases = [(n, "shard", d) for n, d in _damages(data, metadata=False)]
    cases += [("no-info", "info.json", None), ("no-stats", "stats.json", None),
              ("garbled-info", "info.json", b"{\"format\": 3"),
              ("garbled-stats", "stats.json", b"{\"channels\": {\"height\": "),
              ("binary-info", "info.json", bytes(range(256)))]
    runs = 0
    for name, which, damaged in cases:
        ds = tmp_path / name / "d"
        shutil.copytree(small_dataset, ds)
        target = ds / "data" / shard.name if which == "shard" else ds / which
        if damaged is None:
            target.unlink()
        else:
            target.write_bytes(damaged)
        before = _digests(ds)
        for cmd, cli, args in [
                ("validate", data_cli, ["validate", str(ds)]),
                ("inspect", data_cli, ["inspect", str(ds)]),
                ("synth", data_cli, ["synth", str(ds), "--behavior", "avoid", "--out",
                                     str(tmp_path / name / "s")]),
                ("split", data_cli, ["split", str(ds), "--out", str(tmp_path / name / "e")]),
                ("train", irl_cli, ["train", str(ds), "--out", str(tmp_path / name / "r"),
                                    "--iterations", "1", "--quiet"]),
                ("eval", irl_cli, ["eval", str(small_run), str(ds), "--samples", "2"]),
                ("plan", irl_cli, ["plan", str(small_run), str(ds), "--samples", "2",
                                   "--out", str(tmp_path / name / "p.png")])]:
            r = CliRunner().invoke(cli, args)
            _check(r, f"{cmd} on {name}", str(ds))
            assert r.exit_code == 1, f"{cmd} read a damaged dataset ({name}): {r.output}"
            assert _digests(ds) == before, f"{cmd} changed its input ({name})"
            runs += 1
    assert runs == len(cases) * 7


def test_damaged_runs(small_dataset, small_run, tmp_path):
    """A run whose checkpoint or config is damaged: eval, plan and export say which file."""
    ckpt = small_run / "checkpoint.pt"
    data = ckpt.read_bytes()
    cases = [(n, ckpt.name, d) for n, d in _damages(data, metadata=False)]
    cases += [("no-checkpoint", ckpt.name, None), ("no-config", "config.json", None),
              ("garbled-config", "config.json", b"{\"lr\": ")]
    runs = 0
    for name, which, damaged in cases:
        run = tmp_path / name / "r"
        shutil.copytree(small_run, run)
        for extra in run.glob("best.pt"):  # the checkpoint under test is the one read
            extra.unlink()
        target = run / which
        if damaged is None:
            target.unlink()
        else:
            target.write_bytes(damaged)
        before = _digests(run)
        for cmd, args in [
                ("eval", ["eval", str(run), str(small_dataset), "--samples", "2"]),
                ("plan", ["plan", str(run), str(small_dataset), "--samples", "2",
                          "--out", str(tmp_path / name / "p.png")]),
                ("export", ["export", str(run), "--out", str(tmp_path / name / "x")])]:
            r = CliRunner().invoke(irl_cli, args)
            _check(r, f"{cmd} on {name}", str(run))
            if which == ckpt.name:  # a damaged checkpoint never loads (its sha256)
                assert r.exit_code == 1, f"{cmd} read a damaged checkpoint ({name}): {r.output}"
            assert _digests(run) == before, f"{cmd} changed its input ({name})"
            runs += 1
    assert runs == len(cases) * 3
