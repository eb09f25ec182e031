"""offroad-data build in every executor (one process, a process pool, Ray tasks): the same
dataset byte for byte, each bag written as its own shards as it finishes, errors that name
the bag, an older dataset kept, a dead Ray worker retried; and an output at a pyarrow.fs
URI (file://, and s3:// on a local S3 server), built and resumed to the same bytes."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.data import main
from conftest import REPO
from offroad_data.dataset import build as build_mod
from offroad_data.dataset import rows as rows_mod
from offroad_data.dataset import shards as shards_mod
from offroad_data.dataset.build import CACHE, build_dataset
from offroad_data.dataset.buildconfig import load_build_config
from offroad_data.dataset.shards import read_info, read_scenes
from offroad_data.dataset.tensors import tensor_numpy
from offroad_data.sim.config import SimConfig
from offroad_data.sim.simulate import simulate

SAMPLE = REPO / "sample_data" / "sample.bag"
# Small windows close together, so that short drives give several scenes and several shards.
CONFIG = """[build]
shard_size = 2
[build.scenes.windows]
size = 40
spacing = 3.0
min_length = 3.0
"""


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The sample bag (8 scenes: 4 shards) and an 8 s drive (1 scene), and the config."""
    folder = tmp_path_factory.mktemp("raybags")
    cfg = SimConfig.from_dict({"seed": 1, "duration": 8.0, "scan_rate": 1.0})
    bag = simulate(cfg, folder / "short.bag", progress=False).bag
    config = folder / "build.toml"
    config.write_text(CONFIG)
    return [SAMPLE, bag], config


def _args(bags, config, out, *more):
    return ["build", *sum((["--bag", str(b)] for b in bags), []), "--out", str(out),
            "--config", str(config), "--quiet", *more]


def _files(folder):
    """Every file of a dataset folder and its bytes, by relative path."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def serial(inputs, tmp_path_factory):
    """The dataset built with --jobs 1, recording every call of the bag writer; nothing may
    read scenes back into memory while it builds."""
    bags, config = inputs
    out = tmp_path_factory.mktemp("serial") / "ds"
    calls = []
    real = build_mod.write_entry

    def spy(cache, key, rows, **kwargs):
        calls.append({"sources": {r.source for r in rows}, "rows": len(rows)})
        return real(cache, key, rows, **kwargs)

    def never(*args, **kwargs):
        raise AssertionError("the build read scenes back")

    with pytest.MonkeyPatch.context() as m:
        m.setattr(build_mod, "write_entry", spy)
        m.setattr(rows_mod, "rows_of_table", never)
        m.setattr(shards_mod, "rows_of_table", never)
        r = CliRunner().invoke(main, _args(bags, config, out, "--jobs", "1"))
    assert r.exit_code == 0, r.output
    return out, calls


@pytest.fixture(scope="module")
def ray_session():
    """A local Ray of 2 CPUs for this module's builds (they use it rather than start one)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             logging_level=logging.WARNING, object_store_memory=256 * 2**20)
    yield ray
    ray.shutdown()


def test_each_bag_is_written_on_its_own_as_it_finishes(serial, inputs):
    out, calls = serial
    bags, _ = inputs
    # one writer call a bag, holding that bag's scenes only
    assert [c["sources"] for c in calls] == [{b.name} for b in bags]
    info = read_info(out)
    assert sum(c["rows"] for c in calls) == info["counts"]["scenes"] == 9
    # shard-<source>-<part>, in order; no shard holds two bags' scenes
    assert [s["file"] for s in info["shards"]] == [
        "data/shard-00000-00000.parquet", "data/shard-00000-00001.parquet",
        "data/shard-00000-00002.parquet", "data/shard-00000-00003.parquet",
        "data/shard-00001-00000.parquet"]
    names = [Path(src["bag"]).name for src in info["provenance"]["sources"]]
    by_shard = [names[int(s["file"].split("-")[1])] for s in info["shards"]
                for _ in range(s["rows"])]
    assert by_shard == read_scenes(out).column("source").to_pylist()
    assert not (out / CACHE).exists()


