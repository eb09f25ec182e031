"""The cost functions shipped in docs/results/models/ (the full study's four kinematic runs,
first training seed): each loads (weights only), fits a dataset built from the sample bag
(lattice, channels, schema), and plans on it, so that a user can run
``offroad-irl plan docs/results/models/F_avoid-obs shards/`` without training."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "docs" / "results" / "models"
NAMES = ("F_onroad", "F_avoid-obs", "F_cross-obs1", "F_cross-obs2")


@pytest.mark.parametrize("name", NAMES)
def test_a_shipped_cost_function_fits_and_plans_on_the_sample_bags_dataset(name, sample_shards,
                                                                           tmp_path):
    from cli.irl import main as irl_cli
    from offroad_irl.checkpoints import check_compatible, load_checkpoint
    from offroad_irl.data import load_scenes

    folder = MODELS / name
    ck = folder / "checkpoint.pt"
    assert ck.stat().st_size < 1_000_000  # a few hundred KB: no optimizer state
    state = load_checkpoint(folder)  # torch.load(weights_only=True), checked
    assert state["optimizer"] is None
    meta = json.loads((folder / "config.json").read_text())
    assert meta["train"]["model"] == "kinematic" and meta["lattice"] == "kinematic"
    # the detected labels it was given as input channels (the study's label_channels) are
    # rebuilt from the dataset, as eval and plan do
    scenes = load_scenes([sample_shards]).with_label_channels(
        meta["train"].get("label_channels", []))
    check_compatible(state, scenes, str(sample_shards))  # raises on any mismatch
    assert list(state["channels"]) == list(scenes.channels)
    png = tmp_path / "plan.png"
    r = CliRunner().invoke(irl_cli, ["plan", str(folder), str(sample_shards), "--out", str(png),
                                     "--samples", "3", "--device", "cpu"])
    assert r.exit_code == 0, r.output
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 100 and img.std() > 0


def test_the_shipped_avoid_and_cross_all_cost_functions_differ_on_pits(sample_shards):
    """What the names promise, on the sample bag's pits (truth masks): F_avoid-obs makes
    them dearer against flat road than F_cross-obs2 does (a swap of the two folders, or a
    model that learned neither, fails here)."""
    from offroad_irl.evaluate import obstacle_costs

    got = {n: obstacle_costs(MODELS / n, [sample_shards], split="all", device="cpu")
           for n in ("F_avoid-obs", "F_cross-obs2")}
    for n, c in got.items():
        assert c["scenes"] > 0 and c["mask"] == "truth", n
        assert np.isfinite(c["ratio"]) and c["road_cost"] > 0, n
    assert got["F_avoid-obs"]["ratio"] > got["F_cross-obs2"]["ratio"]
    assert got["F_avoid-obs"]["auc"] > got["F_cross-obs2"]["auc"]
