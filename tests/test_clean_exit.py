"""Commands exit 0 after their work, every time, also on a loaded machine.

A native thread that asks for the GIL while the interpreter shuts down is ended with
pthread_exit, and a C++ thread ended that way aborts the process ("terminate called without
an active exception", exit 134) after the command has printed its result. Parquet's reader
threads did so when they were handed a Python ``bytes`` to parse (the last slice of it
dropped on a reader thread at exit): about one run in ten of a bare read here, beside a CPU
load. The shards are now read from Arrow-allocated memory (``shards.read_arrow_buffer``).
These tests run the readers many times in child processes beside a process that keeps a
core busy, and ask for exit 0 from every run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest
from irl_scenes import write_block_dataset

from conftest import REPO
from offroad_irl.train import train
from offroad_irl.trainconfig import TrainConfig

# With Python bytes handed to the reader, 19 of 200 bare reads of the sample's shard
# aborted here, and 5 of 60 runs of this test's read of its 32 x 32 scenes (about 0.08):
# 60 runs would all pass with probability 0.92 ** 60 = 0.7 %.
READS = 60


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(
        filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


@pytest.fixture
def cpu_load():
    """A child process that keeps one core busy while the test runs."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield
    finally:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    # two shards, so that read_scenes also reads them side by side
    folder = tmp_path_factory.mktemp("exit") / "d"
    write_block_dataset(folder, n_train=3, n_test=2, size=32)
    return folder


def _runs(cmds: list[list[str]]) -> list[subprocess.CompletedProcess]:
    def one(cmd):
        return subprocess.run(cmd, env=_env(), cwd=REPO, capture_output=True, text=True,
                              timeout=300)
    with ThreadPoolExecutor(2) as pool:  # two at a time, beside the load
        return list(pool.map(one, cmds))


def _check(results: list[subprocess.CompletedProcess]) -> None:
    bad = [(r.args[-2:], r.returncode, r.stderr[-300:]) for r in results if r.returncode]
    assert not bad, f"{len(bad)} of {len(results)} runs failed: {bad[:3]}"


def test_parquet_is_never_handed_python_bytes(data, monkeypatch):
    """What the abort needs: a reader over memory Python owns. Every shard read hands Arrow
    a buffer Arrow allocated."""
    import pyarrow as pa

    from offroad_data.dataset import shards

    seen = []
    real = pa.BufferReader

    def spy(obj):
        seen.append(type(obj))
        return real(obj)

    monkeypatch.setattr(shards.pa, "BufferReader", spy)
    assert shards.read_scenes(data).num_rows == 5
    assert seen == [pa.Buffer] * len(shards.read_info(data)["shards"])
    buf = shards.read_arrow_buffer(data / shards.read_info(data)["shards"][0]["file"])
    assert not isinstance(buf, (bytes, bytearray, memoryview)) and isinstance(buf, pa.Buffer)


def test_reading_shards_never_aborts_the_exit(data, cpu_load):
    code = ("import sys; from offroad_data.dataset.shards import read_scenes; "
            "print(read_scenes(sys.argv[1]).num_rows)")
    results = _runs([[sys.executable, "-c", code, str(data)] for _ in range(READS)])
    _check(results)
    assert all(r.stdout.strip() == "5" for r in results)


def test_validate_inspect_and_eval_exit_0_every_time(data, tmp_path, cpu_load):
    run = tmp_path / "run"
    train([data], run, TrainConfig(batch_size=3, n_iter=40, n_steps=40, hidden=8, samples=2,
                                   eval_every=1000, checkpoint_every=1000, iterations=1),
          device="cpu", progress=False)
    data_cmd = [sys.executable, "-m", "cli.data"]
    cmds = ([[*data_cmd, "validate", str(data)]] * 8 + [[*data_cmd, "inspect", str(data)]] * 4
            + [[sys.executable, "-m", "cli.irl", "eval", str(run), str(data), "--split",
                "test", "--samples", "2", "--device", "cpu"]] * 4)
    results = _runs(cmds)
    _check(results)
    assert all("valid: 5 scenes" in r.stdout for r in results[:8])