def test_merged_statistics_match_those_of_all_scenes_at_once(serial):
    out, _ = serial
    feats = tensor_numpy(read_scenes(out), "features").astype(np.float64)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["split"] == "train" and stats["scenes"] == len(feats)
    # float64 sums of the float32 values (exact in float64), per bag then merged: rounding
    # within log2(n) eps64 of mean|x|, which is at most 16 |mean| here: < 1e-13 relative
    for i, (name, s) in enumerate(stats["channels"].items()):
        assert s["mean"] == pytest.approx(feats[:, i].mean(), rel=1e-12, abs=1e-15), name
        assert s["std"] == pytest.approx(feats[:, i].std(), rel=1e-12, abs=1e-15), name


def test_process_pool_builds_the_same_bytes(serial, inputs, tmp_path):
    bags, config = inputs
    out = tmp_path / "pool"
    r = CliRunner().invoke(main, _args(bags, config, out, "--jobs", "2"))
    assert r.exit_code == 0, r.output
    assert _files(out) == _files(serial[0])


def test_ray_builds_the_same_bytes_and_skips_a_finished_bag(serial, inputs, ray_session,
                                                           tmp_path, monkeypatch):
    """On a local Ray of 2 workers: shards, info.json and stats.json byte for byte those of
    --jobs 1. The first bag's entry is in the cache already (as a killed build leaves it):
    it is linked into the dataset as it is, not built again."""
    bags, config = inputs
    first = tmp_path / "first"  # a build stopped after its bags reached the cache
    with monkeypatch.context() as m:
        m.setattr(build_mod, "write_built", lambda *a, **k: (_ for _ in ()).throw(
            KeyboardInterrupt()))
        with pytest.raises(KeyboardInterrupt):
            build_dataset(bags[:1], first, load_build_config(config))
    out = tmp_path / "ray"
    shutil.copytree(first / CACHE, out / CACHE)
    (entry,) = (out / CACHE).glob("*.json")
    kept = {p.name: p.stat().st_ino for p in (out / CACHE).glob(f"{entry.stem}-*.parquet")}
    assert len(kept) == 4
    r = CliRunner().invoke(main, _args(bags, config, out, "--executor", "ray"))
    assert r.exit_code == 0, r.output
    assert _files(out) == _files(serial[0])
    linked = {f"{entry.stem}-{p.stem[-5:]}.parquet": p.stat().st_ino
              for p in (out / "data").glob("shard-00000-*.parquet")}
    assert linked == kept  # the very files of the entry: the bag was not built again


def test_a_failing_bag_is_named_and_the_older_dataset_kept(serial, inputs, ray_session,
                                                          tmp_path):
    bags, config = inputs
    junk = tmp_path / "junk.bag"
    junk.write_bytes(np.random.default_rng(0).bytes(20_000))
    shutil.copytree(bags[1].with_suffix(".truth"), junk.with_suffix(".truth"))
    out = tmp_path / "ds"
    shutil.copytree(serial[0], out)
    before = _files(out)
    r = CliRunner().invoke(main, _args([bags[1], junk], config, out, "--executor", "ray",
                                       "--overwrite"))
    assert r.exit_code == 1 and f"ERROR: {junk}: not a ROS bag" in r.output, r.output
    assert "Traceback" not in r.output and "RayTaskError" not in r.output, r.output
    after = {k: v for k, v in _files(out).items() if not k.startswith(CACHE)}
    assert after == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds.")]  # no staging left


def _ray_task_pids(name):
    """Processes running the Ray task ``name`` that descend from this process."""
    def parent(pid):
        with open(f"/proc/{pid}/stat") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[1])

    found = []
    for p in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{p}/cmdline", "rb") as fh:
                if not fh.read().startswith(f"ray::{name}".encode()):
                    continue
            q = int(p)
            while q > 1 and q != os.getpid():
                q = parent(q)
        except OSError:
            continue
        if q == os.getpid():
            found.append(int(p))
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_ray_worker_that_dies_is_retried(serial, inputs, ray_session, tmp_path):
    bags, config = inputs
    out, errors = tmp_path / "killed", []

    def run():
        try:
            build_dataset(bags, out, load_build_config(config), executor="ray")
        except BaseException as err:  # reported below
            errors.append(err)

    thread = threading.Thread(target=run)
    thread.start()
    killed, deadline = None, time.time() + 120
    while killed is None and thread.is_alive() and time.time() < deadline:
        pids = _ray_task_pids("build_bag")
        if pids:
            killed = pids[0]
            os.kill(killed, signal.SIGKILL)  # a worker this test's Ray started
        time.sleep(0.05)
    thread.join(300)
    assert killed is not None, "no build_bag task was seen running"
    assert not errors, errors
    assert _files(out) == _files(serial[0])


