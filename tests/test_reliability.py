"""Nothing lost, nothing stale, nothing run from the output folder: the build's resume cache,
writes that replace, and the lock on an output folder."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO
from offroad_data.atomic import locked
from offroad_data.dataset import build as build_mod
from offroad_data.dataset.build import CACHE, build_dataset, sha256_of
from offroad_data.dataset.buildconfig import BuildConfig, load_build_config
from offroad_data.dataset.shards import read_info
from offroad_data.errors import OffroadDataError

SAMPLE = REPO / "sample_data" / "sample.bag"


def _shards(folder):
    return [s["sha256"] for s in read_info(folder)["shards"]]


@pytest.fixture(scope="module")
def spaced(tmp_path_factory):
    """The sample bag built with windows 10 m apart, uninterrupted."""
    out = tmp_path_factory.mktemp("rel") / "spaced"
    build_dataset([SAMPLE], out, load_build_config(None, spacing=10.0))
    return out


def _interrupt_after_cache(monkeypatch):
    """A build that stops after the bag's scenes reached the cache, before the dataset."""
    def stop(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(build_mod, "write_built", stop)


def test_a_resumed_build_with_another_config_does_not_reuse_the_old_scenes(
        spaced, tmp_path, monkeypatch):
    """Interrupted with the default spacing, rerun with --spacing 10: the dataset is the
    clean spacing-10 one, not the first run's windows under the second run's info.json."""
    out = tmp_path / "d"
    with monkeypatch.context() as m:
        _interrupt_after_cache(m)
        with pytest.raises(KeyboardInterrupt):
            build_dataset([SAMPLE], out, BuildConfig())
    assert list((out / CACHE).glob("*.json")), "the first run left no cache entry"
    build_dataset([SAMPLE], out, load_build_config(None, spacing=10.0))
    assert _shards(out) == _shards(spaced)
    assert not (out / CACHE).exists()


def test_a_pickle_in_the_cache_is_never_loaded(spaced, tmp_path):
    """A file planted in the output folder's cache, named as the old cache named the bag's
    entry, is not unpickled (it would write a marker file when loaded)."""
    out, marker = tmp_path / "d", tmp_path / "ran"
    (out / CACHE).mkdir(parents=True)

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    import pickle

    (out / CACHE / f"{sha256_of(SAMPLE)}.pkl").write_bytes(pickle.dumps(Payload()))
    build_dataset([SAMPLE], out, load_build_config(None, spacing=10.0))
    assert not marker.exists()
    assert _shards(out) == _shards(spaced)


@pytest.mark.parametrize("damage", ["truncate", "garble_json", "other_key"])
def test_a_damaged_cache_entry_is_built_again(spaced, tmp_path, monkeypatch, damage):
    out = tmp_path / "d"
    cfg = load_build_config(None, spacing=10.0)
    with monkeypatch.context() as m:
        _interrupt_after_cache(m)
        with pytest.raises(KeyboardInterrupt):
            build_dataset([SAMPLE], out, cfg)
    (meta,) = (out / CACHE).glob("*.json")
    rows = meta.with_name(f"{meta.stem}-00000.parquet")  # its first shard
    if damage == "truncate":
        rows.write_bytes(rows.read_bytes()[: rows.stat().st_size // 2])
    elif damage == "garble_json":
        meta.write_text("{not json")
    else:
        doc = json.loads(meta.read_text())
        meta.write_text(json.dumps({**doc, "key": "0" * 64}))
    build_dataset([SAMPLE], out, cfg)
    assert _shards(out) == _shards(spaced)


def test_a_failed_overwrite_leaves_the_old_dataset(spaced, tmp_path, monkeypatch):
    import shutil

    from offroad_data.dataset import buildcache as cache_mod

    out = tmp_path / "d"
    shutil.copytree(spaced, out)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    calls = []
    real = cache_mod.rows_table

    def fail_second(*args, **kwargs):  # the first shard is written, then the write fails
        calls.append(1)
        if len(calls) > 1:
            raise OSError("disk full")
        return real(*args, **kwargs)

    monkeypatch.setattr(cache_mod, "rows_table", fail_second)
    cfg = load_build_config(None, spacing=5.0)
    cfg = BuildConfig(map=cfg.map, scenes=cfg.scenes, shard_size=1)
    with pytest.raises(OSError, match="disk full"):
        build_dataset([SAMPLE], out, cfg, overwrite=True)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()
             and CACHE not in p.parts}
    assert after == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".d.")]  # no staging left


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "d"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom offroad_data.atomic import locked\n"
         f"with locked({str(out)!r}):\n    print('held', flush=True)\n    time.sleep(60)\n"],
        stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(OffroadDataError, match=rf"being written by process {holder.pid}"):
            build_dataset([SAMPLE], out)
    finally:
        holder.kill()
        holder.wait()
    assert not out.exists()  # the refused build wrote nothing


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path):
    out = tmp_path / "d"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock = tmp_path / ".d.lock"
    lock.write_text(f"{dead.pid}\n")
    time.sleep(0.05)
    with locked(out) as held:
        assert held == lock and lock.read_text().split()[0] != str(dead.pid)
    assert not lock.exists()


