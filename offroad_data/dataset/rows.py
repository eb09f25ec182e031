"""A scene as stored, one Parquet row: ``SceneRow``, the shards' Arrow schema, and rows to
tables and back (``shards`` writes them as a dataset; the build's resume cache as one file).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from offroad_data.atomic import atomic_path
from offroad_data.dataset.tensors import (
    hf_metadata,
    same_schema,
    tensor_array,
    tensor_chunks,
    tensor_field,
    tensor_shape,
)
from offroad_data.errors import OffroadDataError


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
    tensors = [tensor_field("features", "float32", (channels, size, size)),
               tensor_field("labels", "uint8", (labels, size, size))]
    return pa.schema([
        ("scene_id", pa.string()), ("source", pa.string()), ("behavior", pa.string()),
        ("derived_from", pa.string()), ("tags", pa.list_(pa.string())), ("split", pa.string()),
        ("t_start_ns", pa.int64()), ("t_end_ns", pa.int64()),
        tensors[0], tensors[1],
        ("T_world_grid", pa.list_(pa.float64(), 9)), ("z_ref", pa.float64()),
        ("trajectory", pa.list_(point)), ("lattice_path", pa.list_(state)),
        ("start", state), ("goal", pa.struct([("row", pa.int16()), ("col", pa.int16())])),
        ("quality", pa.struct([(q, pa.float64()) for q in QUALITY_FIELDS])),
    ], metadata=hf_metadata(tensors))


def rows_table(rows: list[SceneRow], schema: pa.Schema) -> pa.Table:
    """The rows as one Arrow table of ``schema`` (``arrow_schema``)."""
    tensors = {"features": np.stack([r.features for r in rows]).astype(np.float32, copy=False),
               "labels": np.stack([r.labels for r in rows]).astype(np.uint8, copy=False)}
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
    arrays = [tensor_array(tensors[f.name]) if f.name in tensors
              else pa.array(cols[f.name], type=f.type) for f in schema]
    return pa.Table.from_arrays(arrays, schema=schema)


def write_rows_file(path: Path, rows: list[SceneRow], channels: int, labels: int) -> None:
    """Rows as one Parquet file with the shards' schema (the build's resume cache), written
    atomically; ``read_rows_file`` reads them back as a dataset's shards would give them."""
    size = rows[0].features.shape[-1] if rows else 1
    table = rows_table(rows, arrow_schema(channels, labels, size)) if rows else \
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
        size = (tensor_shape(table.schema.field("features")) or (0, 0, 0))[-1]
        if not same_schema(table.schema, arrow_schema(channels, labels, size)):
            raise OffroadDataError(f"{path}: its schema is not that of this build's scenes")
    return rows_of_table(table)


def rows_of_table(table: pa.Table) -> list[SceneRow]:
    """The rows of a table with the shards' schema."""
    if not table.num_rows:
        return []
    # each row's arrays are views of the table's memory (read-only), not copies
    feats, labels = ([row for chunk in tensor_chunks(table, name) for row in chunk]
                     for name in ("features", "labels"))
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
