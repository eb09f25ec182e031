"""MaxEnt training, checkpoints, evaluation and the command line, on scenes of known cost."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner
from irl_scenes import block_scene, true_cost, write_block_dataset

from cli.irl import main as irl_cli
from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.shards import write_dataset
from offroad_data.lattice import Lattice
from offroad_irl.checkpoints import load_checkpoint, save_checkpoint
from offroad_irl.errors import OffroadIrlError
from offroad_irl.evaluate import evaluate
from offroad_irl.train import train
from offroad_irl.trainconfig import TrainConfig

SMALL = dict(batch_size=5, n_iter=90, n_steps=90, hidden=16, samples=10, eval_every=1000,
             checkpoint_every=1000)


@pytest.fixture(scope="module")
def blocks(tmp_path_factory):
    return write_block_dataset(tmp_path_factory.mktemp("irl") / "blocks", n_train=30,
                               n_test=10)


@pytest.fixture(scope="module")
def lanes(tmp_path_factory):
    return write_block_dataset(tmp_path_factory.mktemp("irl") / "lanes", n_train=30,
                               n_test=10, n_val=4, kind="lane")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_block_dataset(tmp_path_factory.mktemp("irl") / "tiny", n_train=6, n_test=2,
                               seed=1)


def test_the_expert_really_follows_the_known_cost(blocks, lanes):
    """The fixtures themselves: demonstrations avoid the pits, keep to the lane, are feasible."""
    from offroad_irl.data import load_scenes

    scenes = load_scenes([blocks])
    pits = scenes.label("negative_obstacle")
    for k in range(len(scenes)):
        path = scenes.paths[k]
        assert scenes.lattice.is_feasible(path)
        assert not pits[k][path[:, 0], path[:, 1]].any()
        assert true_cost(pits[k])[path[:, 0], path[:, 1]].max() == 1.0
    scenes = load_scenes([lanes])
    grass = scenes.features[:, CHANNELS.index("roughness")] > 0.07
    for k in range(len(scenes)):
        path = scenes.paths[k]
        assert scenes.lattice.is_feasible(path)
        assert grass[k][path[:, 0], path[:, 1]].mean() < 0.05


def _untrained_and_trained(data, tmp_path, iterations=150):
    untrained = tmp_path / "untrained"
    train([data], untrained, TrainConfig(**SMALL, iterations=1, lr=1e-12), progress=False)
    before = evaluate(untrained, [data], split="test")["summary"]
    run = tmp_path / "run"
    train([data], run, TrainConfig(**SMALL, iterations=iterations, lr=3e-3), progress=False)
    return before, evaluate(run, [data], split="test")["summary"], run


def test_training_learns_a_known_cost(lanes, tmp_path):
    """The expert keeps to a curving lane: after 150 steps on 30 scenes the held-out
    Hausdorff distance falls far below an untrained network's."""
    before, after, run = _untrained_and_trained(lanes, tmp_path)
    print(f"lanes, held-out HD: untrained {before['hd_cells']:.2f} cells, trained "
          f"{after['hd_cells']:.2f} cells")
    assert before["hd_cells"] > 6.0  # a flat cost heads straight for the goal
    assert after["hd_cells"] < 1.5
    assert after["hd_cells"] < 0.2 * before["hd_cells"]
    assert after["reached"] > 0.95
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == list(range(1, 151))
    assert lines[-1]["loss"] < lines[0]["loss"]
    assert "val_hd_cells" in lines[-1]  # the lanes have a val split
    assert lines[-1]["val_hd_cells"] < 1.5 * max(after["hd_cells"], 1.0)  # held out, like test
    # best.pt: the step of the lowest validation figure
    val = [(r["val_hd_cells"], r["step"]) for r in lines if "val_hd_cells" in r]
    assert load_checkpoint(run / "best.pt")["step"] == min(val)[1]