def test_without_ray_the_error_says_how_to_install_it(inputs, tmp_path, monkeypatch):
    bags, config = inputs
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray: ImportError
    out = tmp_path / "ds"
    r = CliRunner().invoke(main, _args(bags, config, out, "--executor", "ray"))
    assert r.exit_code == 1 and 'pip install -e ".[ray]"' in r.output, r.output
    assert not out.exists()


@pytest.mark.parametrize(("more", "message"), [
    (["--ray-address", "auto"], "--ray-address needs --executor ray"),
    (["--executor", "ray", "--ray-address", "auto", "--jobs", "2"], "leave --jobs out"),
])
def test_options_that_do_not_go_together_are_refused(inputs, tmp_path, more, message):
    bags, config = inputs
    r = CliRunner().invoke(main, _args(bags, config, tmp_path / "ds", *more))
    assert r.exit_code == 1 and message in r.output, r.output


def test_a_uri_output_on_ray_builds_the_same_bytes(serial, inputs, ray_session, tmp_path,
                                                   monkeypatch):
    """--out file://...: pyarrow.fs's LocalFileSystem, through the same calls as an object
    store (streams, copies, listings, no rename). The workers write the cache at the URI;
    the dataset is byte for byte that of --jobs 1 and the cache is gone after."""
    bags, config = inputs
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "bucket" / "scenes"
    r = CliRunner().invoke(main, _args(bags, config, f"file://{out}", "--executor", "ray"))
    assert r.exit_code == 0, r.output
    assert _files(out) == _files(serial[0])
    assert not (out / CACHE).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bucket"]  # no 'file:' folder


def test_a_uri_output_resumes_and_keeps_an_older_dataset(inputs, tmp_path, monkeypatch):
    """At a URI: a build stopped before the dataset is written resumes from the cache there
    (the bag is not built again); a dataset there is refused without --overwrite, and kept
    when a bag of the new build fails."""
    bags, config = inputs
    short = bags[1:]
    local = tmp_path / "local"
    assert CliRunner().invoke(main, _args(short, config, local)).exit_code == 0
    out = tmp_path / "store" / "ds"
    uri = f"file://{out}"
    with monkeypatch.context() as m:
        m.setattr(build_mod, "write_built", lambda *a, **k: (_ for _ in ()).throw(
            KeyboardInterrupt()))
        with pytest.raises(KeyboardInterrupt):
            build_dataset(short, uri, load_build_config(config))
    assert not (out / "info.json").exists() and len(list((out / CACHE).glob("*.json"))) == 1
    with monkeypatch.context() as m:
        m.setattr(build_mod, "build_map", lambda *a, **k: pytest.fail("built again"))
        r = CliRunner().invoke(main, _args(short, config, uri))
    assert r.exit_code == 0, r.output
    assert _files(out) == _files(local)
    r = CliRunner().invoke(main, _args(short, config, uri))
    assert r.exit_code == 1 and f"{uri} already holds a dataset" in r.output, r.output
    junk = tmp_path / "junk.bag"
    junk.write_bytes(np.random.default_rng(0).bytes(20_000))
    shutil.copytree(short[0].with_suffix(".truth"), junk.with_suffix(".truth"))
    r = CliRunner().invoke(main, _args([*short, junk], config, uri, "--overwrite"))
    assert r.exit_code == 1 and f"ERROR: {junk}: not a ROS bag" in r.output, r.output
    assert {k: v for k, v in _files(out).items() if not k.startswith(CACHE)} == _files(local)


@pytest.fixture()
def s3(monkeypatch):
    """A bucket on a local S3 server (moto), and the URI options that reach it."""
    server = pytest.importorskip("moto.server")
    for k in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
        monkeypatch.setenv(k, "testing")  # moto takes any; never a real account's
    srv = server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    srv.start()
    host, port = srv.get_host_and_port()
    options = f"endpoint_override={host}:{port}&scheme=http&region=us-east-1"
    import pyarrow.fs as pafs

    pafs.FileSystem.from_uri(f"s3://fleet?{options}&allow_bucket_creation=true")[0] \
        .create_dir("fleet")
    yield options
    srv.stop()


