"""Paths that are not what they seem: a FIFO, a device or a loop of links where a bag or a
file is read, an existing file where an output folder goes, symbolic links planted in a
build's cache or a dataset. Each ends in a one-line error naming the path, before anything
is opened or written, and leaves nothing behind (no lock, no cache, no output folder)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from irl_scenes import write_block_dataset

from cli.data import main as data_cli
from cli.irl import main as irl_cli
from conftest import REPO
from offroad_data.dataset import build as build_mod
from offroad_data.dataset.build import CACHE, build_dataset
from offroad_data.dataset.buildconfig import load_build_config
from offroad_data.dataset.inspect import validate_dataset
from offroad_data.dataset.shards import DATA, read_info, read_scenes
from offroad_data.errors import OffroadDataError
from offroad_irl.data import load_scenes
from offroad_irl.errors import OffroadIrlError

SAMPLE = REPO / "sample_data" / "sample.bag"


def _left(folder: Path) -> list[str]:
    """Everything in ``folder``, as names relative to it."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _cli(*args: str) -> subprocess.CompletedProcess:
    """offroad-data in a child process: a command that opened a FIFO would wait for ever, so
    the timeout turns that into a failure rather than a hung test run."""
    return subprocess.run([sys.executable, "-m", "cli.data", *args], cwd=REPO, text=True,
                          capture_output=True, timeout=120)


def _one_error_line(res, *parts: str) -> None:
    assert res.returncode == 1, res.stdout + res.stderr
    err = res.stderr.strip() or res.stdout.strip()
    assert err.startswith("ERROR: ") and "\n" not in err, err  # one line, no traceback
    for part in parts:
        assert part in err, err


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "f.bag"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("command", ["build", "map", "inspect"])
def test_a_fifo_as_bag_is_refused_before_it_is_opened(tmp_path, fifo, command):
    out = tmp_path / "o"
    args = {"build": ["build", "--bag", str(fifo), "--out", str(out)],
            "map": ["map", "--bag", str(fifo), "--out", str(out)],
            "inspect": ["inspect", str(fifo)]}[command]
    _one_error_line(_cli(*args), str(fifo), "is a FIFO (named pipe), not a file")
    assert _left(tmp_path) == ["f.bag"]  # no output, no lock, no cache


def test_a_device_and_a_socket_are_refused(tmp_path):
    import socket

    sock = tmp_path / "s.bag"
    server = socket.socket(socket.AF_UNIX)
    server.bind(str(sock))
    try:
        for path, kind in (("/dev/null", "a character device"), (str(sock), "a socket")):
            r = CliRunner().invoke(data_cli, ["build", "--bag", path, "--out",
                                              str(tmp_path / "o")])
            assert r.exit_code == 1 and r.output.startswith("ERROR: "), r.output
            assert f"bag {path} is {kind}, not a file" in r.output, r.output
    finally:
        server.close()
    assert _left(tmp_path) == ["s.bag"]


def test_a_fifo_as_a_kitti_file_a_config_or_a_shard_is_refused(tmp_path):
    fifo = tmp_path / "cfg.toml"
    os.mkfifo(fifo)
    _one_error_line(_cli("build", "--bag", str(SAMPLE), "--out", str(tmp_path / "o"),
                         "--config", str(fifo)), f"config file {fifo} is a FIFO")
    drive = tmp_path / "2011_09_26" / "2011_09_26_drive_0001_sync"
    for sensor in ("velodyne_points", "oxts"):
        (drive / sensor / "data").mkdir(parents=True)
    os.mkfifo(drive / "velodyne_points" / "data" / "0000000000.bin")
    _one_error_line(_cli("map", "--kitti", str(drive), "--out", str(tmp_path / "m")),
                    "0000000000.bin is a FIFO")
    data = write_block_dataset(tmp_path / "d", n_train=2, n_test=0, size=16)
    shard = data / read_info(data)["shards"][0]["file"]
    shard.unlink()
    os.mkfifo(shard)
    _one_error_line(_cli("validate", str(data)), f"shard {shard} is a FIFO")
    assert not (tmp_path / "o").exists() and not (tmp_path / "m").exists()


def test_a_loop_of_links_and_a_dangling_link_as_bag(tmp_path):
    (tmp_path / "a.bag").symlink_to(tmp_path / "b.bag")
    (tmp_path / "b.bag").symlink_to(tmp_path / "a.bag")
    (tmp_path / "gone.bag").symlink_to(tmp_path / "nothing.bag")
    for bag, why in (("a.bag", "is a loop of symbolic links"),
                     ("gone.bag", f"is a symbolic link to {tmp_path / 'nothing.bag'}, which "
                                  "does not exist")):
        r = CliRunner().invoke(data_cli, ["build", "--bag", str(tmp_path / bag), "--out",
                                          str(tmp_path / "o")])
        assert r.exit_code == 1, r.output
        assert f"bag {tmp_path / bag} {why}" in r.output, r.output
    assert _left(tmp_path) == ["a.bag", "b.bag", "gone.bag"]


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    return write_block_dataset(tmp_path_factory.mktemp("paths") / "d", n_train=3, n_test=0,
                               size=16)


