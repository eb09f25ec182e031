"""The experiment datasets of the paper's Table I (``offroad-data split``): E1-E4 split by
stretch of drive, E3 and E4 re-demonstrated (``demos.synthio``)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.atomic import atomic_write
from offroad_data.config import load_section
from offroad_data.dataset.output import FolderOutput
from offroad_data.dataset.shards import SceneRow, read_info, read_rows, write_dataset
from offroad_data.demos.synth import SynthConfig
from offroad_data.demos.synthio import check_labels, synth_rows
from offroad_data.errors import OffroadDataError
from offroad_data.files import check_output_folder
from offroad_data.lattice import Lattice


def footprint(row: SceneRow) -> np.ndarray:
    """(4, 2) world corners of a scene's grid."""
    size = row.features.shape[-1]
    corners = np.array([[0, 0, 1], [size, 0, 1], [size, size, 1], [0, size, 1]], float)
    return (np.asarray(row.T_world_grid) @ corners.T).T[:, :2]


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex quadrilaterals (4, 2) intersect (separating axis test)."""
    for poly in (a, b):
        for k in range(4):
            edge = poly[(k + 1) % 4] - poly[k]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


@dataclass(frozen=True)
class SplitConfig:
    """The ``[split]`` section: how drives are cut into stretches and stretches assigned."""

    seed: int = 0
    test_fraction: float = 0.3  # share of the negative-obstacle scenes held out for testing
    val_fraction: float = 0.15  # share held out for validation (when stretches allow)
    stretch_m: float = 60.0  # metres of drive in one stretch (scene anchors 5 m apart)

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise OffroadDataError(f"seed must be >= 0, got {self.seed}")
        if not 0 < self.test_fraction < 1:
            raise OffroadDataError(f"test_fraction must be in (0, 1), got {self.test_fraction}")
        if not 0 <= self.val_fraction < 1 - self.test_fraction:
            raise OffroadDataError(f"val_fraction must be in [0, 1 - test_fraction), got "
                                   f"{self.val_fraction}")
        if not self.stretch_m > 0:
            raise OffroadDataError(f"stretch_m must be > 0, got {self.stretch_m}")


def stretches(rows: list[SceneRow], stretch_m: float) -> list[list[int]]:
    """Indices of rows in stretches: per source, in time order, cut every ``stretch_m``
    metres of travel between the scenes' entry points."""
    by_source: dict[str, list[int]] = {}
    for k, r in enumerate(rows):
        by_source.setdefault(r.source, []).append(k)
    out = []
    for source in sorted(by_source):
        idx = sorted(by_source[source], key=lambda k: (rows[k].t_start_ns, rows[k].scene_id))
        anchors = np.array([footprint(rows[k])[[2, 3]].mean(0) for k in idx])
        travel = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(anchors, axis=0).T))])
        label = (travel // stretch_m).astype(int)
        for v in np.unique(label):
            out.append([idx[j] for j in np.nonzero(label == v)[0]])
    return out


def split_experiments(folders: list[str | Path], out: str | Path, *,
                      split: SplitConfig | None = None, synth: SynthConfig | None = None,
                      labels: str = "detected", overwrite: bool = False,
                      progress: bool = False) -> dict[str, Any]:
    """``offroad-data split``: the four experiment datasets of the paper's Table I.

    E1 flat-road scenes, E2 negative-obstacle scenes, both with the expert's demonstrations;
    E3 and E4 the E2 scenes with cross-blocking and cross-all demonstrations. Their split
    ``test`` is one shared set of negative-obstacle scenes (re-demonstrated in E3, E4), and
    in E1 also held-out flat-road scenes (from stretches without negative obstacles). Train
    and test are whole stretches of drive; so is ``val``, held out of the stretches left for
    training where at least two are left (else the datasets have no val split, and training
    reports no validation figures). Train scenes whose window overlaps a test or val scene's
    are dropped, so no ground is on both sides. Writes out/E1 .. out/E4 and out/split.json.

    The steps: read the expert's scenes, hold out stretches for test and val, assign the
    scenes to the experiments (E3 and E4 synthesized), write them.
    """
    split = split or SplitConfig()
    out = Path(out)
    rows, info0 = _read_experts(folders, labels)
    check_output_folder(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise OffroadDataError(f"{out} is not empty; pass --overwrite to replace its E1-E4")
    for name in ("E1", "E2", "E3", "E4"):
        FolderOutput(out / name).check(overwrite)
    held = _hold_out(rows, split)
    made, shared = _assign(rows, held)
    summaries = {}
    for name, behavior in (("E3", "cross-blocking"), ("E4", "cross-all")):
        made[name], s = synth_rows(made["E2"], info0, behavior, labels=labels, cfg=synth,
                                   progress=progress)
        summaries[behavior] = s.to_dict()
    report: dict[str, Any] = {
        "seed": split.seed, "test_fraction": split.test_fraction,
        "val_fraction": split.val_fraction, "stretch_m": split.stretch_m,
        "labels": labels, "sources": [str(f) for f in folders], "stretches": len(held.groups),
        "test_stretches": sum(1 for g in held.groups if g[0] in held.test),
        "val_stretches": sum(1 for g in held.groups if g[0] in held.val),
        "flat_test_scenes": len(held.flat_test), "shared_test_scenes": len(shared),
        "dropped_overlapping_held_out": held.dropped, "synth": summaries, "datasets": {}}
    _write_experiments(out, made, info0, report, synth)
    return report


def _read_experts(folders: list[str | Path], labels: str
                  ) -> tuple[list[SceneRow], dict[str, Any]]:
    """The expert's scenes of every dataset, and the first one's info.json (the others must
    have its grid, channels, labels and lattice)."""
    if not folders:
        raise OffroadDataError("no dataset given")
    rows: list[SceneRow] = []
    info0: dict[str, Any] | None = None
    for folder in map(Path, folders):
        info = read_info(folder)
        check_labels(info, labels, folder)
        if info0 is None:
            info0 = info
        elif (info["channels"], info["labels"], info["grid"]) != (
                info0["channels"], info0["labels"], info0["grid"]) or not Lattice.from_dict(
                info["lattice"]).same_as(Lattice.from_dict(info0["lattice"])):
            raise OffroadDataError(f"{folder}: its grid, channels, labels or lattice differ "
                                   f"from those of {folders[0]}")
        rows += [r for r in read_rows(folder) if r.behavior == "expert"]
    assert info0 is not None
    if len({r.scene_id for r in rows}) != len(rows):
        raise OffroadDataError("scene ids repeat across the datasets given")
    return rows, info0


@dataclass(frozen=True)
class HeldOut:
    """Which scenes (indices into the rows) go where: whole stretches (``groups``) held out
    for test (``flat_test`` the flat-road ones among them) and val, the training scenes left
    (``train``) and how many were dropped for overlapping a held-out scene's window."""

    negative: list[bool]
    groups: list[list[int]]
    test: set[int]
    flat_test: set[int]
    val: set[int]
    train: list[int]
    dropped: int


def _hold_out(rows: list[SceneRow], split: SplitConfig) -> HeldOut:
    """Stretches held out for test and val, in the seed's order, and the training scenes
    whose windows overlap none of theirs."""
    negative = ["negative-obstacles" in r.tags for r in rows]
    groups = stretches(rows, split.stretch_m)
    neg_groups = [g for g in groups if any(negative[k] for k in g)]
    if len(neg_groups) < 2:
        raise OffroadDataError(
            f"{len(groups)} stretch(es) of {split.stretch_m:g} m, {len(neg_groups)} with negative "
            "obstacles: a split needs at least two with them (one to train on, one to test "
            "on); give a longer drive or a shorter --stretch-m")
    rng = np.random.default_rng(split.seed)

    def hold_out(candidates: list[list[int]], count, fraction: float) -> set[int]:
        """Stretches in seeded order while they bring the held-out count nearer ``fraction``
        of the candidates'; at least one stays for training."""
        chosen: set[int] = set()
        if fraction <= 0 or len(candidates) < 2:
            return chosen
        target = fraction * sum(count(g) for g in candidates)
        for g in rng.permutation(len(candidates))[:-1]:
            have = count(list(chosen))
            more = have + count(candidates[g])
            if chosen and abs(more - target) >= abs(have - target):
                break  # another stretch would move the share away from the target
            chosen.update(candidates[g])
        return chosen

    def count_negative(idx: list[int]) -> int:
        return sum(negative[k] for k in idx)

    flat_groups = [g for g in groups if not any(negative[k] for k in g)]
    test = hold_out(neg_groups, count_negative, split.test_fraction)
    flat_test = hold_out(flat_groups, len, split.test_fraction)
    test |= flat_test
    # validation: of the stretches left, the share that makes val_fraction of the whole
    left = 1.0 - split.test_fraction
    val = hold_out([g for g in neg_groups if g[0] not in test], count_negative,
                   split.val_fraction / left)
    val |= hold_out([g for g in flat_groups if g[0] not in test], len, split.val_fraction / left)
    held = test | val
    # footprints are in each bag's own local frame: compare scenes of the same source only
    held_prints: dict[str, list[np.ndarray]] = {}
    for k in sorted(held):
        held_prints.setdefault(rows[k].source, []).append(footprint(rows[k]))
    train, dropped = [], 0
    for k in range(len(rows)):
        if k in held:
            continue
        if any(_overlap(footprint(rows[k]), fp) for fp in held_prints.get(rows[k].source, [])):
            dropped += 1
            continue
        train.append(k)
    return HeldOut(negative, groups, test, flat_test, val, train, dropped)


def _assign(rows: list[SceneRow], held: HeldOut
            ) -> tuple[dict[str, list[SceneRow]], list[SceneRow]]:
    """E1 and E2 (each scene with its split), and the shared test scenes."""
    def with_split(idx: Iterable[int], name: str) -> list[SceneRow]:
        return [replace(rows[k], split=name) for k in idx]

    neg = held.negative
    test, val = sorted(held.test), sorted(held.val)
    shared = with_split([k for k in test if neg[k]], "test")
    e1 = (with_split([k for k in held.train if not neg[k]], "train")
          + with_split([k for k in val if not neg[k]], "val")
          + with_split([k for k in test if not neg[k]], "test") + shared)
    e2 = (with_split([k for k in held.train if neg[k]], "train")
          + with_split([k for k in val if neg[k]], "val") + shared)
    return {"E1": e1, "E2": e2}, shared


def _write_experiments(out: Path, made: dict[str, list[SceneRow]], info0: dict[str, Any],
                       report: dict[str, Any], synth: SynthConfig | None) -> None:
    """E1-E4 (each with a training scene) and split.json, written beside ``out`` and swapped
    in together: a split that fails half-way leaves the old E1-E4 as they were, never a mix
    of old and new. Adds each dataset's counts to ``report``."""
    lattice = Lattice.from_dict(info0["lattice"])
    folder = FolderOutput(out)
    with folder.lock(), folder.replacing() as (new,):
        new.mkdir()
        for name, dataset_rows in made.items():
            counts = {s: sum(r.split == s for r in dataset_rows)
                      for s in ("train", "val", "test")}
            report["datasets"][name] = counts
            if counts["train"] == 0:
                report["datasets"][name]["written"] = False
                continue
            write_dataset(new / name, dataset_rows, channels=info0["channels"],
                          labels=info0["labels"], lattice=lattice,
                          resolution=float(info0["grid"]["resolution"]),
                          provenance={"experiment": name, "split": report,
                                      "synth_config": (synth or SynthConfig()).to_dict()})
            report["datasets"][name]["written"] = True
        atomic_write(new / "split.json", json.dumps(report, indent=2) + "\n")


def format_split_report(rep: dict[str, Any], out: Path) -> str:
    lines = [f"{rep['stretches']} stretches of {rep['stretch_m']:g} m, {rep['test_stretches']} "
             f"held out for testing, {rep['val_stretches']} for validation; "
             f"{rep['dropped_overlapping_held_out']} training scenes dropped (their windows "
             "overlap a held-out scene's)"]
    what = {"E1": "flat road, expert", "E2": "negative obstacles, expert (avoiding)",
            "E3": "negative obstacles, cross-blocking", "E4": "negative obstacles, cross-all"}
    for name, c in rep["datasets"].items():
        state = f"{out / name}" if c["written"] else "not written: no training scene"
        lines.append(f"{name} {what[name]:<38} train {c['train']:>4}  val {c['val']:>3}  "
                     f"test {c['test']:>4}  {state}")
    for behavior, s in rep["synth"].items():
        skipped = ", ".join(f"{why}: {n}" for why, n in sorted(s["skipped"].items())) or "none"
        lines.append(f"  {behavior}: kept {s['kept']} of {s['scenes_in']}, skipped {skipped}")
    return "\n".join(lines)


def load_split_config(path: str | Path | None, **options: Any) -> SplitConfig:
    """Defaults, then the ``[split]`` section of a TOML file, then command-line options."""
    return load_section(path, "split", SplitConfig, overrides=options)


def same_scenes(ids: list[str], folders: list[str | Path], out: str | Path, *,
                split: str | dict[str, str] = "test", overwrite: bool = False,
                provenance: dict[str, Any] | None = None) -> int:
    """A dataset of the scenes ``ids`` taken from ``folders`` (built from the same bags with
    another map view, say), all in ``split`` (or each in ``split[id]``: an experiment's
    split in another view); returns how many were found. Scene ids name a bag and a window,
    so the same id in two builds of a bag is the same window."""
    from dataclasses import replace

    wanted = set(ids)
    rows, info0 = [], None
    for folder in map(Path, folders):
        info = read_info(folder)
        info0 = info0 or info
        if (info["channels"], info["labels"], info["grid"]) != (
                info0["channels"], info0["labels"], info0["grid"]):
            raise OffroadDataError(f"{folder}: its grid, channels or labels differ from those "
                                   f"of {folders[0]}")
        rows += [replace(r, split=split if isinstance(split, str) else split[r.scene_id])
                 for r in read_rows(folder) if r.scene_id in wanted]
    if not rows:
        raise OffroadDataError(f"none of the {len(wanted)} scenes is in "
                               f"{', '.join(map(str, folders))}")
    assert info0 is not None
    order = {i: k for k, i in enumerate(ids)}
    rows.sort(key=lambda r: order[r.scene_id])
    write_dataset(Path(out), rows, channels=info0["channels"], labels=info0["labels"],
                  lattice=Lattice.from_dict(info0["lattice"]),
                  resolution=float(info0["grid"]["resolution"]), overwrite=overwrite,
                  provenance=provenance or {})
    return len(rows)
