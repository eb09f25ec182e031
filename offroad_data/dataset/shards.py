"""The dataset on disk: Parquet shards of scenes, info.json and stats.json.

Layout (names fixed here once):

    info.json            format, version, grid, channels, labels, lattice, counts, provenance
    stats.json           per-channel mean and std over the training split
    data/shard-00000.parquet ...        written by synth and split: numbered in order
    data/shard-00000-00000.parquet ...  written by build: shard-<source>-<part>, the scenes of
                                        the bag (or KITTI drive) provenance.sources[source]
                                        (a shard never holds two bags'), in parts of
                                        shard_size scenes (``buildcache``)

info.json lists the shards in the order of their scenes (upgrade keeps their names);
readers follow that list.
One row is one scene. Tensors are stored as Hugging Face datasets stores Array3D (nested
lists, ``tensors``), so pyarrow, pandas, DuckDB, Polars and HF datasets read the files as they
are; ``tensor_numpy`` gives a column as an (S, C, H, W) array. Every shard is written under a
temporary name and renamed; info.json is written last, so a folder without it is not a
dataset (and never looks like a whole one).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

import schemas
from offroad_data import __version__
from offroad_data.atomic import atomic_path, atomic_write
from offroad_data.dataset.card import CARD, dataset_card
from offroad_data.dataset.output import DATA, INFO, STATS, FolderOutput
from offroad_data.dataset.rows import SceneRow, arrow_schema, rows_of_table, rows_table
from offroad_data.dataset.tensors import same_schema, tensor_numpy
from offroad_data.errors import OffroadDataError
from offroad_data.files import check_own_file
from offroad_data.lattice import Lattice

SHARD = "shard-{:05d}.parquet"
SOURCE_SHARD = "shard-{:05d}-{:05d}.parquet"  # a build's: source (bag) index, part
FORMAT = "offroad-scenes"
VERSION = 2  # 2: tensors as HF datasets' Array3D (nested lists); 1: Arrow fixed_shape_tensor
OLD_VERSIONS = (1,)  # read by offroad-data upgrade only
# What the values mean (columns, channels, units): version 2 changed only how the tensors are
# laid out, so a cost function trained on a version 1 dataset fits it upgraded. Checkpoints
# record this number; bump it with a change of content, not of storage.
CONTENT_VERSION = 1


def write_dataset(out: Path, rows: list[SceneRow], *, channels: list[str], labels: list[str],
                  lattice: Lattice, resolution: float, provenance: dict[str, Any],
                  shard_size: int = 64, overwrite: bool = False) -> dict[str, Any]:
    """Write rows as shards, stats.json and (last) info.json; returns the info.

    The dataset is written into a folder beside ``out`` and swapped in when complete
    (``output.FolderOutput.replacing``): a write that fails leaves what ``out`` held (an
    older dataset included) as it was."""
    out = Path(out)
    dest = FolderOutput(out)
    dest.check(overwrite)
    if not rows:
        raise OffroadDataError("no scenes to write")
    if not channels or not labels:
        raise OffroadDataError(f"{out}: a dataset needs at least one channel and one label "
                               f"(got {len(channels)} and {len(labels)})")
    with dest.replacing() as (new,):
        return _write_into(new, rows, channels=channels, labels=labels, lattice=lattice,
                           resolution=resolution, provenance=provenance,
                           shard_size=shard_size, where=out)


def _write_into(out: Path, rows: list[SceneRow], *, channels: list[str], labels: list[str],
                lattice: Lattice, resolution: float, provenance: dict[str, Any],
                shard_size: int, where: Path) -> dict[str, Any]:
    size = rows[0].features.shape[-1]
    schema = arrow_schema(len(channels), len(labels), size)
    (out / DATA).mkdir(parents=True, exist_ok=True)
    shards = []
    for k in range(0, len(rows), shard_size):
        table = rows_table(rows[k:k + shard_size], schema)
        shards.append(write_shard(out, f"{DATA}/{SHARD.format(k // shard_size)}", table))
    train = [r for r in rows if r.split == "train"] or rows
    feats = np.stack([r.features for r in train]).astype(np.float64)
    stats = {"split": "train" if any(r.split == "train" for r in rows) else "all",
             "scenes": len(train),
             "channels": {c: {"mean": float(feats[:, i].mean()), "std": float(feats[:, i].std())}
                          for i, c in enumerate(channels)}}
    atomic_write(out / STATS, json.dumps(stats, indent=2) + "\n")
    counts: dict[str, Any] = {"scenes": len(rows), "by_behavior": {}, "by_tag": {},
                              "by_split": {}}
    for r in rows:
        counts["by_behavior"][r.behavior] = counts["by_behavior"].get(r.behavior, 0) + 1
        counts["by_split"][r.split] = counts["by_split"].get(r.split, 0) + 1
        for t in r.tags:
            counts["by_tag"][t] = counts["by_tag"].get(t, 0) + 1
    return write_info(out, size=size, resolution=resolution, channels=channels, labels=labels,
                      lattice=lattice, counts=counts, shards=shards, provenance=provenance,
                      where=where)


def write_info(out: Path, *, size: int, resolution: float, channels: list[str],
               labels: list[str], lattice: Lattice, counts: dict[str, Any],
               shards: list[dict[str, Any]], provenance: dict[str, Any],
               where: Path) -> dict[str, Any]:
    """info.json into ``out`` (a dataset's shards and stats.json already there), checked
    against the schema as ``where``'s, after the dataset card made from it (``card``);
    returns it."""
    info = {
        "format": FORMAT, "version": VERSION, "tool": f"offroad-data {__version__}",
        "grid": {"height": size, "width": size, "resolution": resolution},
        "channels": channels, "labels": labels, "lattice": lattice.to_dict(),
        "counts": counts, "shards": shards, "provenance": provenance,
    }
    schemas.check("dataset", info, str(where / INFO))
    atomic_write(out / CARD, dataset_card(info))
    atomic_write(out / INFO, json.dumps(info, indent=2) + "\n")
    return info


def write_shard(folder: Path, file: str, table: pa.Table) -> dict[str, Any]:
    """Write one shard atomically; returns its entry in info.json (file, rows, sha256)."""
    path = Path(folder) / file
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        # row groups of 8 scenes: a reader of a few scenes decodes 8, not the shard's 64
        # (offroad_irl.shardreader); no dictionary: without it the sample bag's shard is 30 % smaller
        pq.write_table(table, tmp, compression="zstd", row_group_size=8, use_dictionary=False)
    return {"file": file, "rows": table.num_rows,
            "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def is_dataset(path: Path) -> bool:
    """Whether ``path`` is a dataset folder (or an unfinished one: ``data/`` without info)."""
    path = Path(path)
    return (path / INFO).exists() or (path.is_dir() and (path / DATA).is_dir())


def refuse_uri(path: str | Path) -> None:
    """Refuse a URI (or a URI a path option has made ``s3:/...``) where a folder is read:
    only ``build --out`` writes to one (``remote``)."""
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]+:/", str(path)) and not Path(path).exists():
        raise OffroadDataError(f"{path}: a URI; datasets and runs are read from folders: copy "
                               "it down (pyarrow.fs.copy_files(URI, FOLDER)) or mount the "
                               "bucket")


def read_info(folder: Path, *, old_versions: bool = False) -> dict[str, Any]:
    """info.json of a dataset folder, checked; a clear error when the folder is not one or
    is of an older format version (``old_versions``: accept those, for ``upgrade``)."""
    folder = Path(folder)
    path = folder / INFO
    if not path.exists():
        refuse_uri(folder)
        raise OffroadDataError(f"{folder} is not a dataset (no {INFO}; an unfinished build "
                               "leaves none)")
    check_own_file(path, "dataset file")
    try:
        info = json.loads(path.read_text())
        old = isinstance(info, dict) and info.get("format") == FORMAT \
            and info.get("version") in OLD_VERSIONS
        if old and not old_versions:
            raise OffroadDataError(
                f"{folder}: dataset format version {info['version']} (tensors as Arrow "
                f"fixed_shape_tensor, which Hugging Face datasets cannot read); this toolkit "
                f"reads version {VERSION}. Rewrite it with: offroad-data upgrade {folder} "
                "--out NEW_FOLDER")
        schemas.check("dataset", {**info, "version": VERSION} if old else info, str(path))
    except (ValueError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise OffroadDataError(f"bad dataset {path}: {err}") from err
    try:
        Lattice.from_dict(info["lattice"]).builtin()
    except (ValueError, KeyError, TypeError) as err:
        raise OffroadDataError(f"bad dataset {path}: lattice: {err}") from err
    if not info["shards"]:
        raise OffroadDataError(f"bad dataset {path}: it lists no shards")
    if not (folder / STATS).is_file():
        raise OffroadDataError(f"bad dataset {folder}: {STATS} is missing (a build writes it "
                               f"before {INFO})")
    for k, shard in enumerate(info["shards"]):
        if not (isinstance(shard, dict) and {"file", "rows", "sha256"} <= shard.keys()
                and isinstance(shard["rows"], int)):
            raise OffroadDataError(f"bad dataset {path}: shards[{k}] needs a file, a row count "
                                   "and a sha256")
    for key in ("channels", "labels"):
        names = info[key]
        if not (isinstance(names, list) and names and all(isinstance(n, str) and n for n in names)
                and len(set(names)) == len(names)):
            raise OffroadDataError(f"bad dataset {path}: {key} must be distinct, non-empty "
                                   f"names, got {names!r}")
    total = sum(s["rows"] for s in info["shards"])
    if total != info["counts"]["scenes"]:
        raise OffroadDataError(f"bad dataset {path}: its shards list {total} rows, its counts "
                               f"{info['counts']['scenes']} scenes")
    read_stats(folder, info)
    return info


def read_stats(folder: Path, info: dict[str, Any] | None = None) -> dict[str, Any]:
    """stats.json of a dataset, checked: its channels are info.json's, by name and in order
    (the network normalises channel k by entry k), each with a finite mean and std >= 0."""
    folder = Path(folder)
    info = read_info(folder) if info is None else info
    path = check_own_file(folder / STATS, "dataset file")
    try:
        stats = json.loads(path.read_text())
        chans = stats["channels"]
        names = list(chans)
        values = [(float(chans[c]["mean"]), float(chans[c]["std"])) for c in names]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise OffroadDataError(f"bad dataset {path}: unreadable channel statistics "
                               f"({type(err).__name__}: {err})") from err
    if names != list(info["channels"]):
        raise OffroadDataError(f"bad dataset {path}: its channels {names} are not info.json's "
                               f"{info['channels']} (in that order)")
    for c, (mean, std) in zip(names, values, strict=True):
        if not (math.isfinite(mean) and math.isfinite(std) and std >= 0):
            raise OffroadDataError(f"bad dataset {path}: channel {c}: mean {mean}, std {std}")
    return stats


def read_scenes(folder: Path) -> pa.Table:
    """All shards of a dataset as one Arrow table, each shard's checksum, row count, schema
    and tensor shapes checked against info.json. Shards are read side by side (Parquet
    decoding and sha256 release the GIL); the first failing shard, in order, is reported."""
    info = read_info(folder)
    expected = arrow_schema(len(info["channels"]), len(info["labels"]), info["grid"]["height"])

    def one(shard: dict[str, Any]) -> pa.Table:
        table = read_shard(folder, shard, expected, info)
        try:  # the rows' shapes; no copy, so it costs little
            tensor_numpy(table, "features"), tensor_numpy(table, "labels")
        except OffroadDataError as err:
            raise OffroadDataError(f"{Path(folder) / shard['file']}: {err}") from err
        return table

    workers = min(len(info["shards"]), os.cpu_count() or 1)
    if workers == 1:
        return pa.concat_tables([one(s) for s in info["shards"]])
    with ThreadPoolExecutor(workers) as pool:
        return pa.concat_tables(list(pool.map(one, info["shards"])))


def read_shard(folder: Path, shard: dict[str, Any], expected: pa.Schema,
               info: dict[str, Any]) -> pa.Table:
    """One shard of info.json's list, its checksum, row count and schema checked."""
    path = check_shard_file(Path(folder) / shard["file"])
    data = read_arrow_buffer(path)
    check_shard_digest(path, hashlib.sha256(data).hexdigest(), shard)
    try:
        table = pq.read_table(pa.BufferReader(data))
    except (OSError, pa.ArrowException) as err:
        raise unreadable_shard(path, err) from err
    check_shard_rows(path, table.num_rows, shard)
    check_shard_schema(path, table.schema, expected, info)
    return table


# The checks of a shard against its entry in info.json, for every reader of the shards
# (``read_shard``, and ``offroad_irl.shardreader``, which reads a shard's footer and row groups)
def check_shard_digest(path: Path, sha256: str, shard: dict[str, Any]) -> None:
    if sha256 != shard["sha256"]:
        raise OffroadDataError(f"{path}: sha256 differs from {INFO}: the shard changed "
                               "or belongs to another dataset (offroad-data validate)")


def unreadable_shard(path: Path, err: Exception) -> OffroadDataError:
    return OffroadDataError(f"{path}: not a readable Parquet shard ({err})")


def check_shard_rows(path: Path, rows: int, shard: dict[str, Any]) -> None:
    if rows != shard["rows"]:
        raise OffroadDataError(f"{path}: {rows} rows, {INFO} says {shard['rows']}")


def check_shard_schema(path: Path, schema: pa.Schema, expected: pa.Schema,
                       info: dict[str, Any]) -> None:
    if not same_schema(schema, expected):
        raise OffroadDataError(f"{path}: its schema differs from the dataset's "
                               f"({len(info['channels'])} channels, {len(info['labels'])} "
                               "labels); the shard was written by another build")


def check_shard_file(path: Path) -> Path:
    """A shard info.json lists: present, a regular file, and not a symbolic link (a dataset
    holds its own files); OffroadDataError naming it otherwise."""
    if not os.path.lexists(path):
        raise OffroadDataError(f"{path} is missing (listed in {INFO})")
    return check_own_file(path, "shard")


def read_arrow_buffer(path: Path) -> pa.Buffer:
    """A file's bytes in memory that Arrow owns, to hash and then parse without a second read.

    Never a Python ``bytes``: Parquet's reader threads keep slices of the buffer they read
    and may drop the last one after the call returns. Dropping a Python object needs the
    GIL, and a native thread that asks for it while the interpreter shuts down is ended by
    pthread_exit, which aborts the process ("terminate called without an active exception",
    exit 134) after the command has done its work. An Arrow-allocated buffer is freed
    without the GIL (tests/test_clean_exit.py)."""
    with pa.OSFile(str(path)) as f:
        return f.read_buffer()


def read_rows(folder: Path) -> list[SceneRow]:
    """Every scene of a dataset as a SceneRow (the inverse of write_dataset's rows)."""
    return rows_of_table(read_scenes(folder))
