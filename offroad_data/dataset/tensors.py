"""The tensor columns of the shards (``features``, ``labels``): one (C, H, W) array a row.

Storage (dataset format version 2) is the one Hugging Face ``datasets`` writes for an
``Array3D`` feature, read from its source (``datasets/features/features.py``, 5.2): a column
of nested lists ``list<list<list<T>>>`` (C lists of H lists of W values, T float32 or uint8),
whose field metadata names HF's extension type (``ARROW:extension:name`` =
``datasets.features.features.Array3DExtensionType``, ``ARROW:extension:metadata`` =
``[[C, H, W], "float32"]``), and the schema metadata key ``huggingface`` describing the
features (``{"info": {"features": {"features": {"shape": [C, H, W], "dtype": "float32",
"_type": "Array3D"}, ...}}}``). Readers that do not know the extension (pyarrow, pandas,
DuckDB, Polars) read plain nested lists; HF datasets reads Array3D features with their
dtype and shape. Writing it needs no HF import: an extension type is field metadata in
Arrow's format. Version 1 used Arrow's ``fixed_shape_tensor`` extension, which HF refuses.

``tensor_numpy`` gives a table's column back as one (S, C, H, W) array without copying the
values (one copy where the table has several chunks), whichever of the storages it holds.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import pyarrow as pa

from offroad_data.errors import OffroadDataError

HF_ARRAY3D = "datasets.features.features.Array3DExtensionType"
EXT_NAME, EXT_META = b"ARROW:extension:name", b"ARROW:extension:metadata"
DTYPES = {"float32": pa.float32(), "uint8": pa.uint8()}


def tensor_field(name: str, dtype: str, shape: Sequence[int]) -> pa.Field:
    """The Arrow field of a (C, H, W) tensor column of ``dtype`` ('float32' or 'uint8')."""
    if len(shape) != 3:
        raise ValueError(f"{name}: a tensor column holds (C, H, W) arrays, got shape {shape}")
    value = DTYPES[dtype]
    meta = {EXT_NAME: HF_ARRAY3D.encode(),
            EXT_META: json.dumps([[int(d) for d in shape], dtype]).encode()}
    return pa.field(name, pa.list_(pa.list_(pa.list_(value))), metadata=meta)


def hf_metadata(fields: Sequence[pa.Field]) -> dict[bytes, bytes]:
    """The schema metadata from which HF datasets takes the tensor columns' Array3D features
    (it infers the other columns from their Arrow types)."""
    features = {}
    for f in fields:
        shape, dtype = json.loads(f.metadata[EXT_META])
        features[f.name] = {"shape": shape, "dtype": dtype, "_type": "Array3D"}
    return {b"huggingface": json.dumps({"info": {"features": features}}).encode()}


def tensor_array(values: np.ndarray) -> pa.Array:
    """An (S, C, H, W) array as the column's nested lists; the values are not copied when
    ``values`` is C-contiguous."""
    values = np.ascontiguousarray(values)
    if values.ndim != 4:
        raise ValueError(f"a tensor column takes an (S, C, H, W) array, got shape {values.shape}")
    if values.size >= 2**31:
        raise ValueError(f"{values.size} values are too many for one shard (int32 offsets); "
                         "write smaller shards")
    arr = pa.array(values.reshape(-1))
    n = values.size
    for d in reversed(values.shape[1:]):
        n //= d
        arr = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * d), arr)
    return arr


def tensor_shape(field: pa.Field) -> tuple[int, ...] | None:
    """The (C, H, W) a tensor column declares, in any of the storages; None if it declares
    none (nested lists whose extension metadata a writer dropped)."""
    t = field.type
    if isinstance(t, pa.BaseExtensionType) and hasattr(t, "shape"):  # v1 tensor, or HF's type
        return tuple(int(d) for d in t.shape)
    meta = field.metadata or {}
    if meta.get(EXT_NAME) == HF_ARRAY3D.encode():
        return tuple(int(d) for d in json.loads(meta[EXT_META])[0])
    return None


def storage_type(t: pa.DataType) -> pa.DataType:
    """``t`` without its extension type (HF's Array3D type where ``datasets`` is imported)."""
    return t.storage_type if isinstance(t, pa.BaseExtensionType) else t


def same_schema(actual: pa.Schema, expected: pa.Schema) -> bool:
    """Whether a read table's schema is ``expected``: the same columns and storage types and
    the same declared tensor shapes, whether or not HF datasets' extension is registered."""
    if actual.names != expected.names:
        return False
    for a, e in zip(actual, expected, strict=True):
        if not storage_type(a.type).equals(storage_type(e.type)):
            return False
        if tensor_shape(a) != tensor_shape(e):
            return False
    return True


def tensor_numpy(table: pa.Table, name: str) -> np.ndarray:
    """The tensor column ``name`` of a shard table as an (S, C, H, W) numpy array (float32
    for ``features``, uint8 for ``labels``), read-only and sharing the table's memory where
    the column is one chunk (one copy joins several). Reads both format versions; an
    OffroadDataError names the column when a row has another shape or a null."""
    chunks = tensor_chunks(table, name)
    if len(chunks) == 1:
        return chunks[0]
    if not chunks:
        field = table.schema.field(name)
        t = storage_type(field.type)
        while pa.types.is_list(t) or pa.types.is_large_list(t) or \
                pa.types.is_fixed_size_list(t):
            t = t.value_type
        return np.empty((0, *(tensor_shape(field) or (0, 0, 0))), t.to_pandas_dtype())
    return np.concatenate(chunks)


def tensor_chunks(table: pa.Table, name: str) -> list[np.ndarray]:
    """``tensor_numpy`` chunk by chunk: (S_k, C, H, W) arrays sharing the table's memory,
    for readers that join several tables with one copy (or none)."""
    shape = tensor_shape(table.schema.field(name))
    column = table.column(name)
    arrays = [c for c in column.chunks if len(c)] or column.chunks[:1]
    if shape is None and arrays:  # undeclared (nested lists without metadata): the first row's
        shape = _first_shape(arrays[0].storage if isinstance(arrays[0], pa.ExtensionArray)
                             else arrays[0])
    return [_chunk_numpy(c, shape, name) for c in arrays]


def _chunk_numpy(arr: pa.Array, shape: tuple[int, ...], name: str) -> np.ndarray:
    if isinstance(arr.type, pa.FixedShapeTensorType):  # format version 1
        return arr.to_numpy_ndarray()
    if isinstance(arr, pa.ExtensionArray):  # HF's Array3D, where datasets is imported
        arr = arr.storage
    for d in shape:
        t = arr.type
        if arr.null_count:
            raise OffroadDataError(f"column {name}: null entries where (C, H, W) = {shape} "
                                   "arrays belong")
        if pa.types.is_fixed_size_list(t):
            ok = t.list_size == d
        elif pa.types.is_list(t) or pa.types.is_large_list(t):
            ok = bool((np.diff(arr.offsets.to_numpy()) == d).all())
        else:
            ok = False
        if not ok:
            raise OffroadDataError(f"column {name}: rows that are not (C, H, W) = {shape} "
                                   f"arrays (type {arr.type})")
        arr = arr.flatten()
    try:
        values = arr.to_numpy(zero_copy_only=True)
    except pa.ArrowException as err:
        raise OffroadDataError(f"column {name}: values that are not plain numbers "
                               f"({err})") from err
    return values.reshape(-1, *shape)


def _first_shape(arr: pa.Array) -> tuple[int, ...]:
    shape = []
    first = arr.slice(0, 1)
    while len(first) and isinstance(first, (pa.ListArray, pa.LargeListArray,
                                            pa.FixedSizeListArray)):
        first = first.flatten()
        shape.append(len(first))
    return tuple(shape[:1] + [b // a for a, b in zip(shape, shape[1:], strict=False)])
