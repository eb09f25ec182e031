"""Datasets of the paper's experiments: synthesized behaviours and the E1-E4 splits."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.dataset.shards import INFO, SceneRow, check_output, read_info, read_rows, write_dataset
from offroad_data.demos.synth import BEHAVIORS, LABEL_SOURCES, SynthConfig, synth_row, synthesize
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


@dataclass
class SynthSummary:
    behavior: str
    scenes_in: int = 0
    kept: int = 0
    crossing: int = 0
    skipped: dict[str, int] = field(default_factory=dict)

    def skip(self, why: str) -> None:
        self.skipped[why] = self.skipped.get(why, 0) + 1

    def to_dict(self) -> dict[str, Any]:
        return {"behavior": self.behavior, "scenes_in": self.scenes_in, "kept": self.kept,
                "crossing": self.crossing, "skipped": dict(self.skipped)}


def load_synth_config(path: str | Path | None) -> SynthConfig:
    """Defaults, then the ``[synth]`` section of a TOML file."""
    if path is None:
        return SynthConfig()
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise OffroadDataError(f"cannot read config {path}: {err}") from err
    return SynthConfig.from_dict(dict(doc.get("synth", {})), where=str(path))


def _check_labels(info: dict[str, Any], labels: str, where: Path) -> None:
    if labels not in LABEL_SOURCES:
        raise OffroadDataError(f"--labels must be one of {', '.join(LABEL_SOURCES)}, got "
                               f"{labels!r}")
    need = (["negative_obstacle"] if labels == "detected" else
            ["negative_obstacle_truth", "positive_obstacle_truth", "road_truth"])
    missing = [n for n in need if n not in info["labels"]]
    if missing:
        raise OffroadDataError(f"{where}: no {', '.join(missing)} label (labels: "
                               f"{', '.join(info['labels']) or 'none'}); "
                               + ("build from bags with simulator ground truth for "
                                  "--labels truth" if labels == "truth" else
                                  "rebuild it with this toolkit"))


def synth_rows(rows: list[SceneRow], info: dict[str, Any], behavior: str, *,
               labels: str = "detected", cfg: SynthConfig | None = None,
               progress: bool = False) -> tuple[list[SceneRow], SynthSummary]:
    """The behaviour's demonstrations for the expert scenes that allow it."""
    from tqdm import tqdm

    lattice = Lattice.from_dict(info["lattice"])
    resolution = float(info["grid"]["resolution"])
    summary = SynthSummary(behavior)
    out = []
    for row in tqdm(rows, disable=not progress, unit="scene", desc=behavior):
        summary.scenes_in += 1
        if row.behavior != "expert":
            summary.skip("not an expert demonstration")
            continue
        res = synthesize(row, info["labels"], behavior, lattice, resolution, labels=labels,
                         cfg=cfg)
        if res.path is None:
            summary.skip(res.reason or "no path")
            continue
        if not lattice.is_feasible(res.path):  # the planner's own invariant
            raise OffroadDataError(f"scene {row.scene_id}: the planned path is not feasible")
        summary.kept += 1
        summary.crossing += int(res.crosses)
        out.append(synth_row(row, res.path, behavior, resolution))
    return out, summary


def _sha_of_info(folder: Path) -> str:
    return hashlib.sha256((folder / INFO).read_bytes()).hexdigest()


def synth_dataset(src: str | Path, dst: str | Path, behavior: str, *,
                  labels: str = "detected", cfg: SynthConfig | None = None,
                  overwrite: bool = False, progress: bool = False) -> SynthSummary:
    """``offroad-data synth``: DST holds SRC's scenes re-demonstrated with ``behavior``."""
    src, dst = Path(src), Path(dst)
    if behavior not in BEHAVIORS:
        raise OffroadDataError(f"--behavior must be one of {', '.join(BEHAVIORS)}")
    info = read_info(src)
    _check_labels(info, labels, src)
    if dst.resolve() == src.resolve():
        raise OffroadDataError(f"{dst}: the output must not be the source dataset")
    check_output(dst, overwrite)
    cfg = cfg or SynthConfig()
    rows, summary = synth_rows(read_rows(src), info, behavior, labels=labels, cfg=cfg,
                               progress=progress)
    if not rows:
        raise OffroadDataError(f"{src}: no scene allows {behavior} (skipped: "
                               f"{summary.skipped or 'none'}); nothing written")
    write_dataset(dst, rows, channels=info["channels"], labels=info["labels"],
                  lattice=Lattice.from_dict(info["lattice"]),
                  resolution=float(info["grid"]["resolution"]), overwrite=overwrite,
                  provenance={"synth": {"source_dataset": str(src),
                                        "source_info_sha256": _sha_of_info(src),
                                        "behavior": behavior, "labels": labels,
                                        "config": cfg.to_dict(), "summary": summary.to_dict()},
                              "source_provenance": info["provenance"]})
    return summary


