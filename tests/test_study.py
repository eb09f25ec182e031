"""The study's config: the quick profile merges over the full one; bad keys are refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from offroad_irl.errors import OffroadIrlError
from offroad_irl.study import load_study

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "experiments" / "paper.toml"


def test_paper_config_and_its_quick_profile():
    full = load_study(PAPER, quick=False)
    quick = load_study(PAPER, quick=True)
    assert len(full["study"].flat_seeds) + len(full["study"].negative_seeds) >= 8
    assert full["study"].models == ["kinematic", "wulfmeier"]
    assert quick["train"].iterations < full["train"].iterations
    assert quick["study"].duration < full["study"].duration
    assert quick["train"].lr == full["train"].lr  # merged, not replaced
    assert quick["synth"] == full["synth"]


def test_bad_study_configs_are_refused(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[studdy]\nduration = 3\n")
    with pytest.raises(OffroadIrlError, match="unknown section"):
        load_study(bad, quick=False)
    bad.write_text("[study]\nduraton = 3\n")
    with pytest.raises(OffroadIrlError, match=r"bad.toml \[study\]: unknown key\(s\) duraton"):
        load_study(bad, quick=False)
    with pytest.raises(OffroadIrlError, match="missing.toml does not exist"):
        load_study(tmp_path / "missing.toml", quick=False)


def _fake_study(root: Path, doc: dict) -> None:
    """A study's --out as far as --data-from reads it: study.json, drives' info, split.json."""
    import json

    from offroad_irl.study import _drives, study_dict

    root.mkdir()
    (root / "study.json").write_text(json.dumps({"doc": study_dict(doc)}))
    for name, _, _ in _drives(doc["study"]):
        (root / "shards" / name).mkdir(parents=True)
        (root / "shards" / name / "info.json").write_text("{}")
    (root / "experiments").mkdir()
    (root / "experiments" / "split.json").write_text("{}")


def test_the_oracle_ablation_runs_on_the_main_study_data(tmp_path):
    """experiments/oracle.toml makes the same drives, split and synth as paper.toml (so
    --data-from reuses them) and differs in its training only by the label channels; data
    of other drives, or an unfinished study, are refused."""
    from dataclasses import replace

    from offroad_irl.study import _data_of

    oracle = load_study(REPO / "experiments" / "oracle.toml", quick=False)
    paper = load_study(PAPER, quick=False)
    assert oracle["train"].label_channels != paper["train"].label_channels
    assert replace(oracle["train"], label_channels=paper["train"].label_channels) == paper["train"]
    _fake_study(tmp_path / "main", paper)
    datasets, exp = _data_of(oracle, tmp_path / "main")
    drives = len(paper["study"].flat_seeds) + len(paper["study"].negative_seeds)
    assert len(datasets) == drives and exp == tmp_path / "main" / "experiments"
    other = dict(paper, study=replace(paper["study"], duration=60.0))
    _fake_study(tmp_path / "other", other)
    with pytest.raises(OffroadIrlError, match=r"\[study\] duration \(60.0\) differs"):
        _data_of(oracle, tmp_path / "other")
    (tmp_path / "main" / "experiments" / "E2").mkdir()  # split, but no online view yet
    with pytest.raises(OffroadIrlError, match="E2-online.*run that study first"):
        _data_of(oracle, tmp_path / "main")
    (tmp_path / "main" / "experiments" / "E2-online").mkdir()
    (tmp_path / "main" / "experiments" / "E2-online" / "info.json").write_text("{}")
    _data_of(oracle, tmp_path / "main")
    (tmp_path / "main" / "experiments" / "split.json").unlink()
    with pytest.raises(OffroadIrlError, match="run that study first"):
        _data_of(oracle, tmp_path / "main")
    with pytest.raises(OffroadIrlError, match="no study.json"):
        _data_of(oracle, tmp_path)


def test_the_turning_lattice_study_differs_from_the_paper_study_in_its_lattice_only():
    """... and in the move reward: the turning lattice's swept cells already pay for a move's
    length, so it keeps the reward per step."""
    from dataclasses import replace

    turning = load_study(REPO / "experiments" / "turning.toml", quick=False)
    paper = load_study(PAPER, quick=False)
    assert turning["train"].lattice == "turning" and turning["train"].move_reward == "state"
    assert replace(turning["train"], lattice="dataset",
                   move_reward=paper["train"].move_reward) == paper["train"]
    assert turning["study"].seeds == paper["study"].seeds
    for key in ("simulate", "split", "synth"):
        assert turning[key] == paper[key]


def test_the_per_step_study_differs_from_the_paper_study_in_its_move_reward_only():
    from dataclasses import replace

    per_step = load_study(REPO / "experiments" / "per-step.toml", quick=False)
    paper = load_study(PAPER, quick=False)
    assert per_step["train"].move_reward == "state" and paper["train"].move_reward == "length"
    assert replace(per_step["train"], move_reward="length") == paper["train"]
    assert per_step["study"].models == paper["study"].models
    for key in ("simulate", "split", "synth"):
        assert per_step[key] == paper[key]


def test_a_study_resumes_across_keys_added_with_their_defaults():
    """study.json of a toolkit that lacked some keys matches the config loaded now when
    those keys hold their defaults, and only then; any other change still refuses."""
    import copy

    from offroad_irl.study import same_study, study_dict

    now = study_dict(load_study(PAPER, quick=False))
    old = copy.deepcopy(now)
    for key in ("lattice", "turn_radius_m"):
        del old["train"][key]
    assert same_study(old, now) and same_study(now, now)
    no_labels = copy.deepcopy(now)
    del no_labels["train"]["label_channels"]  # its default ([]) is not paper.toml's value
    assert not same_study(no_labels, now)
    turning = copy.deepcopy(now)
    turning["train"]["lattice"] = "turning"
    assert not same_study(old, turning)  # an added key away from its default
    changed = copy.deepcopy(old)
    changed["train"]["lr"] = 1e-3
    assert not same_study(changed, now)
    assert not same_study(now, old)  # a key the loaded config no longer has
    faster = copy.deepcopy(now)
    faster["study"]["jobs"] = 7  # how many at a time: not what is measured
    assert same_study(now, faster) and same_study(old, faster)
    elsewhere = copy.deepcopy(now)
    elsewhere["study"]["device"] = "cpu"  # where it runs: not what is measured either
    assert same_study(now, elsewhere)
    before_device = copy.deepcopy(now)
    del before_device["study"]["device"]  # a study made before the key: "auto"
    assert same_study(before_device, now)


def test_the_study_device_is_checked_before_any_drive(tmp_path):
    import torch

    from offroad_irl.study import StudyConfig

    assert StudyConfig().device == "auto"
    cfg = tmp_path / "s.toml"
    cfg.write_text('[study]\ndevice = "gpu"\n')
    with pytest.raises(OffroadIrlError, match="device must be one of auto, cpu, cuda"):
        load_study(cfg, quick=False)
    if not torch.cuda.is_available():
        cfg.write_text('[study]\ndevice = "cuda"\n')
        with pytest.raises(OffroadIrlError, match="no CUDA device is available"):
            load_study(cfg, quick=False)


def test_a_study_killed_while_evaluating_goes_on_from_the_next_measurement(tmp_path,
                                                                          monkeypatch):
    """Each measurement of stage_eval is kept as it is made: after a kill (eval.json not
    written) nothing is measured twice; a retrained checkpoint is measured again."""
    import os
    from dataclasses import replace

    from offroad_irl import evaluate as ev_mod
    from offroad_irl.study import EXPERIMENTS, ONLINE_TEST, run_key, stage_eval

    doc = load_study(PAPER, quick=True)
    doc["study"] = replace(doc["study"], jobs=1)  # in this process, where the fakes are
    calls = []

    def fake_eval(ck, data, **kw):
        calls.append(("eval", str(ck), str(data[0])))
        return {"summary": {"hd_cells": 1.0}, "scenes": []}

    def fake_costs(ck, data, **kw):
        calls.append(("costs", str(ck), str(data[0])))
        return {"scenes": 0}

    monkeypatch.setattr(ev_mod, "evaluate", fake_eval)
    monkeypatch.setattr(ev_mod, "obstacle_costs", fake_costs)
    exp = tmp_path / "experiments"
    for name in (*EXPERIMENTS, ONLINE_TEST):
        (exp / name).mkdir(parents=True)
        (exp / name / "info.json").write_text("{}")
    runs = {}
    for name in EXPERIMENTS:
        for model in doc["study"].models:
            key = run_key(name, model, 0)
            runs[key] = tmp_path / "runs" / key
            runs[key].mkdir(parents=True)
            (runs[key] / "best.pt").write_bytes(b"x")
    first = stage_eval(doc, exp, runs, tmp_path)
    n = len(calls)
    # own runs; shared eval (E2's is its own test's) + costs; online for E2 and E4
    assert n == 8 + (3 + 4) + 2 * 2
    assert first["by_seed"]["0"]["shared"]["E2-kinematic"]["summary"] == {"hd_cells": 1.0}
    (tmp_path / "eval.json").unlink()  # killed before the end
    again = stage_eval(doc, exp, runs, tmp_path)
    assert len(calls) == n and again == first
    (tmp_path / "eval.json").unlink()
    best = runs[run_key("E1", "kinematic", 0)] / "best.pt"
    os.utime(best, ns=(best.stat().st_mtime_ns + 10**9,) * 2)  # retrained
    stage_eval(doc, exp, runs, tmp_path)
    assert len(calls) == n + 3  # its own split, and the shared scenes' eval and costs
    (tmp_path / "eval.json").unlink()
    info = exp / "E3" / "info.json"
    os.utime(info, ns=(info.stat().st_mtime_ns + 10**9,) * 2)  # E3 rewritten
    stage_eval(doc, exp, runs, tmp_path)
    assert len(calls) == n + 3 + 2  # E3's two runs on their own split


def test_measurements_made_in_worker_processes_are_collected_not_made_again(tmp_path,
                                                                             monkeypatch):
    """With jobs > 1, stage_eval first lists the measurements not kept yet and has workers
    make them (``_measure_kept``, here called in this process); the pass that collects then
    finds every one kept and measures nothing, and gives what the serial pass gives."""
    from dataclasses import replace

    from offroad_irl import study as st

    doc = load_study(PAPER, quick=True)
    made = []

    def fake_measure(kind, ck, data, samples, device):
        made.append((kind, str(ck), str(data)))
        return {"summary": {"hd_cells": float(len(str(data)))}, "kind": kind}

    monkeypatch.setattr(st, "_measure", fake_measure)
    monkeypatch.setattr(st, "_threads", lambda jobs: None)

    class InProcess:  # the pool, run here so that the fake measure applies
        def __init__(self, jobs):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def submit(self, fn, *args):
            from concurrent.futures import Future

            f = Future()
            f.set_result(fn(*args))
            return f

    monkeypatch.setattr(st, "_pool", InProcess)
    exp = tmp_path / "experiments"
    for name in (*st.EXPERIMENTS, st.ONLINE_TEST):
        (exp / name).mkdir(parents=True)
        (exp / name / "info.json").write_text("{}")
    runs = {}
    for name in st.EXPERIMENTS:
        for model in doc["study"].models:
            key = st.run_key(name, model, 0)
            runs[key] = tmp_path / "runs" / key
            runs[key].mkdir(parents=True)
            (runs[key] / "best.pt").write_bytes(b"x")
    results = {}
    for jobs in (2, 1):
        (tmp_path / str(jobs)).mkdir()
        made.clear()
        results[jobs] = st.stage_eval(dict(doc, study=replace(doc["study"], jobs=jobs)), exp,
                                      runs, tmp_path / str(jobs))
        assert len(made) == 19 and len(set(made)) == 19  # each measurement once
    assert results[2] == results[1]
    assert len(list((tmp_path / "2" / "eval").glob("*.json"))) == 19  # all kept


def test_data_from_a_study_made_before_newer_synth_keys(tmp_path):
    """--data-from accepts a study whose [synth] lacks keys added since (block_rule,
    pass_margin_m) when this config holds them at their defaults, and refuses it when it
    does not."""
    import json
    from dataclasses import replace

    from offroad_irl.study import _data_of

    paper = load_study(PAPER, quick=False)
    oracle = load_study(REPO / "experiments" / "oracle.toml", quick=False)
    detour = {k: dict(v, synth=replace(v["synth"], block_rule="detour", pass_margin_m=0.3))
              for k, v in (("paper", paper), ("oracle", oracle))}
    _fake_study(tmp_path / "main", detour["paper"])
    stamp = tmp_path / "main" / "study.json"
    doc = json.loads(stamp.read_text())
    for key in ("block_rule", "pass_margin_m"):
        doc["doc"]["synth"].pop(key)
    stamp.write_text(json.dumps(doc))
    _data_of(detour["oracle"], tmp_path / "main")
    road = dict(oracle, synth=replace(oracle["synth"], block_rule="road"))
    with pytest.raises(OffroadIrlError, match=r"its \[synth\] differs"):
        _data_of(road, tmp_path / "main")


def test_stage_wall_times_add_up_across_calls_and_keep_the_kernel_timing(tmp_path):
    """timing.json: a resumed study adds each stage's time of this call to what was there,
    total_wall_s is their sum, and the kernel figures beside them survive."""
    import json

    from offroad_irl.report import record_stage

    (tmp_path / "timing.json").write_text(json.dumps({"kinematic_rl_s": 0.1}))
    record_stage(tmp_path, "drives", 100.0)
    record_stage(tmp_path, "train", 30.0)
    doc = record_stage(tmp_path, "drives", 5.5)  # resumed: the stage ran on
    assert doc == json.loads((tmp_path / "timing.json").read_text())
    assert doc["stages_wall_s"] == {"drives": 105.5, "train": 30.0}
    assert doc["total_wall_s"] == 135.5 and doc["kinematic_rl_s"] == 0.1


def test_results_record_what_they_come_from(tmp_path):
    """results.json's provenance: the config's sha256, the checkout's commit, the versions."""
    import hashlib

    from offroad_irl.study import study_provenance

    cfg = tmp_path / "c.toml"
    cfg.write_text("[study]\nseeds = [0]\n")
    prov = study_provenance(cfg)
    assert prov["config_sha256"] == hashlib.sha256(cfg.read_bytes()).hexdigest()
    assert prov["versions"]["numpy"] and prov["versions"]["torch"]
    assert prov["versions"]["offroad-irl"]
    if (REPO / ".git").exists():
        assert len(prov["git_commit"]) == 40 and isinstance(prov["git_dirty"], bool)
