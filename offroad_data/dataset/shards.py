"""The dataset on disk: Parquet shards of scenes, info.json and stats.json.

Layout (names fixed here once):

    info.json            format, version, grid, channels, labels, lattice, counts, provenance
    stats.json           per-channel mean and std over the training split
    data/shard-00000.parquet ...

One row is one scene. Tensors use Arrow's fixed-shape tensor extension type, so pandas,
DuckDB, Polars and Hugging Face datasets read the files as they are. Every shard is written
under a temporary name and renamed; info.json is written last, so a folder without it is not
a dataset (and never looks like a whole one).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

import schemas
from offroad_data import __version__
from offroad_data.atomic import atomic_path, atomic_write, staged
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice

INFO = "info.json"
STATS = "stats.json"
DATA = "data"
SHARD = "shard-{:05d}.parquet"
FORMAT = "offroad-scenes"
VERSION = 1


@dataclass(frozen=True)
class SceneRow:
    """A scene as stored: the arrays and the metadata of one row."""

    scene_id: str
    source: str
    behavior: str
    derived_from: str | None
    tags: list[str]
    split: str
    t_start_ns: int
    t_end_ns: int
    features: np.ndarray  # (C, H, W) float32
    labels: np.ndarray  # (L, H, W) uint8
    T_world_grid: np.ndarray  # (3, 3)
    z_ref: float
    trajectory: np.ndarray  # (K, 3) col, row, t
    lattice_path: np.ndarray  # (P, 3) row, col, orientation
    start: tuple[int, int, int]
    goal: tuple[int, int]
    quality: dict[str, float]


QUALITY_FIELDS = ("registration_rmse_m", "observed_fraction", "lattice_fit_mean_cells",
                  "lattice_fit_max_cells", "trajectory_length_m")


def arrow_schema(channels: int, labels: int, size: int) -> pa.Schema:
    """The Arrow schema of a shard; checked against schemas/dataset.json on write and read."""
    point = pa.struct([("col", pa.float32()), ("row", pa.float32()), ("t", pa.float32())])
    state = pa.struct([("row", pa.int16()), ("col", pa.int16()), ("orientation", pa.int8())])
    return pa.schema([
        ("scene_id", pa.string()), ("source", pa.string()), ("behavior", pa.string()),
        ("derived_from", pa.string()), ("tags", pa.list_(pa.string())), ("split", pa.string()),
        ("t_start_ns", pa.int64()), ("t_end_ns", pa.int64()),
        ("features", pa.fixed_shape_tensor(pa.float32(), [channels, size, size])),
        ("labels", pa.fixed_shape_tensor(pa.uint8(), [labels, size, size])),
        ("T_world_grid", pa.list_(pa.float64(), 9)), ("z_ref", pa.float64()),
        ("trajectory", pa.list_(point)), ("lattice_path", pa.list_(state)),
        ("start", state), ("goal", pa.struct([("row", pa.int16()), ("col", pa.int16())])),
        ("quality", pa.struct([(q, pa.float64()) for q in QUALITY_FIELDS])),
    ])


def _table(rows: list[SceneRow], schema: pa.Schema) -> pa.Table:
    feats = np.stack([r.features for r in rows]).astype(np.float32)
    labs = np.stack([r.labels for r in rows]).astype(np.uint8)
    cols: dict[str, Any] = {
        "scene_id": [r.scene_id for r in rows], "source": [r.source for r in rows],
        "behavior": [r.behavior for r in rows], "derived_from": [r.derived_from for r in rows],
        "tags": [r.tags for r in rows], "split": [r.split for r in rows],
        "t_start_ns": [r.t_start_ns for r in rows], "t_end_ns": [r.t_end_ns for r in rows],
        "T_world_grid": [np.asarray(r.T_world_grid, float).ravel().tolist() for r in rows],
        "z_ref": [r.z_ref for r in rows],
        "trajectory": [[{"col": float(p[0]), "row": float(p[1]), "t": float(p[2])}
                        for p in r.trajectory] for r in rows],
        "lattice_path": [[{"row": int(s[0]), "col": int(s[1]), "orientation": int(s[2])}
                          for s in r.lattice_path] for r in rows],
        "start": [dict(zip(("row", "col", "orientation"), r.start, strict=True)) for r in rows],
        "goal": [dict(zip(("row", "col"), r.goal, strict=True)) for r in rows],
        "quality": [{q: float(r.quality.get(q, np.nan)) for q in QUALITY_FIELDS} for r in rows],
    }
    arrays = []
    for f in schema:
        if f.name == "features":
            arrays.append(pa.FixedShapeTensorArray.from_numpy_ndarray(feats))
        elif f.name == "labels":
            arrays.append(pa.FixedShapeTensorArray.from_numpy_ndarray(labs))
        else:
            arrays.append(pa.array(cols[f.name], type=f.type))
    return pa.Table.from_arrays(arrays, schema=schema)


def check_output(out: Path, overwrite: bool) -> None:
    """Refuse an output folder that holds another dataset (without overwrite) or other files."""
    out = Path(out)
    if (out / INFO).exists() and not overwrite:
        raise OffroadDataError(f"{out} already holds a dataset; pass --overwrite to replace it")
    if out.exists() and not (out / INFO).exists() and any(
            p.name not in (DATA, ".build-cache") for p in out.iterdir()):
        raise OffroadDataError(f"{out} is not empty and is not a dataset; choose another folder")


def write_dataset(out: Path, rows: list[SceneRow], *, channels: list[str], labels: list[str],
                  lattice: Lattice, resolution: float, provenance: dict[str, Any],
                  shard_size: int = 64, overwrite: bool = False) -> dict[str, Any]:
    """Write rows as shards, stats.json and (last) info.json; returns the info.

    The dataset is written into a folder beside ``out`` and swapped in when complete
    (``atomic.staged``): a write that fails leaves what ``out`` held (an older dataset
    included) as it was."""
    out = Path(out)
    check_output(out, overwrite)
    if not rows:
        raise OffroadDataError("no scenes to write")
    if not channels or not labels:
        raise OffroadDataError(f"{out}: a dataset needs at least one channel and one label "
                               f"(got {len(channels)} and {len(labels)})")
    with staged([out]) as (new,):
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
        table = _table(rows[k:k + shard_size], schema)
        path = out / DATA / SHARD.format(k // shard_size)
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp, compression="zstd")
        shards.append({"file": f"{DATA}/{path.name}", "rows": table.num_rows,
                       "sha256": hashlib.sha256(path.read_bytes()).hexdigest()})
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
    info = {
        "format": FORMAT, "version": VERSION, "tool": f"offroad-data {__version__}",
        "grid": {"height": size, "width": size, "resolution": resolution},
        "channels": channels, "labels": labels, "lattice": lattice.to_dict(),
        "counts": counts, "shards": shards, "provenance": provenance,
    }
    schemas.check("dataset", info, str(where / INFO))
    atomic_write(out / INFO, json.dumps(info, indent=2) + "\n")
    return info


def is_dataset(path: Path) -> bool:
    """Whether ``path`` is a dataset folder (or an unfinished one: ``data/`` without info)."""
    path = Path(path)
    return (path / INFO).exists() or (path.is_dir() and (path / DATA).is_dir())


def read_info(folder: Path) -> dict[str, Any]:
    """info.json of a dataset folder, checked; a clear error when the folder is not one."""
    folder = Path(folder)
    path = folder / INFO
    if not path.exists():
        raise OffroadDataError(f"{folder} is not a dataset (no {INFO}; an unfinished build "
                               "leaves none)")
    try:
        info = json.loads(path.read_text())
        schemas.check("dataset", info, str(path))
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
    path = folder / STATS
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
    """All shards of a dataset as one Arrow table, each shard's checksum, row count and
    schema checked against info.json."""
    info = read_info(folder)
    expected = arrow_schema(len(info["channels"]), len(info["labels"]), info["grid"]["height"])
    tables = []
    for shard in info["shards"]:
        path = Path(folder) / shard["file"]
        if not path.exists():
            raise OffroadDataError(f"{path} is missing (listed in {INFO})")
        data = path.read_bytes()
        if hashlib.sha256(data).hexdigest() != shard["sha256"]:
            raise OffroadDataError(f"{path}: sha256 differs from {INFO}: the shard changed "
                                   "or belongs to another dataset (offroad-data validate)")
        try:
            table = pq.read_table(pa.BufferReader(data))
        except (OSError, pa.ArrowException) as err:
            raise OffroadDataError(f"{path}: not a readable Parquet shard ({err})") from err
        if table.num_rows != shard["rows"]:
            raise OffroadDataError(f"{path}: {table.num_rows} rows, {INFO} says {shard['rows']}")
        if not table.schema.equals(expected, check_metadata=False):
            raise OffroadDataError(f"{path}: its schema differs from the dataset's "
                                   f"({len(info['channels'])} channels, {len(info['labels'])} "
                                   "labels); the shard was written by another build")
        tables.append(table)
    return pa.concat_tables(tables)


def read_rows(folder: Path) -> list[SceneRow]:
    """Every scene of a dataset as a SceneRow (the inverse of write_dataset's rows)."""
    return rows_of_table(read_scenes(folder))


def write_rows_file(path: Path, rows: list[SceneRow], channels: int, labels: int) -> None:
    """Rows as one Parquet file with the shards' schema (the build's resume cache), written
    atomically; ``read_rows_file`` reads them back as a dataset's shards would give them."""
    size = rows[0].features.shape[-1] if rows else 1
    table = _table(rows, arrow_schema(channels, labels, size)) if rows else \
        arrow_schema(channels, labels, size).empty_table()
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_rows_file(path: Path, channels: int, labels: int) -> list[SceneRow]:
    """The rows of ``write_rows_file``; OffroadDataError when the file does not parse or has
    another schema."""
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise OffroadDataError(f"{path}: not a readable Parquet file ({err})") from err
    if table.num_rows:
        size = table.schema.field("features").type.shape[-1]
        if not table.schema.equals(arrow_schema(channels, labels, size), check_metadata=False):
            raise OffroadDataError(f"{path}: its schema is not that of this build's scenes")
    return rows_of_table(table)


def rows_of_table(table: pa.Table) -> list[SceneRow]:
    """The rows of a table with the shards' schema."""
    if not table.num_rows:
        return []
    feats = table.column("features").combine_chunks().to_numpy_ndarray()
    labels = table.column("labels").combine_chunks().to_numpy_ndarray()
    rows = []
    for k, rec in enumerate(table.drop_columns(["features", "labels"]).to_pylist()):
        rows.append(SceneRow(
            scene_id=rec["scene_id"], source=rec["source"], behavior=rec["behavior"],
            derived_from=rec["derived_from"], tags=list(rec["tags"]), split=rec["split"],
            t_start_ns=rec["t_start_ns"], t_end_ns=rec["t_end_ns"], features=feats[k],
            labels=labels[k], T_world_grid=np.array(rec["T_world_grid"]).reshape(3, 3),
            z_ref=rec["z_ref"],
            trajectory=np.array([[p["col"], p["row"], p["t"]] for p in rec["trajectory"]],
                                np.float64).reshape(-1, 3),
            lattice_path=np.array([[s["row"], s["col"], s["orientation"]]
                                   for s in rec["lattice_path"]], np.int64).reshape(-1, 3),
            start=(rec["start"]["row"], rec["start"]["col"], rec["start"]["orientation"]),
            goal=(rec["goal"]["row"], rec["goal"]["col"]), quality=dict(rec["quality"])))
    return rows
