"""Scenes of one or more datasets for training, evaluation and planning.

A ``SceneSet`` holds the scenes' small metadata in memory (ids, paths, starts, goals, splits,
behaviours, tags) and their tensors as ``shardreader.SceneArray``s: ``features`` and ``labels`` read
the scenes a batch asks for from the shards' row groups, never the whole dataset.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.dataset.labels import COST_LABEL, LABEL_PREFIX
from offroad_data.dataset.shards import CONTENT_VERSION, FORMAT, VERSION, read_info, read_stats
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice
from offroad_irl.errors import OffroadIrlError
from offroad_irl.shardreader import CACHE_BYTES, SceneArray, ShardReader, open_shards

Tensors = SceneArray | np.ndarray  # read on demand, or (tests, small sets) in memory


@dataclass(frozen=True)
class SceneSet:
    """S scenes; features (S, C, H, W) float32 as stored (not normalised), labels (S, L, H, W)
    uint8, each a ``SceneArray`` read on indexing (``features[index]``: a numpy array of those
    scenes) or a numpy array; ``subset``, ``select_split`` and ``with_label_channels`` read
    nothing."""

    ids: list[str]
    features: Tensors  # (S, C, H, W) float32
    labels: Tensors  # (S, L, H, W) uint8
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
    schema: dict[str, Any]  # format, content version (shards.CONTENT_VERSION: what checkpoints
    # compare), storage version and grid of the datasets

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, index: list[int] | np.ndarray) -> SceneSet:
        index = [int(k) for k in index]
        return SceneSet(
            [self.ids[k] for k in index], _take(self.features, index),
            _take(self.labels, index),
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
        The detected labels (``road``, ``negative_obstacle``) come from the LiDAR alone, as
        the features do; the truth's are for ablations only (an oracle that is given the
        truth): a vehicle has no truth."""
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
        index = [self.label_names.index(n) for n in names]
        if isinstance(self.features, SceneArray):  # appended when a batch is read
            features: Tensors = self.features.with_masks(index)
        else:
            extra = np.asarray(self.labels)[:, index] > 0
            features = np.concatenate([self.features, extra.astype(np.float32)], 1)
        channels = [*self.channels, *(LABEL_PREFIX + n for n in names)]
        stats = {**self.stats, **{LABEL_PREFIX + n: {"mean": 0.0, "std": 1.0} for n in names}}
        return replace(self, features=features, channels=channels, stats=stats)

    def label(self, name: str) -> np.ndarray | None:
        """(S, H, W) bool mask of one label, or None when the datasets lack it; it reads every
        scene of the set (take a batch's ``subset`` first)."""
        if name not in self.label_names:
            return None
        return self.labels[:, self.label_names.index(name)] > 0


def _take(tensors: Tensors, index: list[int]) -> Tensors:
    return tensors.take(index) if isinstance(tensors, SceneArray) else tensors[index]


def in_memory(scenes: SceneSet) -> SceneSet:
    """The scenes with their tensors read into memory (numpy arrays): for small sets and for
    checking the lazy reads against the arrays they stand for."""
    return replace(scenes, features=np.asarray(scenes.features),
                   labels=np.asarray(scenes.labels))


def _read_one(folder: Path, first: int) -> tuple[dict[str, Any], dict[str, Any], Any, list]:
    """info.json, stats.json, the shards' small columns and their row groups (numbered from
    scene ``first``)."""
    try:
        info = read_info(folder)
        stats = read_stats(folder, info)
        if info["format"] != FORMAT or info["version"] != VERSION:
            return info, stats, None, []
        table, groups = open_shards(folder, info, first)
    except OffroadDataError as err:
        raise OffroadIrlError(str(err)) from err
    return info, stats, table, groups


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


def load_scenes(folders: list[str | Path], *, cache_bytes: int = CACHE_BYTES) -> SceneSet:
    """Every scene of the datasets; they must share grid, channels, labels and lattice.

    The scenes' metadata is read here, their tensors when indexed (``shardreader``), through a
    cache of decoded row groups of at most ``cache_bytes``. The statistics are the datasets'
    stats.json, pooled (``pooled_stats``)."""
    if not folders:
        raise OffroadIrlError("no dataset given")
    first: dict[str, Any] | None = None
    ids, paths, starts, goals, splits, behaviors, tags, stat_parts, groups = (
        [] for _ in range(9))
    for folder in map(Path, folders):
        info, stats, table, more = _read_one(folder, len(ids))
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
        groups += more
        for rec in table.select(["lattice_path", "start", "goal"]).to_pylist():
            paths.append(np.array([[s["row"], s["col"], s["orientation"]]
                                   for s in rec["lattice_path"]], np.int64))
            starts.append([rec["start"]["row"], rec["start"]["col"], rec["start"]["orientation"]])
            goals.append([rec["goal"]["row"], rec["goal"]["col"]])
        splits += table.column("split").to_pylist()
        behaviors += table.column("behavior").to_pylist()
        tags += [list(t) for t in table.column("tags").to_pylist()]
    assert first is not None
    if len(set(ids)) != len(ids):
        raise OffroadIrlError("scene ids repeat across the datasets given")
    grid = (first["grid"]["height"], first["grid"]["width"])
    reader = ShardReader(groups, ids, {
        "features": ((len(first["channels"]), *grid), np.dtype(np.float32)),
        "labels": ((len(first["labels"]), *grid), np.dtype(np.uint8))}, cache_bytes=cache_bytes)
    every = np.arange(len(ids))
    return SceneSet(ids, SceneArray(reader, "features", every),
                    SceneArray(reader, "labels", every), paths, np.array(starts, np.int64),
                    np.array(goals, np.int64), splits, behaviors, tags, list(first["channels"]),
                    list(first["labels"]), Lattice.from_dict(first["lattice"]),
                    float(first["grid"]["resolution"]), pooled_stats(stat_parts),
                    {"format": first["format"], "version": CONTENT_VERSION,
                     "storage_version": first["version"], "grid": first["grid"]})
