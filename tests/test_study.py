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