def _objects(uri):
    """Every object below a URI and its bytes, by relative path."""
    import pyarrow.fs as pafs

    fs, root = pafs.FileSystem.from_uri(uri)
    got = {}
    for f in fs.get_file_info(pafs.FileSelector(root, recursive=True)):
        if f.type == pafs.FileType.File:
            with fs.open_input_stream(f.path) as fh:
                got[f.path[len(root) + 1:]] = fh.read()
    return got


def test_an_s3_output_builds_the_same_bytes(serial, inputs, s3, tmp_path):
    """Into a bucket of a local S3 server, by two processes: an object store (no folders, no
    rename, multipart uploads). The objects are byte for byte the files of --jobs 1, and
    the cache is gone after."""
    bags, config = inputs
    uri = f"s3://fleet/datasets/scenes?{s3}"
    r = CliRunner().invoke(main, _args(bags, config, uri, "--jobs", "2"))
    assert r.exit_code == 0, r.output
    assert _objects(uri) == _files(serial[0])
    r = CliRunner().invoke(main, _args(bags, config, uri))
    assert r.exit_code == 1 and "already holds a dataset" in r.output, r.output
    import pyarrow.fs as pafs  # the README's way down: copy it, then read it as a folder

    pafs.copy_files(uri, str(tmp_path / "scenes"))
    r = CliRunner().invoke(main, ["validate", str(tmp_path / "scenes")])
    assert r.exit_code == 0, r.output


def test_an_s3_output_on_ray_with_credentials_in_the_uri(serial, inputs, s3, ray_session,
                                                        monkeypatch):
    """Ray's workers (started before this test set any environment) open the store with the
    credentials the URI carries; messages never show them."""
    for k in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
        monkeypatch.delenv(k)
    bags, config = inputs
    uri = f"s3://testing:testing@fleet/datasets/ray?{s3}"
    r = CliRunner().invoke(main, _args(bags, config, uri, "--executor", "ray"))
    assert r.exit_code == 0, r.output
    assert _objects(uri) == _files(serial[0])
    r = CliRunner().invoke(main, _args(bags, config, uri, "--executor", "ray"))
    assert r.exit_code == 1, r.output
    assert "ERROR: s3://fleet/datasets/ray already holds a dataset" in r.output, r.output
    assert "testing" not in r.output, r.output


def test_an_unreachable_store_is_named_without_its_options(inputs, monkeypatch):
    """A store that does not answer stops the build with the toolkit's error, naming the
    URI but not its options (which may hold credentials)."""
    pytest.importorskip("moto.server")  # (the S3 client, as the test above uses it)
    bags, config = inputs
    for k in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
        monkeypatch.setenv(k, "testing")
    uri = "s3://fleet/scenes?endpoint_override=127.0.0.1:9&scheme=http&region=us-east-1"
    r = CliRunner().invoke(main, _args(bags, config, uri))
    assert r.exit_code == 1 and "ERROR: s3://fleet/scenes/info.json: " in r.output, r.output
    assert "endpoint_override" not in r.output and "Traceback" not in r.output, r.output


@pytest.mark.parametrize("out, message", [
    ("nosuchfs://bucket/scenes", "pyarrow.fs cannot open it"),
    ("s3:/bucket/scenes", "neither a folder path nor a URI"),
])
def test_an_output_that_is_no_folder_nor_uri_is_refused(inputs, tmp_path, monkeypatch, out,
                                                        message):
    bags, config = inputs
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(main, _args(bags, config, out))
    assert r.exit_code == 1 and f"--out {out}: {message}" in r.output, r.output
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("command", [
    ["irl", "train", "s3://fleet/scenes", "--out", "RUN"],
    ["irl", "eval", "s3://fleet/runs/e1", "s3://fleet/scenes"],
    ["data", "inspect", "s3://fleet/scenes"],
    ["data", "validate", "s3://fleet/scenes"],
    ["data", "synth", "s3://fleet/scenes", "--behavior", "cross-all", "--out", "RUN"],
])
def test_readers_given_a_uri_say_to_copy_it_down(tmp_path, command):
    from cli.irl import main as irl

    cli = {"irl": irl, "data": main}[command[0]]
    args = [str(tmp_path / "run") if a == "RUN" else a for a in command[1:]]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 1 and "a URI; datasets and runs are read from folders" in r.output, \
        r.output
