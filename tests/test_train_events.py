"""Training writes TensorBoard event files beside metrics.jsonl: read back with TensorBoard's
own reader, every figure of every metrics line is a scalar at its step, a resumed run holds
each step once (the killed run's steps after its checkpoint purged), and an overwrite leaves
no event of the old run."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from irl_scenes import write_block_dataset

pytest.importorskip("tensorboard")  # the set-up installs it (the tensorboard extra)

from tensorboard.backend.event_processing.event_accumulator import (  # noqa: E402
    EventAccumulator,
)

from offroad_irl import train as train_mod  # noqa: E402
from offroad_irl.events import tag  # noqa: E402
from offroad_irl.train import train  # noqa: E402
from offroad_irl.trainconfig import TrainConfig  # noqa: E402

CFG = TrainConfig(batch_size=2, n_iter=60, n_steps=60, hidden=8, samples=2, eval_every=2,
                  checkpoint_every=2, iterations=5, val_scenes=2)


def _scalars(run) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})  # 0: keep every event
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def _metrics(run) -> list[dict]:
    return [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]


def _expected(run) -> dict[str, list[tuple[int, float]]]:
    want: dict[str, list[tuple[int, float]]] = {}
    for rec in _metrics(run):
        for key, value in rec.items():
            if key != "step" and isinstance(value, (int, float)):
                want.setdefault(tag(key), []).append((rec["step"], float(value)))
    return want


def _same(got, want):
    assert sorted(got) == sorted(want)
    for t in want:
        assert [s for s, _ in got[t]] == [s for s, _ in want[t]], t
        # TensorBoard keeps a scalar as float32: a relative error of at most 2**-24
        assert got[t] == [pytest.approx((s, v), rel=2**-23, abs=1e-30) for s, v in want[t]], t


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_block_dataset(tmp_path_factory.mktemp("b") / "d", n_train=4, n_test=0,
                               n_val=2, seed=4)


def test_every_metric_is_a_scalar_at_its_step(data, tmp_path):
    run = tmp_path / "run"
    train([data], run, CFG, progress=False)
    got = _scalars(run)
    assert {"train/loss", "train/lr", "val/hd_cells"} <= set(got)
    assert [s for s, _ in got["train/loss"]] == [1, 2, 3, 4, 5]
    assert [s for s, _ in got["val/hd_cells"]] == [2, 4, 5]
    _same(got, _expected(run))


def test_a_resumed_run_holds_each_step_once(data, tmp_path, monkeypatch):
    run = tmp_path / "run"
    real = train_mod.train_step
    calls = []

    def dies_at_step_4(*args, **kwargs):  # steps 1-3 recorded, the checkpoint at step 2
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(train_mod, "train_step", dies_at_step_4)
    with pytest.raises(KeyboardInterrupt):
        train([data], run, CFG, progress=False)
    assert [s for s, _ in _scalars(run)["train/loss"]] == [1, 2, 3]
    monkeypatch.undo()
    train([data], run, CFG, resume=True, progress=False)
    got = _scalars(run)
    assert [s for s, _ in got["train/loss"]] == [1, 2, 3, 4, 5]
    _same(got, _expected(run))  # step 3 as the resumed run made it, as in metrics.jsonl


def test_an_overwrite_keeps_no_event_of_the_old_run(data, tmp_path):
    run = tmp_path / "run"
    train([data], run, replace(CFG, iterations=2), progress=False)
    train([data], run, replace(CFG, iterations=3, seed=1), overwrite=True, progress=False)
    got = _scalars(run)
    assert [s for s, _ in got["train/loss"]] == [1, 2, 3]
    _same(got, _expected(run))
