"""The one config loader: strict types, unknown keys and sections refused, errors that name
the file, the section and the key; then every section of the toolkit refuses a wrong key."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from offroad_data.config import from_dict, load_section, to_dict
from offroad_data.errors import OffroadDataError


@dataclass(frozen=True)
class Inner:
    depth: float = 0.5
    names: list[str] = field(default_factory=lambda: ["a"])


@dataclass(frozen=True)
class Outer:
    count: int = 3
    rate: float = 1.5
    label: str = "x"
    flag: bool = False
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seeds: list[int] = field(default_factory=list)
    topic: str | None = None
    datum: tuple[float, float, float] | None = None
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self) -> None:
        if self.count < 0:
            raise OffroadDataError(f"count must be >= 0, got {self.count}")


SECS = ("sec", "other")  # the sections this test's files may hold


class OtherError(Exception):
    pass


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "cfg.toml"
    path.write_text(text)
    return path


def test_values_defaults_and_overrides(tmp_path):
    path = _file(tmp_path, '[sec]\ncount = 7\nrate = 2\nlabel = "y"\nflag = true\n'
                 'xyz = [1, 2.5, 3]\nseeds = [4, 5]\ntopic = "/t"\ndatum = [1.0, 2.0, 3.0]\n'
                 '[sec.inner]\ndepth = 0.25\nnames = ["p", "q"]\n')
    got = load_section(path, "sec", Outer, sections=SECS)
    assert got == Outer(7, 2.0, "y", True, (1.0, 2.5, 3.0), [4, 5], "/t", (1.0, 2.0, 3.0),
                        Inner(0.25, ["p", "q"]))
    assert isinstance(got.rate, float) and isinstance(got.xyz, tuple)
    assert load_section(path, "other", Outer, sections=SECS) == Outer()  # a section left out: defaults
    assert load_section(None, "sec", Outer) == Outer()
    assert load_section(path, "sec", Outer, overrides={"count": 9, "rate": None},
                        sections=SECS).count == 9
    assert to_dict(got)["xyz"] == [1.0, 2.5, 3.0] and to_dict(got)["inner"]["depth"] == 0.25
    assert from_dict(Outer, to_dict(got), where="round trip") == got


@pytest.mark.parametrize(("text", "message"), [
    ("count = 2.9", r"cfg.toml \[sec\]: count must be an integer, got 2.9"),
    ('count = "3"', r"cfg.toml \[sec\]: count must be an integer, got '3'"),
    ("count = true", r"count must be an integer, got True"),
    ("rate = true", r"cfg.toml \[sec\]: rate must be a number, got True"),
    ('rate = "1.0"', r"rate must be a number"),
    ("rate = nan", r"rate must be a finite number, got nan"),
    ("rate = inf", r"rate must be a finite number, got inf"),
    ("flag = 1", r"flag must be true or false, got 1"),
    ("label = 3", r"label must be a string, got 3"),
    ("xyz = [1, 2]", r"xyz must be a list of 3 numbers"),
    ("seeds = [1, 2.5]", r"seeds must be an integer, got 2.5"),
    ("topic = 5", r"topic must be a string"),
    ("cuont = 3", r"cfg.toml \[sec\]: unknown key\(s\) cuont; known: count, rate"),
    ("count = -1", r"cfg.toml \[sec\]: count must be >= 0, got -1"),
    ("[sec.inner]\ndepht = 1.0", r"cfg.toml \[sec.inner\]: unknown key\(s\) depht"),
    ("[sec.inner]\nnames = [1]", r"cfg.toml \[sec.inner\]: names must be a string, got 1"),
    ("inner = 3", r"cfg.toml \[sec.inner\]: expected a table, got 3"),
])
def test_bad_values_name_the_file_section_and_key(tmp_path, text, message):
    path = _file(tmp_path, "[sec]\n" + text + "\n")
    with pytest.raises(OffroadDataError, match=message):
        load_section(path, "sec", Outer, sections=SECS)


def test_bad_files_and_sections(tmp_path):
    with pytest.raises(OffroadDataError, match="missing.toml does not exist"):
        load_section(tmp_path / "missing.toml", "sec", Outer, sections=SECS)
    with pytest.raises(OffroadDataError, match="cfg.toml is not valid TOML"):
        load_section(_file(tmp_path, "[sec\n"), "sec", Outer, sections=SECS)
    with pytest.raises(OffroadDataError, match=r"cfg.toml: unknown section \[trian\]; known: \[simu"):
        load_section(_file(tmp_path, "[trian]\nlr = 1.0\n"), "train", Outer)
    with pytest.raises(OffroadDataError, match=r"\[train\] must be a table"):
        load_section(_file(tmp_path, "train = 3\n"), "train", Outer)
    # the caller's exception type, for the learning package's configs
    with pytest.raises(OtherError, match="count must be an integer"):
        load_section(_file(tmp_path, "[sec]\ncount = 1.5\n"), "sec", Outer, error=OtherError,
                     sections=SECS)


# One wrong key in each section of the toolkit: refused, naming the file, section and key.
def _sim(path):
    from offroad_data.sim.config import load_config

    return load_config(path)


def _build(path):
    from offroad_data.dataset.buildconfig import load_build_config

    return load_build_config(path)


def _synth(path):
    from offroad_data.demos.synthio import load_synth_config

    return load_synth_config(path)


def _split(path):
    from offroad_data.demos.split import load_split_config

    return load_split_config(path)


def _train(path):
    from offroad_irl.trainconfig import load_train_config

    return load_train_config(path)


def _study(path):
    from offroad_irl.study import load_study

    return load_study(path, quick=False)


@pytest.mark.parametrize(("loader", "text", "message"), [
    (_sim, "[lidar]\nmax_rnge = 3.0", r"cfg.toml \[lidar\]: unknown key\(s\) max_rnge"),
    (_sim, "duration = true", r"cfg.toml: duration must be a number, got True"),
    (_build, "[build.scenes.windows]\nspacng = 3.0",
     r"cfg.toml \[build.scenes.windows\]: unknown key\(s\) spacng"),
    (_build, "[build.map.register]\nenabled = 1",
     r"cfg.toml \[build.map.register\]: enabled must be true or false"),
    (_build, '[build.scenes]\nmap_mode = "later"', r"\[build.scenes\]: map_mode must be one of"),
    (_build, "[build.detector]\ndeph = 0.2", r"cfg.toml \[build.detector\]: unknown key\(s\) deph"),
    (_synth, "[synth]\nturn_cst = 1.0", r"cfg.toml \[synth\]: unknown key\(s\) turn_cst"),
    (_synth, "[synth]\nmargin_m = -1.0", r"cfg.toml \[synth\]: margin_m must not be negative"),
    (_split, "[split]\nstretch = 10.0", r"cfg.toml \[split\]: unknown key\(s\) stretch"),
    (_split, "[split]\ntest_fraction = 1.5", r"\[split\]: test_fraction must be in \(0, 1\)"),
    (_train, "[train]\nlearning_rate = 0.1", r"cfg.toml \[train\]: unknown key\(s\) learning_rate"),
    (_train, "[train]\nbatch_size = 2.7", r"cfg.toml \[train\]: batch_size must be an integer"),
    (_train, "[train]\nlr = true", r"cfg.toml \[train\]: lr must be a number, got True"),
    (_train, "[train]\nlr = nan", r"cfg.toml \[train\]: lr must be a finite number"),
    (_train, "[train]\nlr = inf", r"cfg.toml \[train\]: lr must be a finite number"),
    (_train, "[train]\ninit_cost = -3.0", r"cfg.toml \[train\]: init_cost must be > 0"),
    (_train, "[trian]\nlr = 0.1", r"cfg.toml: unknown section \[trian\]"),
    (_study, "[study]\nflat_seed = [1]", r"cfg.toml \[study\]: unknown key\(s\) flat_seed"),
    (_study, '[study]\nmodels = ["kinematik"]', r"\[study\]: models must be some of"),
    (_study, "[eval]\nsampels = 3", r"cfg.toml \[eval\]: unknown key\(s\) sampels"),
    (_study, "[simulate.lidar]\nmax_rnge = 3.0",
     r"cfg.toml \[simulate\] \[lidar\]: unknown key\(s\) max_rnge"),
    (_study, "[train]\nhiden = 3", r"cfg.toml \[train\]: unknown key\(s\) hiden"),
])
def test_every_section_refuses_a_wrong_key(tmp_path, loader, text, message):
    from offroad_irl.errors import OffroadIrlError

    with pytest.raises((OffroadDataError, OffroadIrlError), match=message):
        loader(_file(tmp_path, text + "\n"))


def test_the_documented_build_config_loads(tmp_path):
    """docs/dataset.md's [build] example is a valid config with the values it shows."""
    from conftest import REPO
    from offroad_data.dataset.buildconfig import load_build_config

    doc = (REPO / "docs" / "dataset.md").read_text()
    lines = []
    for line in doc[doc.index("    [build]\n"):].splitlines():
        if line and not line.startswith("    "):
            break  # the indented block ends
        lines.append(line[4:])
    path = _file(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(OffroadDataError, match=r"\[build.map\]: calib: extrinsics file .* does "):
        load_build_config(path)  # the files it names must exist, beside it
    for name in ("extrinsics.toml", "hdl64e.yaml"):
        (tmp_path / name).write_text("")
    cfg = load_build_config(path, spacing=7.5)
    assert cfg.scenes.windows.spacing == 7.5  # the option overrides the file
    assert cfg.map.datum == (39.99, 116.30, 50.0)
    assert cfg.map.calib == str(tmp_path / "extrinsics.toml")
    assert cfg.map.lidar_calib == str(tmp_path / "hdl64e.yaml")
    assert cfg.map.register.enabled and cfg.scenes.map_mode == "online"
    assert cfg.detector.min_cells == 3 and cfg.detector.ground_window == 4.25