# ---- metadata and shards that do not belong: every reader refuses them, naming the file


@pytest.fixture
def small(tmp_path):
    import synth_scenes

    rows = [synth_scenes.scene(k, kind, y0=100.0 * k)
            for k, kind in enumerate([None, "side", "gap", "blocking", "two"])]
    a = synth_scenes.write(tmp_path / "a", rows[:3])
    b = synth_scenes.write(tmp_path / "b", rows[3:])
    return a, b


def _edit_info(folder, change):
    info = json.loads((folder / "info.json").read_text())
    change(info)
    (folder / "info.json").write_text(json.dumps(info))


def _readers(folder):
    """Every command that opens a dataset, as the user runs it: (name, exit code, output)."""
    from click.testing import CliRunner

    from cli.data import main as data_cli
    from cli.irl import main as irl_cli

    out = []
    for name, cli, args in [
            ("validate", data_cli, ["validate", str(folder)]),
            ("inspect", data_cli, ["inspect", str(folder)]),
            ("synth", data_cli, ["synth", str(folder), "--behavior", "avoid", "--out",
                                 str(folder.parent / f"{folder.name}-synth")]),
            ("train", irl_cli, ["train", str(folder), "--out", str(folder.parent / "run"),
                                "--iterations", "1", "--quiet"])]:
        r = CliRunner().invoke(cli, args)
        out.append((name, r.exit_code, r.output, r.exception))
    return out


def _all_refuse(folder, message):
    for name, code, output, exc in _readers(folder):
        assert code == 1, f"{name}: exit {code}: {output} {exc!r}"
        assert message in output and "Traceback" not in output, f"{name}: {output}"


def test_an_edited_lattice_offset_is_refused(small):
    a, _ = small
    _edit_info(a, lambda i: i["lattice"]["offsets"][0][0].__setitem__(0, 2))
    _all_refuse(a, "its tables differ from the kinematic lattice's")


def test_a_renamed_lattice_is_refused(small):
    a, _ = small
    _edit_info(a, lambda i: i["lattice"].__setitem__("name", "my-lattice"))
    _all_refuse(a, "lattice 'my-lattice' is not one of this toolkit's")


def test_wrong_shard_row_counts_are_refused(small):
    a, _ = small
    _edit_info(a, lambda i: i["shards"][0].__setitem__("rows", 7))
    _all_refuse(a, "its shards list 7 rows, its counts 3 scenes")


def test_a_dataset_without_shards_is_refused(small):
    a, _ = small
    _edit_info(a, lambda i: i.__setitem__("shards", []))
    _all_refuse(a, "it lists no shards")


def test_a_shard_of_another_dataset_is_refused(small):
    a, b = small
    (a / "data" / "shard-00000.parquet").write_bytes((b / "data" / "shard-00000.parquet")
                                                     .read_bytes())
    _all_refuse(a, "shard-00000.parquet: sha256 differs from info.json")


def test_a_truncated_shard_is_refused(small):
    a, _ = small
    shard = a / "data" / "shard-00000.parquet"
    shard.write_bytes(shard.read_bytes()[:1000])
    _all_refuse(a, "shard-00000.parquet: sha256 differs from info.json")


