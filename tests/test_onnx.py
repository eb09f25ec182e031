"""``offroad-irl export --format onnx``: each shipped cost function as an ONNX file whose
cost, computed by onnxruntime, equals torch's on the sample bag's scenes (their channels,
the detected label channels rebuilt as plan does) and on a window of another size."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "docs" / "results" / "models"
NAMES = ("F_onroad", "F_avoid-obs", "F_cross-obs1", "F_cross-obs2")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from cli.irl import main as irl_cli

    out = tmp_path_factory.mktemp("onnx")
    for name in NAMES:
        r = CliRunner().invoke(irl_cli, ["export", str(MODELS / name), "--out",
                                         str(out / name), "--format", "onnx"])
        assert r.exit_code == 0, r.output
        assert "onnxruntime within" in r.output
    return out


@pytest.mark.parametrize("name", NAMES)
def test_onnxruntime_gives_torchs_cost_on_the_sample_scenes(exported, name, sample_shards):
    from offroad_irl.checkpoints import load_checkpoint, net_from_checkpoint
    from offroad_irl.data import load_scenes
    from offroad_irl.onnxnet import TOLERANCE, onnx_costs

    meta = json.loads((exported / name / "config.json").read_text())
    state = load_checkpoint(MODELS / name)
    assert meta["channels"] == list(state["channels"]) and meta["format"] == "onnx"
    assert meta["mean"] == pytest.approx(state["model"]["mean"].tolist())
    scenes = load_scenes([sample_shards]).with_label_channels(
        meta["train"].get("label_channels", []))
    assert list(scenes.channels) == meta["channels"]
    feats = scenes.features[list(range(len(scenes)))].astype(np.float32)
    net = net_from_checkpoint(state, torch.device("cpu"))
    with torch.no_grad():
        want = net(torch.from_numpy(feats)).numpy()
    got = onnx_costs(exported / name / "cost.onnx", feats)
    assert got.shape == want.shape == (len(scenes), 100, 100)
    # the tolerance: onnxnet.TOLERANCE (float32 sums in another order), relative to the
    # largest cost
    np.testing.assert_allclose(got, want, rtol=0, atol=TOLERANCE * float(np.abs(want).max()))
    # any window size: a whole scene's map cut to 40 x 70 is the same network's cost there,
    # away from the cut (the five convolutions reach 2 + 2 + 1 + 1 + 1 = 7 cells)
    part = onnx_costs(exported / name / "cost.onnx", feats[:1, :, 10:50, 20:90])
    assert part.shape == (1, 40, 70)
    np.testing.assert_allclose(part[0, 8:-8, 8:-8], want[0, 18:42, 28:82], rtol=0,
                               atol=TOLERANCE * float(np.abs(want).max()))


def test_export_refuses_to_overwrite_and_names_a_missing_run(exported, tmp_path):
    from cli.irl import main as irl_cli

    r = CliRunner().invoke(irl_cli, ["export", str(MODELS / "F_onroad"), "--out",
                                     str(exported / "F_onroad"), "--format", "onnx"])
    assert r.exit_code != 0 and "already holds an ONNX cost function" in r.output
    r = CliRunner().invoke(irl_cli, ["export", str(tmp_path / "nothing"), "--out",
                                     str(tmp_path / "o"), "--format", "onnx"])
    assert r.exit_code != 0 and "no checkpoint" in r.output
    assert not (tmp_path / "o").exists()