def format_synth_summary(s: SynthSummary, dst: Path) -> str:
    lines = [f"wrote {s.kept} {s.behavior} scenes of {s.scenes_in} to {dst}"
             + (f" ({s.crossing} cross a negative obstacle)" if s.behavior != "avoid" else "")]
    for why, n in sorted(s.skipped.items()):
        lines.append(f"  skipped, {why}: {n}")
    return "\n".join(lines)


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
    stretch_m: float = 60.0  # metres of drive in one stretch (scene anchors 5 m apart)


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
    and test are whole stretches of drive; train scenes whose window overlaps a test scene's
    are dropped, so no ground is on both sides. Writes out/E1 .. out/E4 and out/split.json.
    """
    import json

    split = split or SplitConfig()
    out = Path(out)
    if not folders:
        raise OffroadDataError("no dataset given")
    rows: list[SceneRow] = []
    info0: dict[str, Any] | None = None
    for folder in map(Path, folders):
        info = read_info(folder)
        _check_labels(info, labels, folder)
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
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise OffroadDataError(f"{out} is not empty; pass --overwrite to replace its E1-E4")
    for name in ("E1", "E2", "E3", "E4"):
        check_output(out / name, overwrite)
    negative = ["negative-obstacles" in r.tags for r in rows]
    groups = stretches(rows, split.stretch_m)
    neg_groups = [g for g in groups if any(negative[k] for k in g)]
    if len(neg_groups) < 2:
        raise OffroadDataError(
            f"{len(groups)} stretch(es) of {split.stretch_m:g} m, {len(neg_groups)} with negative "
            "obstacles: a split needs at least two with them (one to train on, one to test "
            "on); give a longer drive or a shorter --stretch-m")
    rng = np.random.default_rng(split.seed)

    def hold_out(candidates: list[list[int]], count) -> set[int]:
        """Stretches in seeded order while they bring the held-out count nearer the target;
        at least one stays for training."""
        chosen: set[int] = set()
        target = split.test_fraction * sum(count(g) for g in candidates)
        for g in rng.permutation(len(candidates))[:-1]:
            have = count(list(chosen))
            more = have + count(candidates[g])
            if chosen and abs(more - target) >= abs(have - target):
                break  # another stretch would move the share away from the target
            chosen.update(candidates[g])
        return chosen

    test = hold_out(neg_groups, lambda idx: sum(negative[k] for k in idx))
    flat_groups = [g for g in groups if not any(negative[k] for k in g)]
    flat_test = hold_out(flat_groups, len) if len(flat_groups) > 1 else set()
    test |= flat_test
    # footprints are in each bag's own local frame: compare scenes of the same source only
    test_prints: dict[str, list[np.ndarray]] = {}
    for k in sorted(test):
        test_prints.setdefault(rows[k].source, []).append(footprint(rows[k]))
    train, dropped = [], 0
    for k in range(len(rows)):
        if k in test:
            continue
        if any(_overlap(footprint(rows[k]), fp) for fp in test_prints.get(rows[k].source, [])):
            dropped += 1
            continue
        train.append(k)

    def with_split(idx: list[int], name: str) -> list[SceneRow]:
        from dataclasses import replace

        return [replace(rows[k], split=name) for k in idx]

    shared = with_split([k for k in sorted(test) if negative[k]], "test")
    e1 = (with_split([k for k in train if not negative[k]], "train")
          + with_split([k for k in sorted(test) if not negative[k]], "test") + shared)
    e2 = with_split([k for k in train if negative[k]], "train") + shared
    made: dict[str, list[SceneRow]] = {"E1": e1, "E2": e2}
    summaries = {}
    for name, behavior in (("E3", "cross-blocking"), ("E4", "cross-all")):
        made[name], s = synth_rows(e2, info0, behavior, labels=labels, cfg=synth,
                                   progress=progress)
        summaries[behavior] = s.to_dict()
    report: dict[str, Any] = {
        "seed": split.seed, "test_fraction": split.test_fraction, "stretch_m": split.stretch_m,
        "labels": labels, "sources": [str(f) for f in folders], "stretches": len(groups),
        "test_stretches": sum(1 for g in groups if g[0] in test),
        "flat_test_scenes": len(flat_test), "shared_test_scenes": len(shared),
        "dropped_overlapping_test": dropped, "synth": summaries, "datasets": {}}
    lattice = Lattice.from_dict(info0["lattice"])
    for name, dataset_rows in made.items():
        counts = {s: sum(r.split == s for r in dataset_rows) for s in ("train", "test")}
        report["datasets"][name] = counts
        if counts["train"] == 0:
            report["datasets"][name]["written"] = False
            continue
        write_dataset(out / name, dataset_rows, channels=info0["channels"],
                      labels=info0["labels"], lattice=lattice,
                      resolution=float(info0["grid"]["resolution"]), overwrite=overwrite,
                      provenance={"experiment": name, "split": report,
                                  "synth_config": (synth or SynthConfig()).to_dict()})
        report["datasets"][name]["written"] = True
    (out / "split.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def format_split_report(rep: dict[str, Any], out: Path) -> str:
    lines = [f"{rep['stretches']} stretches of {rep['stretch_m']:g} m, {rep['test_stretches']} "
             f"held out for testing; {rep['dropped_overlapping_test']} training scenes dropped "
             "(their windows overlap a test scene's)"]
    what = {"E1": "flat road, expert", "E2": "negative obstacles, expert (avoiding)",
            "E3": "negative obstacles, cross-blocking", "E4": "negative obstacles, cross-all"}
    for name, c in rep["datasets"].items():
        state = f"{out / name}" if c["written"] else "not written: no training scene"
        lines.append(f"{name} {what[name]:<38} train {c['train']:>4}  test {c['test']:>4}  "
                     f"{state}")
    for behavior, s in rep["synth"].items():
        skipped = ", ".join(f"{why}: {n}" for why, n in sorted(s["skipped"].items())) or "none"
        lines.append(f"  {behavior}: kept {s['kept']} of {s['scenes_in']}, skipped {skipped}")
    return "\n".join(lines)


def load_split_config(path: str | Path | None) -> SplitConfig:
    """Defaults, then the ``[split]`` section of a TOML file."""
    if path is None:
        return SplitConfig()
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise OffroadDataError(f"cannot read config {path}: {err}") from err
    data = dict(doc.get("split", {}))
    unknown = set(data) - set(SplitConfig.__dataclass_fields__)
    if unknown:
        raise OffroadDataError(f"{path}: unknown split option(s) {sorted(unknown)}")
    try:
        return SplitConfig(**{k: type(getattr(SplitConfig(), k))(v) for k, v in data.items()})
    except (TypeError, ValueError) as err:
        raise OffroadDataError(f"{path}: bad [split] value: {err}") from err


def behaviours_of(folders: list[str | Path], scene_id: str) -> list[tuple[str, SceneRow]]:
    """(folder, row) of the scene, the scene it derives from and every scene derived from
    that one, across the datasets: one source scene's demonstrations of every behaviour."""
    rows = [(str(f), r) for f in map(Path, folders) for r in read_rows(f)]
    target = next((r for _, r in rows if r.scene_id == scene_id), None)
    if target is None:
        raise OffroadDataError(f"no scene {scene_id!r} in {', '.join(map(str, folders))}")
    root = target.derived_from or target.scene_id
    found: dict[str, tuple[str, SceneRow]] = {}
    for f, r in rows:
        if root in (r.scene_id, r.derived_from):
            found.setdefault(r.scene_id, (f, r))
    order = {"expert": 0, "avoid": 1, "cross-blocking": 2, "cross-all": 3}
    return sorted(found.values(), key=lambda fr: (order.get(fr[1].behavior, 9), fr[1].scene_id))