def test_channel_statistics_that_do_not_match_the_channels_are_refused(small):
    """The network normalises channel k by stats entry k: reordered, renamed or garbled
    statistics would silently mis-scale every input."""
    a, _ = small
    stats_path = a / "stats.json"
    good = stats_path.read_text()
    stats = json.loads(good)
    names = list(stats["channels"])
    stats["channels"] = {n: stats["channels"][n] for n in reversed(names)}
    stats_path.write_text(json.dumps(stats))
    _all_refuse(a, f"stats.json: its channels {names[::-1]} are not info.json's")
    stats_path.write_text(good[: len(good) // 2])
    _all_refuse(a, "stats.json: unreadable channel statistics")


def test_repeated_label_names_are_refused(small):
    a, _ = small
    _edit_info(a, lambda i: i["labels"].__setitem__(1, i["labels"][0]))
    _all_refuse(a, "labels must be distinct, non-empty names")


def test_a_lattice_with_a_next_orientation_out_of_range_is_refused(small):
    a, _ = small
    _edit_info(a, lambda i: i["lattice"]["next_orientation"][0].__setitem__(0, 9))
    _all_refuse(a, "next_orientation values must be in [0, 8)")


def test_a_failed_train_overwrite_leaves_the_old_run(tmp_path, monkeypatch):
    """train --overwrite trains beside the old run: one that fails leaves it byte for byte."""
    from irl_scenes import write_block_dataset

    from offroad_irl import train as train_mod
    from offroad_irl.train import train
    from offroad_irl.trainconfig import TrainConfig

    data = write_block_dataset(tmp_path / "b", n_train=5, n_test=0, seed=4)
    cfg = TrainConfig(batch_size=5, n_iter=60, n_steps=60, hidden=8, samples=2,
                      eval_every=1000, checkpoint_every=1000, iterations=2)
    run = tmp_path / "run"
    train([data], run, cfg, progress=False)
    before = {p.name: p.read_bytes() for p in run.iterdir()}

    def fail(*args, **kwargs):
        raise train_mod.OffroadIrlError("the new run failed")

    monkeypatch.setattr(train_mod, "train_step", fail)
    with pytest.raises(train_mod.OffroadIrlError, match="the new run failed"):
        train([data], run, cfg, overwrite=True, progress=False)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".run")] == []
    monkeypatch.undo()
    train([data], run, replace_cfg(cfg, seed=1), overwrite=True, progress=False)
    assert (run / "checkpoint.pt").read_bytes() != before["checkpoint.pt"]  # replaced now


def test_a_checkpoint_edited_after_it_was_saved_is_refused(tmp_path):
    """torch.load checks no checksum: one changed weight, or one changed config value, in a
    checkpoint written back with torch.save loads unless the checkpoint checks its digest."""
    import torch
    from irl_scenes import write_block_dataset

    from offroad_irl.checkpoints import load_checkpoint
    from offroad_irl.errors import OffroadIrlError
    from offroad_irl.train import train
    from offroad_irl.trainconfig import TrainConfig

    data = write_block_dataset(tmp_path / "b", n_train=3, n_test=0, seed=4)
    run = tmp_path / "run"
    train([data], run, TrainConfig(batch_size=3, n_iter=60, n_steps=60, hidden=8, samples=2,
                                   eval_every=1000, iterations=1), progress=False)
    load_checkpoint(run)  # as saved: accepted
    for edit in (lambda s: s["model"][next(iter(s["model"]))].view(-1)[0].add_(1e-3),
                 lambda s: s["config"].__setitem__("lr", 0.5),
                 lambda s: s.pop("sha256")):
        state = torch.load(run / "checkpoint.pt", weights_only=True)
        edit(state)
        torch.save(state, tmp_path / "edited.pt")
        with pytest.raises(OffroadIrlError, match="edited.pt: damaged checkpoint"):
            load_checkpoint(tmp_path / "edited.pt")


def replace_cfg(cfg, **kw):
    from dataclasses import replace

    return replace(cfg, **kw)


@pytest.mark.parametrize("jobs", [1, 2])
def test_an_error_inside_one_bag_of_several_names_that_bag(tmp_path, monkeypatch, jobs):
    import shutil

    second = tmp_path / "second.bag"
    shutil.copy(SAMPLE, second)  # a second bag of its own name (its digest is faked below)
    shutil.copytree(SAMPLE.with_suffix(".truth"), second.with_suffix(".truth"))
    real = build_mod.build_map

    def fail_on_second(bags, *args, **kwargs):
        if Path(bags[0]).name == "second.bag":
            raise OffroadDataError("the mapping failed")
        return real(bags, *args, **kwargs)

    monkeypatch.setattr(build_mod, "build_map", fail_on_second)
    monkeypatch.setattr(build_mod, "sha256_of", lambda p: hashlib.sha256(str(p).encode())
                        .hexdigest())
    with pytest.raises(OffroadDataError, match=rf"{second}: the mapping failed"):
        build_dataset([second, SAMPLE], tmp_path / "d", jobs=jobs)
