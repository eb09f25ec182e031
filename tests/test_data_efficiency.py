"""experiments/data_efficiency.py end to end on a tiny dataset: every run trained on its
number of scenes and evaluated on the same test scenes, the table and the figure written,
and a second call resumes (nothing trained again)."""

from __future__ import annotations

import json
import subprocess
import sys

import torch
from irl_scenes import write_block_dataset

from conftest import REPO
from offroad_data.dataset.shards import read_rows

CONFIG = """
[study]
flat_seeds = [1]
negative_seeds = [2]
seeds = [0, 1]
jobs = 1
[train]
iterations = 2
batch_size = 2
n_iter = 40
n_steps = 40
hidden = 8
samples = 4
eval_every = 1000
checkpoint_every = 1000
# the turning arm's radius: 4 cells, what the 32-cell test scenes' paths allow
turn_radius_m = 1.0
[eval]
samples = 3
"""


def test_the_runner_trains_each_size_and_resumes(tmp_path):
    data = write_block_dataset(tmp_path / "blocks", n_train=8, n_test=3, seed=2)
    (tmp_path / "c.toml").write_text(CONFIG)
    cmd = [sys.executable, str(REPO / "experiments" / "data_efficiency.py"), "--config",
           str(tmp_path / "c.toml"), "--out", str(tmp_path / "de"), "--condition",
           f"blocks={data}", "--sizes", "4", "0"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    assert "8 runs to train and evaluate, 0 done" in first.stdout
    got = json.loads((tmp_path / "de" / "data_efficiency.json").read_text())
    assert got["training_scenes_of_all"] == {"blocks": 8}
    for n in ("4", "0"):
        e = got["table"]["blocks"][n]
        for m in ("kinematic", "wulfmeier"):
            assert len(e[m]["by_seed"]) == 2 and e[m]["min"] <= e[m]["mean"] <= e[m]["max"]
        r = e["ratios"]["kinematic"]
        assert r["ratio"] == e["kinematic"]["mean"] / e["wulfmeier"]["mean"]
        assert r["by_seed_min"] <= r["by_seed_max"]
    for key in ("blocks-kinematic-n4-s0", "blocks-wulfmeier-n0-s1"):
        kept = json.loads((tmp_path / "de" / "eval" / f"{key}.json").read_text())
        assert kept["scenes"] == 3 and kept["train_scenes"] == int(key.split("-n")[1][0])
    assert (tmp_path / "de" / "data_efficiency.png").stat().st_size > 1000
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "0 runs to train and evaluate, 8 done" in again.stdout
    summary = subprocess.run(cmd + ["--arms", "turning", "--summarise"], capture_output=True,
                             text=True, timeout=600)
    # (the 4 Wulfmeier runs are done; turning's are not trained, only counted out)
    assert summary.returncode == 0 and "0 runs to train and evaluate, 4 done" in summary.stdout
    assert not (tmp_path / "de" / "runs" / "blocks-turning-n4-s0").exists()
    # an arm not run yet leaves the rows of the arms run as they are
    partial = subprocess.run(cmd + ["--arms", "kinematic", "turning", "--summarise"],
                             capture_output=True, text=True, timeout=600)
    assert partial.returncode == 0, partial.stderr
    got = json.loads((tmp_path / "de" / "data_efficiency.json").read_text())
    assert {n: set(e["ratios"]) for n, e in got["table"]["blocks"].items()} == \
        {"4": {"kinematic"}, "0": {"kinematic"}}
    # the table, with the known-cost ratio of a truth_planner file ([eval] samples = 3: its
    # sampled_x3 figures, the arm's lattice over the grid's)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"E9 true kinematic": {"sampled_x3": 3.0, "sampled_x30": 9.0},
                                 "E9 true grid": {"sampled_x3": 2.0, "sampled_x30": 1.0}}))
    table = subprocess.run(cmd + ["--summarise", "--known", f"blocks={truth}:E9"],
                           capture_output=True, text=True, timeout=600)
    assert table.returncode == 0, table.stderr
    got = json.loads((tmp_path / "de" / "data_efficiency.json").read_text())
    assert got["known_cost_ratio"] == {"blocks": {"kinematic": 1.5}}
    assert got["provenance"]["config_sha256"] and "torch" in got["provenance"]["versions"]
    md = (tmp_path / "de" / "data_efficiency.md").read_text().splitlines()
    e = got["table"]["blocks"]["0"]
    assert len(md) == 2 + 2 and md[-1].startswith("| blocks | all (8) | kinematic | ")
    assert md[-1].endswith(f"| {e['kinematic']['mean'] / e['wulfmeier']['mean']:.2f} "
                           f"({e['ratios']['kinematic']['by_seed_min']:.2f}-"
                           f"{e['ratios']['kinematic']['by_seed_max']:.2f}) | "
                           f"{'no' if e['ratios']['kinematic']['spreads_overlap'] else 'yes'}"
                           " | 1.50 |")
    lacking = subprocess.run(cmd + ["--summarise", "--arms", "turning", "--known",
                                    f"blocks={truth}:E9"],
                             capture_output=True, text=True, timeout=600)
    assert lacking.returncode != 0 and "'E9 true turning'" in lacking.stderr
    too_many = subprocess.run(cmd[:-2] + ["9"], capture_output=True, text=True, timeout=600)
    assert too_many.returncode != 0 and "9 training scenes asked" in too_many.stderr
    # another view of the same scenes (here the same dataset, as the one drive of SHARDS):
    # written with each scene in its split, and trained on as a condition of its own
    # (and the turning-radius lattice as an arm: trained on its own lattice)
    view = cmd[:6] + ["--view", f"v={data}:{tmp_path}", "--sizes", "4", "--arms", "turning"]
    third = subprocess.run(view, capture_output=True, text=True, timeout=600)
    assert third.returncode == 0, third.stderr
    assert "4 runs to train and evaluate, 0 done" in third.stdout
    got = json.loads((tmp_path / "de" / "data_efficiency.json").read_text())
    assert got["arms"] == ["turning", "wulfmeier"] and set(got["table"]["v"]["4"]["ratios"]) \
        == {"turning"}
    ck = torch.load(tmp_path / "de" / "runs" / "v-turning-n4-s0" / "checkpoint.pt",
                    weights_only=True)
    assert ck["config"]["lattice"] == "turning"
    rows = read_rows(tmp_path / "de" / "views" / "v")
    assert [(r.scene_id, r.split) for r in rows] == [(r.scene_id, r.split)
                                                     for r in read_rows(data)]
