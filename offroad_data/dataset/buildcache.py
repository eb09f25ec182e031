"""A build's scenes on disk while it runs, one bag (or KITTI drive) at a time, and the dataset
assembled from them.

The worker that built a bag writes its scenes at once, as the shards they will be, into the
resume cache of the output folder, then a summary of them (``write_entry``):

    .build-cache/<key>-00000.parquet ...   the bag's shards, ``shard_size`` scenes each
    .build-cache/<key>.json                written last: each shard's rows and sha256, the
                                           skips, the scene counts and the features' moments

``key`` is the bag's ``build.cache_key``. An entry is complete when its JSON parses, names its
key and every shard it lists is there with its sha256 and the build's schema; anything else is
built again (``read_entry``). The driver never reads a scene back: it links each bag's shards
into the new dataset as ``data/shard-<source>-<part>.parquet`` (``shards.SOURCE_SHARD``; source:
the bag's index in ``provenance.sources``), merges the summaries in the order the bags were
given and writes stats.json and info.json last (``write_built``, through ``output.Output``).
So the dataset, its bytes and its statistics are the same whichever executor built the bags,
and memory holds one bag's scenes per worker, never the whole dataset's. An output at a URI
(``s3://...``) has the same cache and dataset, copied rather than linked (``output``).

Per-channel statistics: each bag keeps the count, mean and sum of squared deviations of every
channel's values (float64); ``Moments.merge`` combines two exactly as the pairwise update of
Chan, Golub and LeVeque (1979) does, without the cancellation of sums of squares.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from offroad_data.atomic import atomic_write
from offroad_data.dataset import shards
from offroad_data.dataset.output import Output
from offroad_data.dataset.remote import Store
from offroad_data.dataset.rows import SceneRow, arrow_schema, rows_table
from offroad_data.dataset.tensors import same_schema
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice

CACHE_VERSION = 4  # 4: a bag's own shards and its moments; 3: one rows file a bag (format 2)
PART = "{key}-{part:05d}.parquet"


@dataclass(frozen=True)
class Moments:
    """Moments of each channel's values: ``n`` values a channel, their ``mean`` and ``m2``, the
    sum of squared deviations from the mean (float64; one entry a channel)."""

    n: int
    mean: tuple[float, ...]
    m2: tuple[float, ...]

    @classmethod
    def of(cls, features: np.ndarray) -> Moments:
        """Of an (S, C, H, W) array, indexed features[scene, channel, row, col]."""
        if features.ndim != 4 or not features.shape[0]:
            raise ValueError(f"moments need a non-empty (S, C, H, W) array, got {features.shape}")
        mean, m2 = [], []
        for c in range(features.shape[1]):
            x = features[:, c].astype(np.float64)
            mu = x.mean()
            mean.append(float(mu))
            m2.append(float(np.square(x - mu).sum()))
        return cls(n=int(features[:, 0].size), mean=tuple(mean), m2=tuple(m2))

    def merge(self, other: Moments) -> Moments:
        """The moments of both sets of values (Chan et al.'s pairwise update)."""
        n = self.n + other.n
        a, b = np.array(self.mean), np.array(other.mean)
        delta = b - a
        mean = a + delta * (other.n / n)
        m2 = np.array(self.m2) + np.array(other.m2) + delta ** 2 * (self.n * other.n / n)
        return Moments(n=n, mean=tuple(map(float, mean)), m2=tuple(map(float, m2)))

    def std(self) -> np.ndarray:
        """The population standard deviation of each channel (as numpy's ``std``)."""
        return np.sqrt(np.array(self.m2) / self.n)

    def to_dict(self) -> dict[str, Any]:
        return {"n": self.n, "mean": list(self.mean), "m2": list(self.m2)}

    @classmethod
    def from_dict(cls, doc: dict[str, Any], channels: int) -> Moments:
        """Read back ``to_dict``; ValueError when a value is missing or of another shape."""
        n, mean, m2 = int(doc["n"]), tuple(map(float, doc["mean"])), tuple(map(float, doc["m2"]))
        if n < 1 or len(mean) != channels or len(m2) != channels:
            raise ValueError(f"moments of {len(mean)} channels over {n} values, {channels} wanted")
        return cls(n=n, mean=mean, m2=m2)


@dataclass(frozen=True)
class BagEntry:
    """One finished bag in the resume cache: its shards (``file`` in the cache, ``rows``,
    ``sha256``), what windowing and mapping skipped, its scenes counted by behaviour, tag and
    split, and the moments of its training scenes' features and of all its scenes' (None
    where it has none)."""

    key: str
    parts: list[dict[str, Any]]
    skipped: dict[str, int]
    ingest: dict[str, int]
    counts: dict[str, dict[str, int]]
    train: Moments | None
    every: Moments | None

    @property
    def scenes(self) -> int:
        return sum(p["rows"] for p in self.parts)


def count_rows(rows: list[SceneRow]) -> dict[str, dict[str, int]]:
    """Scenes by behaviour, tag and split, each in the order first met (as info.json lists)."""
    counts: dict[str, dict[str, int]] = {"by_behavior": {}, "by_tag": {}, "by_split": {}}
    for r in rows:
        counts["by_behavior"][r.behavior] = counts["by_behavior"].get(r.behavior, 0) + 1
        counts["by_split"][r.split] = counts["by_split"].get(r.split, 0) + 1
        for t in r.tags:
            counts["by_tag"][t] = counts["by_tag"].get(t, 0) + 1
    return counts


def write_entry(cache: Path, key: str, rows: list[SceneRow], *, channels: int, labels: int,
                size: int, shard_size: int, skipped: dict[str, int], ingest: dict[str, int],
                about: dict[str, Any]) -> BagEntry:
    """Write one bag's scenes as its shards into the cache, then (last) its summary;
    ``about`` (the bag's name and sha256) goes into the summary as it is."""
    schema = arrow_schema(channels, labels, size)
    parts = []
    for k in range(0, len(rows), shard_size):
        table = rows_table(rows[k:k + shard_size], schema)
        parts.append(shards.write_shard(cache, PART.format(key=key, part=k // shard_size),
                                        table))
    train = [r for r in rows if r.split == "train"]
    every = Moments.of(np.stack([r.features for r in rows])) if rows else None
    entry = BagEntry(key=key, parts=parts, skipped=dict(skipped), ingest=dict(ingest),
                     counts=count_rows(rows),
                     train=every if len(train) == len(rows) else
                     Moments.of(np.stack([r.features for r in train])) if train else None,
                     every=every)
    doc = {"key": key, **about, "rows": len(rows), "parts": parts, "skipped": entry.skipped,
           "ingest": entry.ingest, "counts": entry.counts,
           "moments": {name: m.to_dict() for name, m in (("train", entry.train),
                                                         ("all", entry.every)) if m is not None}}
    atomic_write(cache / f"{key}.json", json.dumps(doc) + "\n")
    return entry


def read_entry(files: Store, key: str, *, channels: int, labels: int, size: int
               ) -> BagEntry | None:
    """A finished bag's entry in the cache ``files`` (an ``Output.cache``: a local folder or
    a URI); None where it is missing, of another key, does not parse, or a shard it lists is
    missing, changed or of another schema (the bag is built again)."""
    if not files.is_file(f"{key}.json"):
        return None
    try:
        doc = json.loads(files.read_text(f"{key}.json"))
        if doc.get("key") != key:
            return None
        parts = [{"file": str(p["file"]), "rows": int(p["rows"]), "sha256": str(p["sha256"])}
                 for p in doc["parts"]]
        expected = arrow_schema(channels, labels, size)
        for p in parts:
            name = p["file"]
            if Path(name).name != name or not files.is_file(name) or \
                    files.sha256(name) != p["sha256"] or \
                    not same_schema(files.schema(name), expected):
                return None
        moments = doc["moments"]
        entry = BagEntry(
            key=key, parts=parts,
            skipped={str(k): int(v) for k, v in doc["skipped"].items()},
            ingest={str(k): int(v) for k, v in doc["ingest"].items()},
            counts={c: {str(k): int(v) for k, v in doc["counts"][c].items()}
                    for c in ("by_behavior", "by_tag", "by_split")},
            train=Moments.from_dict(moments["train"], channels) if "train" in moments else None,
            every=Moments.from_dict(moments["all"], channels) if "all" in moments else None)
    except (OSError, ValueError, TypeError, KeyError, AttributeError, pa.ArrowException):
        return None
    if entry.scenes != doc.get("rows") or (entry.every is None) != (not entry.scenes):
        return None
    return entry


def channel_stats(entries: list[BagEntry], channels: list[str]) -> dict[str, Any]:
    """stats.json's content: per-channel mean and std over the training scenes (all scenes
    where none is for training), the bags' moments merged in their order."""
    split = "train" if any(e.train is not None for e in entries) else "all"
    total: Moments | None = None
    for e in entries:
        m = e.train if split == "train" else e.every
        if m is not None:
            total = m if total is None else total.merge(m)
    if total is None:
        raise OffroadDataError("no scenes to compute the channel statistics of")
    scenes = sum(e.counts["by_split"].get("train", 0) if split == "train" else e.scenes
                 for e in entries)
    std = total.std()
    return {"split": split, "scenes": scenes,
            "channels": {c: {"mean": total.mean[i], "std": float(std[i])}
                         for i, c in enumerate(channels)}}


def write_built(out: Output, entries: list[BagEntry], *, channels: list[str],
                labels: list[str], lattice: Lattice, size: int, resolution: float,
                provenance: dict[str, Any]) -> dict[str, Any]:
    """The dataset of the bags' entries (in the order of ``provenance.sources``) from the
    resume cache of ``out``: their shards moved in, then stats.json, the card and info.json
    (``Output.write``: a folder replaced whole when complete, a URI's files copied in place);
    returns the info. A failure leaves a folder as it was, resume cache included."""
    counts: dict[str, Any] = {"scenes": sum(e.scenes for e in entries), "by_behavior": {},
                              "by_tag": {}, "by_split": {}}
    for e in entries:
        for what, by in e.counts.items():
            for k, n in by.items():
                counts[what][k] = counts[what].get(k, 0) + n
    moved = [(p["file"], f"{shards.DATA}/{shards.SOURCE_SHARD.format(source, part)}", p)
             for source, e in enumerate(entries) for part, p in enumerate(e.parts)]
    listed = [{"file": dst, "rows": p["rows"], "sha256": p["sha256"]} for _, dst, p in moved]

    def write_rest(new: Path) -> dict[str, Any]:
        atomic_write(new / shards.STATS,
                     json.dumps(channel_stats(entries, channels), indent=2) + "\n")
        return shards.write_info(new, size=size, resolution=resolution, channels=channels,
                                 labels=labels, lattice=lattice, counts=counts, shards=listed,
                                 provenance=provenance, where=Path(str(out)))

    return out.write([(src, dst) for src, dst, _ in moved], write_rest)
