"""Scene tensors read from the shards a batch at a time, never the whole dataset.

``SceneArray`` stands for one tensor column of some scenes (``features`` (S, C, H, W) float32,
``labels`` (S, L, H, W) uint8, as stored): indexing it along the first axis with an int, a
slice or a list of ints reads those scenes only, and ``np.asarray`` reads all of them (for
small sets). ``ShardReader`` knows each scene's shard, row group and row, decodes only the
Parquet row groups a read needs (``read_row_group(..., columns=[column])``) and keeps the
last ones decoded in a cache bounded in bytes (LRU). Taking a subset, or appending label
masks as input channels, gives another SceneArray and reads nothing.

``open_shards`` checks a dataset's shards as ``shards.read_shard`` does (present, sha256,
rows, schema), streaming each file through the hash, and reads only their small columns; a
row group's tensor shapes and the features' finiteness are checked when it is decoded.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from offroad_data.dataset.rows import arrow_schema
from offroad_data.dataset.shards import (
    check_shard_digest,
    check_shard_file,
    check_shard_rows,
    check_shard_schema,
    unreadable_shard,
)
from offroad_data.dataset.tensors import same_schema, tensor_chunks
from offroad_data.errors import OffroadDataError
from offroad_data.hashing import sha256_file
from offroad_irl.errors import OffroadIrlError

CACHE_BYTES = 256 * 2**20  # decoded row groups kept, in bytes of their arrays
META_COLUMNS = ["scene_id", "split", "behavior", "tags", "lattice_path", "start", "goal"]


@dataclass(frozen=True)
class RowGroup:
    """One Parquet row group of a shard: ``rows`` scenes, the first of them scene ``first``
    of the reader (its row in the datasets given, in order)."""

    path: Path
    index: int  # the row group's number in the file
    first: int
    rows: int
    metadata: pq.FileMetaData  # the file's footer, read once


def open_shards(folder: Path, info: dict[str, Any], first: int = 0
                ) -> tuple[pa.Table, list[RowGroup]]:
    """The small columns (``META_COLUMNS``) of a dataset's shards, in info.json's order, and
    their row groups, numbered from scene ``first``; every shard's presence, sha256, row count
    and schema checked (OffroadDataError naming the file). Shards are checked side by side."""
    folder = Path(folder)
    expected = arrow_schema(len(info["channels"]), len(info["labels"]), info["grid"]["height"])

    def one(shard: dict[str, Any]) -> tuple[pa.Table, pq.FileMetaData, Path]:
        path = check_shard_file(folder / shard["file"])
        check_shard_digest(path, sha256_file(path), shard)
        try:
            with pq.ParquetFile(path) as f:
                meta, schema = f.metadata, f.schema_arrow
                table = f.read(columns=META_COLUMNS) if same_schema(schema, expected) else None
        except (OSError, pa.ArrowException) as err:
            raise unreadable_shard(path, err) from err
        check_shard_rows(path, meta.num_rows, shard)
        check_shard_schema(path, schema, expected, info)
        return table, meta, path

    workers = min(len(info["shards"]), os.cpu_count() or 1)
    if workers == 1:
        done = [one(s) for s in info["shards"]]
    else:
        with ThreadPoolExecutor(workers) as pool:
            done = list(pool.map(one, info["shards"]))
    groups = []
    for _, meta, path in done:
        for g in range(meta.num_row_groups):
            rows = meta.row_group(g).num_rows
            if rows:
                groups.append(RowGroup(path, g, first, rows, meta))
                first += rows
    return pa.concat_tables([t for t, _, _ in done]), groups


class ShardReader:
    """The tensor columns of the scenes of some row groups, read by scene (``read``)."""

    def __init__(self, groups: list[RowGroup], ids: list[str],
                 shapes: dict[str, tuple[tuple[int, ...], np.dtype]], *,
                 cache_bytes: int = CACHE_BYTES) -> None:
        if sum(g.rows for g in groups) != len(ids):
            raise ValueError(f"{len(ids)} scene ids for row groups of "
                             f"{sum(g.rows for g in groups)} scenes")
        self.groups, self.ids, self.shapes = groups, ids, shapes
        self.cache_bytes = int(cache_bytes)
        self._group = np.repeat(np.arange(len(groups)), [g.rows for g in groups])
        self._row = np.arange(len(ids)) - np.array([g.first for g in groups],
                                                   np.int64)[self._group]
        self._cache: OrderedDict[tuple[int, str], np.ndarray] = OrderedDict()
        self._held = 0
        self.decoded = 0  # row groups decoded so far (a count for tests and benchmarks)

    def read(self, column: str, rows: np.ndarray) -> np.ndarray:
        """Scenes ``rows`` of a tensor column, (len(rows), C, H, W), a new writable array. The
        row groups it needs that are not in the cache are decoded a few at a time side by
        side (Parquet decoding releases the GIL), so that a read holds its result, the cache
        and a few groups; an error names the first group that fails, in the order needed."""
        rows = np.asarray(rows, np.int64)
        shape, dtype = self.shapes[column]
        out = np.empty((len(rows), *shape), dtype)
        groups = self._group[rows]

        def put(g: int, values: np.ndarray) -> None:
            at = np.flatnonzero(groups == g)
            out[at] = values[self._row[rows[at]]]

        missing = []
        for g in dict.fromkeys(groups.tolist()):  # each group once, in the order first needed
            values = self._cache.get((g, column))
            if values is None:
                missing.append(g)
            else:
                self._cache.move_to_end((g, column))
                put(g, values)
        workers = min(len(missing), os.cpu_count() or 1, 8)
        with ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
            for k in range(0, len(missing), max(workers, 1)):
                part = missing[k:k + workers]
                decode = (pool.map if pool is not None else map)(
                    lambda g: self._decode(g, column), part)
                for g, values in zip(part, decode, strict=True):
                    self._keep((g, column), values)
                    put(g, values)
        return out

    def _decode(self, g: int, column: str) -> np.ndarray:
        """Row group ``g``'s column, (rows, C, H, W), checked (shape; features finite)."""
        group = self.groups[g]
        shape = (group.rows, *self.shapes[column][0])
        try:
            with pq.ParquetFile(group.path, metadata=group.metadata) as f:
                table = f.read_row_group(group.index, columns=[column])
            chunks = tensor_chunks(table, column)
        except (OSError, pa.ArrowException, OffroadDataError) as err:
            raise OffroadIrlError(f"{group.path}: row group {group.index}: {err} (run "
                                  "offroad-data validate)") from err
        values = chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
        if values.shape != shape:
            raise OffroadIrlError(f"{group.path}: row group {group.index}: {column} of shape "
                                  f"{values.shape}, {shape} expected (run offroad-data validate)")
        if column == "features":
            finite = np.isfinite(values.reshape(len(values), -1)).all(1)
            if not finite.all():
                sid = self.ids[group.first + int(np.flatnonzero(~finite)[0])]
                raise OffroadIrlError(f"scene {sid} ({group.path}): features hold NaN or inf "
                                      "(run offroad-data validate)")
        return values

    def _keep(self, key: tuple[int, str], values: np.ndarray) -> None:
        """Count a decoded group and cache it, dropping the least recently used past the
        bound (a group larger than the bound is not kept)."""
        self.decoded += 1
        if values.nbytes <= self.cache_bytes:
            self._cache[key] = values
            self._held += values.nbytes
            while self._held > self.cache_bytes:
                _, old = self._cache.popitem(last=False)
                self._held -= old.nbytes


