"""Scenes of one or more datasets as arrays for training, evaluation and planning."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.dataset.labels import COST_LABEL
from offroad_data.dataset.shards import FORMAT, VERSION, read_info, read_scenes, read_stats
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice
from offroad_irl.errors import OffroadIrlError


@dataclass(frozen=True)
class SceneSet:
    """S scenes; features (S, C, H, W) float32 as stored (not normalised)."""

    ids: list[str]
    features: np.ndarray  # (S, C, H, W) float32
    labels: np.ndarray  # (S, L, H, W) uint8
    paths: list[np.ndarray]  # each (P, 3) int: row, col, orientation (dataset lattice)
    start: np.ndarray  # (S, 3) int: row, col, orientation
    goal: np.ndarray  # (S, 2) int: row, col
    split: list[str]
    behavior: list[str]
    tags: list[list[str]]
    channels: list[str]
    label_names: list[str]
    lattice: Lattice  # the dataset's lattice (that of the stored paths)
    resolution: float  # metres per cell
    stats: dict[str, dict[str, float]]  # channel -> mean, std (training split)
    schema: dict[str, Any]  # format and version of the datasets

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, index: list[int] | np.ndarray) -> SceneSet:
        index = [int(k) for k in index]
        return SceneSet(
            [self.ids[k] for k in index], self.features[index], self.labels[index],
            [self.paths[k] for k in index], self.start[index], self.goal[index],
            [self.split[k] for k in index], [self.behavior[k] for k in index],
            [self.tags[k] for k in index], self.channels,
            self.label_names, self.lattice, self.resolution, self.stats, self.schema)

    def select_split(self, split: str) -> SceneSet:
        """The scenes of one split ('all' keeps every scene); a clear error when none."""
        if split == "all":
            return self
        keep = [k for k, s in enumerate(self.split) if s == split]
        if not keep:
            counts = {s: self.split.count(s) for s in sorted(set(self.split))}
            raise OffroadIrlError(
                f"no scenes in split {split!r} (the data has {counts}); choose one of those "
                "with --split, 'all', or assign splits with offroad-data split")
        return self.subset(keep)

    def with_label_channels(self, names: list[str] | tuple[str, ...]) -> SceneSet:
        """The scenes with the named labels' masks appended as input channels
        ``label:<name>`` (1 inside, 0 outside; not normalised: mean 0, std 1 in the stats).
        For ablations only (an oracle that is given the truth): a vehicle has no truth."""
        if not names:
            return self
        if len(set(names)) != len(names):
            raise OffroadIrlError(f"train.label_channels names a label twice: {list(names)}")
        if COST_LABEL in names:
            raise OffroadIrlError(f"train.label_channels: {COST_LABEL} holds a cost, not a "
                                  "mask; it is not an input channel")
        missing = [n for n in names if n not in self.label_names]
        if missing:
            raise OffroadIrlError(f"no label {', '.join(missing)} in the data (labels: "
                                  f"{', '.join(self.label_names) or 'none'}) for "
                                  "train.label_channels")
        extra = np.stack([self.labels[:, self.label_names.index(n)] > 0 for n in names], 1)
        channels = [*self.channels, *(f"label:{n}" for n in names)]
        stats = {**self.stats, **{f"label:{n}": {"mean": 0.0, "std": 1.0} for n in names}}
        return replace(self, features=np.concatenate([self.features, extra.astype(np.float32)], 1),
                       channels=channels, stats=stats)

    def label(self, name: str) -> np.ndarray | None:
        """(S, H, W) bool mask of one label, or None when the datasets lack it."""
        if name not in self.label_names:
            return None
        return self.labels[:, self.label_names.index(name)] > 0


def _read_one(folder: Path) -> tuple[dict[str, Any], dict[str, Any], Any]:
    try:
        info = read_info(folder)
        stats = read_stats(folder, info)
        table = read_scenes(folder)
    except OffroadDataError as err:
        raise OffroadIrlError(str(err)) from err
    return info, stats, table


def pooled_stats(parts: list[tuple[int, dict[str, dict[str, float]]]]) -> dict[str, dict[str, float]]:
    """Mean and std per channel over several datasets' statistics, weighted by scene count."""
    channels = list(parts[0][1])
    out = {}
    total = sum(n for n, _ in parts)
    for c in channels:
        mean = sum(n * s[c]["mean"] for n, s in parts) / total
        var = sum(n * (s[c]["std"] ** 2 + (s[c]["mean"] - mean) ** 2) for n, s in parts) / total
        out[c] = {"mean": float(mean), "std": float(np.sqrt(var))}
    return out


def load_scenes(folders: list[str | Path]) -> SceneSet:
    """Every scene of the datasets; they must share grid, channels, labels and lattice."""
    if not folders:
        raise OffroadIrlError("no dataset given")
    first: dict[str, Any] | None = None
    ids, feats, labels, paths, starts, goals, splits, behaviors, tags, stat_parts = (
        [] for _ in range(10))
    for folder in map(Path, folders):
        info, stats, table = _read_one(folder)
        if info["format"] != FORMAT or info["version"] != VERSION:
            raise OffroadIrlError(f"{folder}: dataset format {info['format']} v{info['version']};"
                                  f" this toolkit reads {FORMAT} v{VERSION}")
        if first is None:
            first = info
            first["_folder"] = folder
        else:
            for key in ("grid", "channels", "labels"):
                if info[key] != first[key]:
                    raise OffroadIrlError(f"{folder}: its {key} ({info[key]}) differ from those "
                                          f"of {first['_folder']} ({first[key]})")
            if not Lattice.from_dict(info["lattice"]).same_as(Lattice.from_dict(first["lattice"])):
                raise OffroadIrlError(f"{folder}: its lattice differs from that of "
                                      f"{first['_folder']}")
        stat_parts.append((int(stats.get("scenes", table.num_rows)), stats["channels"]))
        prefix = "" if len(folders) == 1 else f"{folder.name}/"
        ids += [prefix + s for s in table.column("scene_id").to_pylist()]
        feats.append(table.column("features").combine_chunks().to_numpy_ndarray())
        labels.append(table.column("labels").combine_chunks().to_numpy_ndarray())
        for rec in table.select(["lattice_path", "start", "goal"]).to_pylist():
            paths.append(np.array([[s["row"], s["col"], s["orientation"]]
                                   for s in rec["lattice_path"]], np.int64))
            starts.append([rec["start"]["row"], rec["start"]["col"], rec["start"]["orientation"]])
            goals.append([rec["goal"]["row"], rec["goal"]["col"]])
        splits += table.column("split").to_pylist()
        behaviors += table.column("behavior").to_pylist()
        tags += [list(t) for t in table.column("tags").to_pylist()]
    assert first is not None
    features = np.concatenate(feats).astype(np.float32)
    if not np.isfinite(features).all():
        raise OffroadIrlError(f"{', '.join(map(str, folders))}: features hold NaN or inf "
                              "(run offroad-data validate)")
    if len(set(ids)) != len(ids):
        raise OffroadIrlError("scene ids repeat across the datasets given")
    return SceneSet(ids, features, np.concatenate(labels), paths, np.array(starts, np.int64),
                    np.array(goals, np.int64), splits, behaviors, tags, list(first["channels"]),
                    list(first["labels"]), Lattice.from_dict(first["lattice"]),
                    float(first["grid"]["resolution"]), pooled_stats(stat_parts),
                    {"format": first["format"], "version": first["version"],
                     "grid": first["grid"]})
