"""Synthesized demonstrations as datasets (``offroad-data synth``): read a dataset, re-demonstrate
its expert scenes with a behaviour (``demos.synth``), write a new dataset beside it."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offroad_data.choices import LABEL_SOURCES, SYNTH_BEHAVIORS
from offroad_data.config import load_section
from offroad_data.dataset.output import FolderOutput
from offroad_data.dataset.shards import INFO, SceneRow, read_info, read_rows, write_dataset
from offroad_data.demos.synth import SynthConfig, synth_row, synthesize
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice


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
    return load_section(path, "synth", SynthConfig)


def check_labels(info: dict[str, Any], labels: str, where: Path) -> None:
    """The dataset has the obstacle labels that ``labels`` (detected or truth) reads."""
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
                         cfg=cfg, channels=list(info["channels"]))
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
    if behavior not in SYNTH_BEHAVIORS:
        raise OffroadDataError(f"--behavior must be one of {', '.join(SYNTH_BEHAVIORS)}")
    info = read_info(src)
    check_labels(info, labels, src)
    if dst.resolve() == src.resolve():
        raise OffroadDataError(f"{dst}: the output must not be the source dataset")
    output = FolderOutput(dst)
    output.check(overwrite)
    cfg = cfg or SynthConfig()
    rows, summary = synth_rows(read_rows(src), info, behavior, labels=labels, cfg=cfg,
                               progress=progress)
    if not rows:
        raise OffroadDataError(f"{src}: no scene allows {behavior} (skipped: "
                               f"{summary.skipped or 'none'}); nothing written")
    with output.lock():
        write_dataset(dst, rows, channels=info["channels"], labels=info["labels"],
                      lattice=Lattice.from_dict(info["lattice"]),
                      resolution=float(info["grid"]["resolution"]), overwrite=overwrite,
                      provenance={"synth": {"source_dataset": str(src),
                                            "source_info_sha256": _sha_of_info(src),
                                            "behavior": behavior, "labels": labels,
                                            "config": cfg.to_dict(),
                                            "summary": summary.to_dict()},
                                  "source_provenance": info["provenance"]})
    return summary


def format_synth_summary(s: SynthSummary, dst: Path) -> str:
    lines = [f"wrote {s.kept} {s.behavior} scenes of {s.scenes_in} to {dst}"
             + (f" ({s.crossing} cross a negative obstacle)" if s.behavior != "avoid" else "")]
    for why, n in sorted(s.skipped.items()):
        lines.append(f"  skipped, {why}: {n}")
    return "\n".join(lines)