class SceneArray:
    """Scenes ``rows`` of a reader's tensor column, (S, C, H, W) as stored, read on indexing;
    ``masks``: labels appended as channels, 1.0 where the label is set, else 0.0 (features
    only). ``a[k]``, ``a[i:j]``, ``a[[i, j]]`` and ``a[index, ...rest]`` give numpy arrays."""

    ndim = 4

    def __init__(self, reader: ShardReader, column: str, rows: np.ndarray,
                 masks: tuple[int, ...] = ()) -> None:
        self.reader, self.column, self.masks = reader, column, tuple(masks)
        self.rows = np.asarray(rows, np.int64)

    @property
    def shape(self) -> tuple[int, ...]:
        c, h, w = self.reader.shapes[self.column][0]
        return (len(self.rows), c + len(self.masks), h, w)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.float32) if self.masks else np.dtype(self.reader.shapes[self.column][1])

    def __len__(self) -> int:
        return len(self.rows)

    def __repr__(self) -> str:
        return f"SceneArray({self.column}, shape={self.shape}, dtype={self.dtype})"

    def take(self, index: Sequence[int] | np.ndarray) -> SceneArray:
        """The scenes ``index`` of these (positions along the first axis), unread."""
        return SceneArray(self.reader, self.column, self.rows[np.asarray(index, np.int64)],
                          self.masks)

    def with_masks(self, labels: Sequence[int]) -> SceneArray:
        """These scenes with the label channels ``labels`` appended as 0/1 channels."""
        if self.column != "features":
            raise ValueError("label masks are appended to the features only")
        return SceneArray(self.reader, self.column, self.rows, (*self.masks, *labels))

    def __getitem__(self, key: Any) -> np.ndarray:
        if isinstance(key, tuple):  # the scenes first, then the rest on what was read
            if not key:
                return np.asarray(self)
            got = self[key[0]]
            return got[key[1:]] if isinstance(key[0], (int, np.integer)) else \
                got[(slice(None), *key[1:])]
        if isinstance(key, (int, np.integer)):
            return self._read(self.rows[[int(key)]])[0]
        if isinstance(key, slice):
            return self._read(self.rows[key])
        if key is Ellipsis:
            return np.asarray(self)
        index = np.asarray(key)
        if index.dtype != bool and not np.issubdtype(index.dtype, np.integer) and index.size:
            raise TypeError(f"scenes are indexed by int, slice or ints, not {key!r}")
        return self._read(self.rows[index.astype(np.int64) if index.dtype != bool else index])

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        out = self._read(self.rows)
        return out if dtype is None else out.astype(dtype, copy=False)

    def _read(self, rows: np.ndarray) -> np.ndarray:
        out = self.reader.read(self.column, rows)
        if not self.masks:
            return out
        labels = self.reader.read("labels", rows)
        return np.concatenate([out, (labels[:, list(self.masks)] > 0).astype(np.float32)], 1)


@contextmanager
def reading_ahead(scenes: SceneArray | np.ndarray) -> Iterator[None]:
    """While the block runs (a training step computing), decode ``scenes`` (the next batch's)
    into their reader's cache in a thread, so that the next read finds them there; joined on
    leaving, so that a reader is only ever used by one thread at a time. An error is left to
    the read that needs these scenes (it raises it, naming the scene); arrays in memory and
    empty batches are left alone."""
    if not isinstance(scenes, SceneArray) or not len(scenes):
        yield
        return

    def read() -> None:
        try:
            scenes._read(scenes.rows)
        except OffroadIrlError:
            pass

    thread = threading.Thread(target=read, name="offroad-irl-read-ahead", daemon=True)
    thread.start()
    try:
        yield
    finally:
        thread.join()
