"""``offroad-data upgrade``: a dataset of an older format version rewritten in the current one.

Version 1 -> 2 changes only how the tensors are stored (Arrow ``fixed_shape_tensor`` ->
Hugging Face datasets' Array3D nested lists, ``tensors``). Every shard is rewritten under
its own name with the same rows in the same order, every other column as it was read;
stats.json is copied byte for byte; info.json gets the new version, the shards' new sha256
and ``provenance.upgraded`` (the old version and tool). The result is written beside the
output and swapped in when complete, as every dataset write is.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa

import schemas
from offroad_data import __version__
from offroad_data.atomic import atomic_write
from offroad_data.dataset.card import CARD, dataset_card
from offroad_data.dataset.output import FolderOutput
from offroad_data.dataset.rows import arrow_schema
from offroad_data.dataset.shards import (
    INFO,
    STATS,
    VERSION,
    read_info,
    read_shard,
    write_shard,
)
from offroad_data.dataset.tensors import DTYPES, hf_metadata, tensor_array, tensor_field, tensor_numpy
from offroad_data.errors import OffroadDataError

TENSORS = {"features": "float32", "labels": "uint8"}


def v1_schema(channels: int, labels: int, size: int) -> pa.Schema:
    """The shards' Arrow schema of format version 1 (tensors as ``arrow.fixed_shape_tensor``)."""
    shapes = {"features": [channels, size, size], "labels": [labels, size, size]}
    return pa.schema([
        pa.field(f.name, pa.fixed_shape_tensor(DTYPES[TENSORS[f.name]], shapes[f.name]))
        if f.name in TENSORS else f.remove_metadata()
        for f in arrow_schema(channels, labels, size)])


def upgrade_table(table: pa.Table) -> pa.Table:
    """A version 1 shard as a version 2 one: the tensors as nested lists (values unchanged),
    every other column as it is."""
    fields, columns = [], []
    for f in table.schema:
        if f.name in TENSORS:
            values = tensor_numpy(table, f.name)
            fields.append(tensor_field(f.name, TENSORS[f.name], values.shape[1:]))
            columns.append(tensor_array(values))
        else:
            fields.append(f)
            columns.append(table.column(f.name))
    schema = pa.schema(fields, metadata=hf_metadata([f for f in fields if f.name in TENSORS]))
    return pa.Table.from_arrays(columns, schema=schema)


def upgrade_dataset(src: Path, out: Path, *, overwrite: bool = False) -> dict[str, Any]:
    """Rewrite the dataset ``src`` (format version 1) into ``out`` in the current version;
    returns a summary (versions, scenes, shards). ``out`` may be ``src`` with ``overwrite``."""
    src, out = Path(src), Path(out)
    info = read_info(src, old_versions=True)
    if info["version"] == VERSION:
        raise OffroadDataError(f"{src} is already format version {VERSION}: nothing to upgrade")
    output = FolderOutput(out)
    output.check(overwrite)
    expected = v1_schema(len(info["channels"]), len(info["labels"]), info["grid"]["height"])
    with output.lock(), output.replacing() as (new,):
        shards = []
        for shard in info["shards"]:
            table = upgrade_table(read_shard(src, shard, expected, info))
            shards.append(write_shard(new, shard["file"], table))
        atomic_write(new / STATS, (src / STATS).read_bytes())
        upgraded = {**info, "version": VERSION, "tool": f"offroad-data {__version__}",
                    "shards": shards,
                    "provenance": {**info["provenance"], "upgraded": {
                        "from_version": info["version"], "tool": info["tool"]}}}
        schemas.check("dataset", upgraded, str(out / INFO))
        atomic_write(new / CARD, dataset_card(upgraded))
        atomic_write(new / INFO, json.dumps(upgraded, indent=2) + "\n")
    return {"src": str(src), "out": str(out), "from_version": info["version"],
            "version": VERSION, "scenes": info["counts"]["scenes"], "shards": len(shards)}