def test_training_learns_to_avoid_pits(blocks, tmp_path):
    """The expert drives round pits: the planned paths stop crossing them. (Round a pit many
    lattice paths cost the same, so the Hausdorff distance is noisy here; the crossing rate
    is not.)"""
    before, after, _ = _untrained_and_trained(blocks, tmp_path)
    print(f"pits, planned path crosses one: {before['crosses_negative_obstacle']:.0%} -> "
          f"{after['crosses_negative_obstacle']:.0%}; held-out HD {before['hd_cells']:.2f} -> "
          f"{after['hd_cells']:.2f} cells")
    assert before["scenes_with_negative_obstacle"] == 10
    assert before["crosses_negative_obstacle"] >= 0.7
    assert after["crosses_negative_obstacle"] <= 0.1
    assert after["hd_cells"] < 0.5 * before["hd_cells"]


def test_resume_continues_exactly(tiny, tmp_path):
    cfg = TrainConfig(**{**SMALL, "checkpoint_every": 2}, iterations=6, lr=3e-3)
    train([tiny], tmp_path / "straight", cfg, progress=False)
    half = TrainConfig(**{**SMALL, "checkpoint_every": 2}, iterations=3, lr=3e-3)
    train([tiny], tmp_path / "split", half, progress=False)
    train([tiny], tmp_path / "split", cfg, resume=True, progress=False)
    a = load_checkpoint(tmp_path / "straight")
    b = load_checkpoint(tmp_path / "split")
    assert a["step"] == b["step"] == 6
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    def lines(run):  # a run also evaluates at its last step: leave those figures out
        return [{k: v for k, v in json.loads(x).items() if not k.startswith("val_")}
                for x in (tmp_path / run / "metrics.jsonl").read_text().splitlines()]

    assert lines("straight") == lines("split")
    with pytest.raises(OffroadIrlError, match="already holds a run"):
        train([tiny], tmp_path / "straight", cfg, progress=False)
    with pytest.raises(OffroadIrlError, match="config that differs"):
        train([tiny], tmp_path / "straight", TrainConfig(**SMALL, iterations=8, lr=1e-3),
              resume=True, progress=False)