@pytest.mark.parametrize("command", ["build", "synth", "train", "split"])
def test_an_existing_file_as_out_is_a_clean_error(tmp_path, block, command):
    afile = tmp_path / "afile.txt"
    afile.write_text("mine\n")
    cli, args = {
        "build": (data_cli, ["build", "--bag", str(SAMPLE)]),
        "synth": (data_cli, ["synth", str(block), "--behavior", "avoid"]),
        "train": (irl_cli, ["train", str(block), "--device", "cpu", "--quiet"]),
        "split": (data_cli, ["split", str(block)]),
    }[command]
    r = CliRunner().invoke(cli, [*args, "--out", str(afile)])
    assert r.exit_code == 1, r.output
    assert r.output.startswith("ERROR: ") and r.output.count("\n") == 1, r.output
    assert f"{afile} is a file, not a folder" in r.output, r.output
    assert afile.read_text() == "mine\n"
    assert _left(tmp_path) == ["afile.txt"]


def test_a_file_above_out_is_a_clean_error(tmp_path, block):
    afile = tmp_path / "afile.txt"
    afile.write_text("mine\n")
    r = CliRunner().invoke(irl_cli, ["train", str(block), "--out", str(afile / "run"),
                                     "--device", "cpu", "--quiet"])
    assert r.exit_code == 1 and f"{afile} is a file, not a folder" in r.output, r.output
    assert _left(tmp_path) == ["afile.txt"]


def test_a_symlink_in_data_is_refused_by_every_reader(tmp_path, block):
    data = tmp_path / "d"
    shutil.copytree(block, data)
    shard = data / read_info(data)["shards"][0]["file"]
    victim = tmp_path / "elsewhere" / "victim.parquet"
    victim.parent.mkdir()
    shard.rename(victim)  # the same bytes, so only the link itself is wrong
    shard.symlink_to(victim)
    for read in (validate_dataset, read_scenes, lambda f: load_scenes([f])):  # load: train's
        with pytest.raises((OffroadDataError, OffroadIrlError),
                           match=f"shard {shard} is a symbolic link"):
            read(data)
    r = CliRunner().invoke(data_cli, ["validate", str(data)])
    assert r.exit_code == 1 and "a dataset holds its own files" in r.output, r.output


def test_a_symlink_planted_in_the_cache_is_not_carried_into_the_dataset(tmp_path, monkeypatch):
    """An interrupted build leaves its cache; a shard there replaced by a link to a file
    elsewhere (with the same bytes) is built again, and the dataset holds its own file."""
    out, cfg = tmp_path / "d", load_build_config(None, spacing=10.0)  # few windows: quick
    with monkeypatch.context() as m:
        def stop(*args, **kwargs):
            raise KeyboardInterrupt
        m.setattr(build_mod, "write_built", stop)
        with pytest.raises(KeyboardInterrupt):
            build_dataset([SAMPLE], out, cfg)
    shard = sorted((out / CACHE).glob("*-00000.parquet"))[0]
    victim = tmp_path / "elsewhere" / "victim.parquet"
    victim.parent.mkdir()
    shutil.copyfile(shard, victim)
    content = victim.read_bytes()
    shard.unlink()
    shard.symlink_to(victim)
    built = []
    real = build_mod.build_bag
    monkeypatch.setattr(build_mod, "build_bag", lambda *a, **k: built.append(1) or real(*a, **k))
    build_dataset([SAMPLE], out, cfg)
    assert built == [1]  # the entry with a link is not taken as finished
    files = sorted((out / DATA).iterdir())
    assert files and not any(p.is_symlink() for p in files)
    assert files[0].read_bytes() == content  # the same scenes, in the dataset's own file
    assert victim.read_bytes() == content and not victim.is_symlink()
    validate_dataset(out)


def test_a_build_that_fails_on_its_only_bag_leaves_nothing(tmp_path):
    from test_map_inputs import _bag

    bag = _bag(tmp_path, gnss_status=-1)  # no fix: mapping fails
    out = tmp_path / "runs" / "o"
    r = CliRunner().invoke(data_cli, ["build", "--bag", str(bag), "--out", str(out), "--quiet"])
    assert r.exit_code == 1 and "0 usable GNSS fix(es)" in r.output, r.output
    assert _left(tmp_path) == ["b.bag", "runs"]  # no o/, no o/.build-cache, no lock


def test_an_overwrite_that_diverges_names_the_run_not_its_staging_folder(tmp_path, block):
    from offroad_irl.errors import DivergedError
    from offroad_irl.train import train
    from offroad_irl.trainconfig import TrainConfig

    cfg = TrainConfig(batch_size=3, n_iter=40, n_steps=40, hidden=8, samples=2,
                      eval_every=1000, checkpoint_every=1000, iterations=1)
    run = tmp_path / "RUN_A"
    train([block], run, cfg, progress=False)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    with pytest.raises(DivergedError) as err:
        train([block], run, TrainConfig(**{**cfg.to_dict(), "lr": 1e30, "iterations": 3}),
              overwrite=True, progress=False)
    assert str(err.value).startswith(f"{run}: training diverged"), err.value
    assert f".{run.name}." not in str(err.value)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # the old run stays
    assert _left(tmp_path) == sorted(["RUN_A", *(f"RUN_A/{n}" for n in before)])
