"""inspect --separability: each channel's AUC of pit (and positive obstacle) cells against
road cells, checked on designed scenes where the answer is known and against a brute-force
pairwise count."""

from __future__ import annotations

import json

import numpy as np
import pytest
import synth_scenes
from click.testing import CliRunner

from cli.data import main
from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.separability import auc, separability
from offroad_data.dataset.shards import write_dataset
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice


def _brute_auc(pos, neg):
    """Every (positive, negative) pair: 1 if the positive is larger, 1/2 if equal."""
    diff = np.subtract.outer(np.asarray(pos, float), np.asarray(neg, float))
    return ((diff > 0) + 0.5 * (diff == 0)).mean()


@pytest.mark.parametrize("seed", range(5))
def test_auc_is_the_pairwise_probability(seed):
    rng = np.random.default_rng(seed)
    pos = rng.integers(0, 6, rng.integers(1, 40)).astype(float)  # many ties
    neg = rng.integers(0, 6, rng.integers(1, 40)).astype(float)
    assert auc(pos, neg) == pytest.approx(_brute_auc(pos, neg), abs=1e-12)
    assert auc(pos, neg) + auc(neg, pos) == pytest.approx(1.0)
    assert np.isnan(auc([], neg))


def test_designed_scenes_give_the_known_separation(tmp_path):
    """Designed pits are 0.5 m deep under 1 cm noise: every height channel puts every pit
    cell below every road cell (AUC 0), the depth below ground above (1); density and
    observed are constant (0.5); the rock stands 0.6 m up (AUC 1 against road)."""
    folder = synth_scenes.designed(tmp_path / "d")
    s = separability(folder)
    ch = s["channels"]
    for name in ("max_height", "min_height", "mean_height"):
        assert ch[name]["pit_vs_road"] == 0.0
        assert ch[name]["positive_vs_road"] == 1.0
    assert ch["log_density"]["pit_vs_road"] == 0.5 and ch["observed"]["pit_vs_road"] == 0.5
    assert ch["depth_below_ground"]["pit_vs_road"] == 1.0  # 0.5 m in pits, 0 on the road
    assert abs(ch["roughness"]["pit_vs_road"] - 0.5) < 0.1  # |noise| alike in both
    # the counts are those of the designed masks: 4 pit scenes, road 16 cells wide
    pits = sum(synth_scenes.pits(k).sum() for k in ("side", "gap", "blocking", "two"))
    assert s["cells"]["pit"] == pits
    assert s["cells"]["road"] == 5 * synth_scenes.SIZE * 16 - pits
    assert s["observed_fraction"]["pit"] == 1.0


def test_the_command_prints_the_table_and_refuses_data_without_truth(tmp_path):
    folder = synth_scenes.designed(tmp_path / "d")
    r = CliRunner().invoke(main, ["inspect", str(folder), "--separability"])
    assert r.exit_code == 0, r.output
    assert "pit vs road" in r.output and "max_height" in r.output
    r = CliRunner().invoke(main, ["inspect", str(folder), "--separability", "--json"])
    assert json.loads(r.output)["channels"]["max_height"]["pit_vs_road"] == 0.0
    row = synth_scenes.scene(0, "side")  # a dataset without truth labels
    row = type(row)(**{**row.__dict__, "labels": row.labels[:1]})
    write_dataset(tmp_path / "nt", [row], channels=list(CHANNELS), labels=["negative_obstacle"],
                  lattice=Lattice.kinematic(), resolution=synth_scenes.RES, provenance={})
    with pytest.raises(OffroadDataError, match="no negative_obstacle_truth"):
        separability(tmp_path / "nt")