def test_checkpoint_contents_and_refusals(tiny, tmp_path):
    run = tmp_path / "run"
    train([tiny], run, TrainConfig(**SMALL, iterations=1), progress=False)
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    for key in ("model", "optimizer", "config", "lattice", "dataset_lattice", "channels", "step"):
        assert key in state
    assert Lattice.from_dict(state["lattice"]).same_as(Lattice.kinematic())
    # another lattice, other channels
    rng = np.random.default_rng(0)
    rows = [block_scene(rng, k, 32, "test", Lattice.kinematic()) for k in range(2)]
    write_dataset(tmp_path / "lat16", rows, channels=list(CHANNELS), labels=["negative_obstacle"],
                  lattice=Lattice.kinematic(16), resolution=0.25, provenance={})
    with pytest.raises(OffroadIrlError, match="lattice differs"):
        evaluate(run, [tmp_path / "lat16"], split="test")
    renamed = ["height_max"] + list(CHANNELS[1:])
    write_dataset(tmp_path / "chan", rows, channels=renamed, labels=["negative_obstacle"],
                  lattice=Lattice.kinematic(), resolution=0.25, provenance={})
    with pytest.raises(OffroadIrlError, match="channels"):
        evaluate(run, [tmp_path / "chan"], split="test")
    with pytest.raises(OffroadIrlError, match="no scenes in split 'val'"):
        evaluate(run, [tiny], split="val")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(OffroadIrlError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(OffroadIrlError, match="not an offroad-irl checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


def test_a_start_that_cannot_reach_its_goal_names_the_scene(tiny, tmp_path):
    with pytest.raises(OffroadIrlError, match=r"scene 'block-000\d'.*cannot reach the goal"):
        train([tiny], tmp_path / "run", TrainConfig(**{**SMALL, "n_iter": 10}, iterations=1),
              progress=False)


def test_command_line(tiny, tmp_path):
    runner = CliRunner()
    cfg = tmp_path / "train.toml"
    cfg.write_text("[train]\nbatch_size = 4\nn_iter = 90\nn_steps = 90\nhidden = 8\n"
                   "samples = 5\nlr = 3e-3\n")
    run = tmp_path / "run"
    res = runner.invoke(irl_cli, ["train", str(tiny), "--out", str(run), "--config", str(cfg),
                                  "--iterations", "2", "--device", "cpu", "--quiet"])
    assert res.exit_code == 0, res.output
    assert "step 2" in res.output
    assert json.loads((run / "config.json").read_text())["train"]["batch_size"] == 4
    metrics = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert not any("val_hd_cells" in m for m in metrics)  # no val split: no validation figure
    res = runner.invoke(irl_cli, ["eval", str(run), str(tiny), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["summary"]["scenes"] == 2 and len(out["scenes"]) == 2
    assert out["summary"]["hd_m"] == pytest.approx(out["summary"]["hd_cells"] * 0.25)
    assert out["summary"]["sampled_turns_per_m"] >= 0 and "expert_turns_per_m" in out["summary"]
    res = runner.invoke(irl_cli, ["eval", str(run), str(tiny), "--split", "all"])
    assert res.exit_code == 0 and "mean of 8 scenes" in res.output
    png = tmp_path / "plan.png"
    res = runner.invoke(irl_cli, ["plan", str(run), str(tiny), "--scene", "block-0006",
                                  "--out", str(png)])
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(png))
    assert img.shape[1] == 4 * img.shape[0]  # four square panels side by side
    res = runner.invoke(irl_cli, ["plan", str(run), str(tiny), "--scene", "nope",
                                  "--out", str(png)])
    assert res.exit_code == 1 and "no scene 'nope'" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nlearning_rate = 1\n")
    res = runner.invoke(irl_cli, ["train", str(tiny), "--out", str(tmp_path / "r2"),
                                  "--config", str(bad)])
    assert res.exit_code == 1 and "bad.toml [train]: unknown key(s) learning_rate" in res.output
    res = runner.invoke(irl_cli, ["train", str(tmp_path / "missing"), "--out",
                                  str(tmp_path / "r3")])
    assert res.exit_code == 1 and "is not a dataset" in res.output
    if not torch.cuda.is_available():
        res = runner.invoke(irl_cli, ["train", str(tiny), "--out", str(tmp_path / "r4"),
                                      "--device", "cuda"])
        assert res.exit_code == 1 and "no CUDA device" in res.output


def test_label_channels_feed_the_masks_to_the_network(tiny, tmp_path):
    """train.label_channels (the oracle ablation) appends each named label as a 0/1 input
    channel; the checkpoint records it, eval rebuilds it, and a missing label is refused."""
    from offroad_irl.data import load_scenes

    scenes = load_scenes([tiny])
    plus = scenes.with_label_channels(["negative_obstacle"])
    assert plus.channels == [*scenes.channels, "label:negative_obstacle"]
    np.testing.assert_array_equal(plus.features[:, -1], scenes.labels[:, 0] > 0)
    np.testing.assert_array_equal(plus.features[:, :-1], scenes.features)
    assert list(plus.stats) == plus.channels
    cfg = TrainConfig(iterations=2, lr=1e-3, label_channels=["negative_obstacle"], **SMALL)
    train([tiny], tmp_path / "run", cfg, progress=False, device="cpu")
    state = load_checkpoint(tmp_path / "run")
    assert state["channels"][-1] == "label:negative_obstacle"
    assert state["model"]["net.0.weight"].shape[1] == len(CHANNELS) + 1
    ev = evaluate(tmp_path / "run", [tiny], split="test", samples=3, device="cpu")
    assert len(ev["scenes"]) == 2
    with pytest.raises(OffroadIrlError, match="names a label twice"):
        scenes.with_label_channels(["negative_obstacle", "negative_obstacle"])
    with pytest.raises(OffroadIrlError, match="holds a cost, not a mask"):
        scenes.with_label_channels(["cost_truth"])
    with pytest.raises(OffroadIrlError, match="no label road_truth in the data"):
        train([tiny], tmp_path / "run2", TrainConfig(iterations=1, label_channels=["road_truth"],
                                                      **SMALL), progress=False, device="cpu")


def test_export_ships_a_cost_function_that_plans_like_the_run(tiny, tmp_path):
    cfg = TrainConfig(iterations=2, lr=1e-3, **SMALL)
    train([tiny], tmp_path / "run", cfg, progress=False, device="cpu")
    r = CliRunner().invoke(irl_cli, ["export", str(tmp_path / "run"), "--out",
                                     str(tmp_path / "last")])
    assert r.exit_code == 0 and load_checkpoint(tmp_path / "last")["step"] == 2  # no best.pt
    best = load_checkpoint(tmp_path / "run")
    best["step"] = 1  # a best.pt of an earlier step: export takes it
    save_checkpoint(tmp_path / "run" / "best.pt", best)
    r = CliRunner().invoke(irl_cli, ["export", str(tmp_path / "run"), "--out",
                                     str(tmp_path / "model")])
    assert r.exit_code == 0, r.output
    ck = tmp_path / "model" / "checkpoint.pt"
    assert ck.stat().st_size < 0.5 * (tmp_path / "run" / "checkpoint.pt").stat().st_size
    state = load_checkpoint(tmp_path / "model")
    assert state["optimizer"] is None and state["step"] == 1
    meta = json.loads((tmp_path / "model" / "config.json").read_text())
    assert meta["train"] == cfg.to_dict() and meta["lattice"] == "kinematic"
    a = evaluate(tmp_path / "run", [tiny], split="test", samples=3, device="cpu")
    b = evaluate(tmp_path / "model", [tiny], split="test", samples=3, device="cpu")
    assert a["summary"]["hd_cells"] == pytest.approx(b["summary"]["hd_cells"], rel=1e-6)
    r = CliRunner().invoke(irl_cli, ["plan", str(tmp_path / "model"), str(tiny), "--out",
                                     str(tmp_path / "p.png"), "--samples", "3"])
    assert r.exit_code == 0, r.output
    assert cv2.imread(str(tmp_path / "p.png")) is not None
    with pytest.raises(OffroadIrlError, match="does not resume training"):
        train([tiny], tmp_path / "model", replace_iterations(cfg, 4), resume=True,
              progress=False, device="cpu")
    r = CliRunner().invoke(irl_cli, ["export", str(tmp_path / "run"), "--out",
                                     str(tmp_path / "model")])
    assert r.exit_code != 0 and "already holds a cost function" in r.output


def replace_iterations(cfg: TrainConfig, n: int) -> TrainConfig:
    from dataclasses import replace

    return replace(cfg, iterations=n)


def test_the_cost_network_is_the_papers_convolution_stack():
    """CostNet (which runs channels-last on the CPU) against the five convolutions written
    out in the default layout: same costs and same weight gradients. Tolerance: float32 sums
    of at most 32 x 25 products a layer, summed in another order (about 1e-6 relative)."""
    from offroad_irl.model import CostNet
    torch.manual_seed(3)
    net = CostNet(4, hidden=8, mean=torch.randn(4), std=torch.rand(4) + 0.5)
    x = torch.randn(2, 4, 23, 17)

    def reference(x):
        y = (x - net.mean[:, None, None]) / net.std[:, None, None]
        convs = [m for m in net.net if isinstance(m, torch.nn.Conv2d)]
        for i, c in enumerate(convs):
            p = c.kernel_size[0] // 2
            y = torch.nn.functional.conv2d(
                torch.nn.functional.pad(y.contiguous(), (p, p, p, p), mode="replicate"),
                c.weight, c.bias)
            y = torch.relu(y) if i < len(convs) - 1 else y
        return torch.nn.functional.softplus(y).squeeze(1)

    got, want = net(x), reference(x)
    assert got.shape == (2, 23, 17)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    g = torch.randn_like(got)
    grads = torch.autograd.grad((got * g).sum(), list(net.parameters()))
    grads_ref = torch.autograd.grad((want * g).sum(), list(net.parameters()))
    for a, b in zip(grads, grads_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_train_scenes_takes_nested_subsets_of_the_training_split(blocks):
    """``train_scenes = N``: N scenes of split train, nested across N for one seed, another
    draw for another seed, and an error naming the data where the split holds fewer."""
    from offroad_irl.train import _training_scenes

    def ids(n, seed=0):
        scenes, idx, *_ = _training_scenes([blocks], TrainConfig(train_scenes=n, seed=seed))
        assert all(scenes.split[k] == "train" for k in idx)
        return [scenes.ids[k] for k in idx]

    every = ids(0)
    assert len(every) == 30
    five, ten = ids(5), ids(10)
    assert len(set(five)) == 5 and set(five) < set(ten) < set(every)
    assert set(ids(10, seed=1)) != set(ten)
    with pytest.raises(OffroadIrlError, match="train_scenes = 31.*holds 30"):
        ids(31)
