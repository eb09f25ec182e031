"""Every reader of the ecosystem opens the shards as they are (docs/dataset.md, "Readers"):
pandas, DuckDB, Polars and Hugging Face datasets (non-streaming and streaming) give the values
of the project's own reader; a dataset of format version 1 is refused with a message naming
the folder and `offroad-data upgrade` rewrites it with every value unchanged.

All of them are in the ``dev`` extras, so none is skipped. The HF tests come last: importing
``datasets`` registers its Array3D extension type in pyarrow, after which pyarrow (and pandas
through it) read the tensor columns as that type."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.data import main
from conftest import REPO
from offroad_data.dataset.shards import read_info, read_scenes, tensor_numpy
from offroad_data.dataset.tensors import tensor_array, tensor_field
from offroad_data.errors import OffroadDataError

GOLDEN = REPO / "tests" / "golden"


@pytest.fixture(scope="module")
def built(sample_shards):
    """The sample bag's dataset (``offroad-data build``): its shard files, the project's
    table and its (S, C, H, W) features and (S, L, H, W) labels."""
    info = read_info(sample_shards)
    table = read_scenes(sample_shards)
    files = [str(sample_shards / s["file"]) for s in info["shards"]]
    return files, table, tensor_numpy(table, "features"), tensor_numpy(table, "labels")


def _nested(v) -> np.ndarray:
    """A pandas cell (nested object arrays, or one array) as one numpy array."""
    v = np.asarray(v)
    return np.stack([_nested(x) for x in v]) if v.dtype == object else v


def test_tensor_columns_round_trip_without_copying_and_refuse_ragged_rows():
    values = np.arange(2 * 3 * 4 * 5, dtype=np.float32).reshape(2, 3, 4, 5)
    field = tensor_field("features", "float32", (3, 4, 5))
    table = pa.table([tensor_array(values)], schema=pa.schema([field]))
    back = tensor_numpy(table, "features")
    assert back.shape == (2, 3, 4, 5) and np.shares_memory(back, values)
    np.testing.assert_array_equal(tensor_numpy(table.slice(1), "features"), values[1:])
    ragged = pa.array([[[[1.0] * 5] * 4] * 3, [[[1.0] * 4] * 5] * 3], field.type)
    with pytest.raises(OffroadDataError, match=r"column features: rows that are not"):
        tensor_numpy(pa.table([ragged], schema=pa.schema([field])), "features")


def test_pandas_reads_the_projects_values(built):
    import pandas as pd

    files, table, feats, labels = built
    df = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
    assert df["scene_id"].tolist() == table.column("scene_id").to_pylist()
    np.testing.assert_array_equal(np.stack([_nested(v) for v in df["features"]]), feats)
    np.testing.assert_array_equal(np.stack([_nested(v) for v in df["labels"]]), labels)


def test_duckdb_reads_the_tensors_as_nested_lists(built):
    import duckdb

    files, table, feats, _ = built
    rel = duckdb.sql(f"SELECT scene_id, len(features) AS c, len(features[1]) AS h, "
                     f"features[1][51][46] AS v FROM read_parquet({files!r})")
    rows = rel.fetchall()
    assert [r[0] for r in rows] == table.column("scene_id").to_pylist()
    assert {(r[1], r[2]) for r in rows} == {feats.shape[1:3]}
    np.testing.assert_array_equal([r[3] for r in rows], feats[:, 0, 50, 45])  # 1-based
    rel = duckdb.sql(f"SELECT features FROM read_parquet({files!r})")
    arrow = getattr(rel, "to_arrow_table", None) or rel.fetch_arrow_table
    np.testing.assert_array_equal(tensor_numpy(arrow(), "features"), feats)


def test_polars_reads_the_projects_values(built):
    import polars as pl

    files, table, feats, _ = built
    df = pl.read_parquet(files)
    assert df["scene_id"].to_list() == table.column("scene_id").to_pylist()
    s = df["features"]
    if isinstance(s.dtype, getattr(pl, "Extension", ())):  # Polars 2 keeps HF's type name
        s = s.ext.storage()
    got = s.cast(pl.Array(pl.Float32, feats.shape[1:])).to_numpy()
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, feats)


def test_a_version_1_dataset_is_refused_naming_the_folder_and_the_upgrade():
    old = GOLDEN / "scenes-v1"
    r = CliRunner().invoke(main, ["validate", str(old)])
    assert r.exit_code == 1
    assert f"{old}: dataset format version 1" in r.output
    assert f"offroad-data upgrade {old} --out" in r.output
    from offroad_irl.data import load_scenes
    from offroad_irl.errors import OffroadIrlError

    with pytest.raises(OffroadIrlError, match="format version 1.*offroad-data upgrade"):
        load_scenes([old])


def test_upgrade_rewrites_a_version_1_dataset_with_the_same_values(tmp_path):
    old, out = GOLDEN / "scenes-v1", tmp_path / "up"
    r = CliRunner().invoke(main, ["upgrade", str(old), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "format version 1" in r.output and "2 scenes in 1 shard(s)" in r.output
    r = CliRunner().invoke(main, ["validate", str(out)])
    assert r.exit_code == 0, r.output
    before = pq.read_table(old / "data" / "shard-00000.parquet")  # fixed_shape_tensor
    after = read_scenes(out)
    assert after.column("scene_id").to_pylist() == ["golden-0000", "golden-0001"]
    for name in ("features", "labels"):
        want = before.column(name).combine_chunks().to_numpy_ndarray()
        got = tensor_numpy(after, name)
        assert got.dtype == want.dtype and want.shape == (2, 7 if name == "features" else 3,
                                                          100, 100)
        np.testing.assert_array_equal(got, want)
    rest = [c for c in before.column_names if c not in ("features", "labels")]
    assert after.select(rest).to_pylist() == before.select(rest).to_pylist()
    assert (out / "stats.json").read_bytes() == (old / "stats.json").read_bytes()
    info, was = (json.loads((d / "info.json").read_text()) for d in (out, old))
    assert info["version"] == 2 and info["provenance"]["upgraded"]["from_version"] == 1
    assert {k: v for k, v in info.items() if k not in ("version", "tool", "shards",
                                                       "provenance")} == \
        {k: v for k, v in was.items() if k not in ("version", "tool", "shards", "provenance")}
    r = CliRunner().invoke(main, ["upgrade", str(out), "--out", str(tmp_path / "again")])
    assert r.exit_code == 1 and "already format version 2" in r.output
    r = CliRunner().invoke(main, ["upgrade", str(old), "--out", str(out)])
    assert r.exit_code == 1 and "pass --overwrite" in r.output


def test_upgrade_in_place_with_overwrite(tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(GOLDEN / "scenes-v1", copy)
    r = CliRunner().invoke(main, ["upgrade", str(copy), "--out", str(copy), "--overwrite"])
    assert r.exit_code == 0, r.output
    assert read_info(copy)["version"] == 2 and read_scenes(copy).num_rows == 2
    assert [p.name for p in tmp_path.iterdir()] == ["copy"]  # no staging or lock left


def test_hf_datasets_reads_array3d_features_with_the_projects_values(built, tmp_path):
    import datasets

    files, table, feats, labels = built
    ds = datasets.load_dataset("parquet", data_files=files, split="train",
                               cache_dir=str(tmp_path / "hf"))
    assert ds.features["features"] == datasets.Array3D(feats.shape[1:], "float32")
    assert ds.features["labels"] == datasets.Array3D(labels.shape[1:], "uint8")
    got = ds.with_format("numpy")[:]
    assert got["scene_id"].tolist() == table.column("scene_id").to_pylist()
    assert got["features"].dtype == np.float32
    np.testing.assert_array_equal(got["features"], feats)
    np.testing.assert_array_equal(got["labels"], labels)  # HF's numpy format: int64
    arrow = ds.with_format("arrow")[:]
    np.testing.assert_array_equal(tensor_numpy(arrow, "labels"), labels)
    assert tensor_numpy(arrow, "labels").dtype == np.uint8


def test_hf_datasets_streams_the_projects_values(built):
    import datasets

    files, table, feats, labels = built
    it = datasets.load_dataset("parquet", data_files=files, split="train", streaming=True)
    assert it.features["features"] == datasets.Array3D(feats.shape[1:], "float32")
    batches = list(it.with_format("numpy").iter(batch_size=3))
    assert [i for b in batches for i in b["scene_id"]] == table.column("scene_id").to_pylist()
    np.testing.assert_array_equal(np.concatenate([b["features"] for b in batches]), feats)
    np.testing.assert_array_equal(np.concatenate([b["labels"] for b in batches]), labels)
    first = next(iter(it))  # plain Python: nested lists
    np.testing.assert_array_equal(np.asarray(first["features"], np.float32), feats[0])


def test_the_projects_readers_work_while_hf_datasets_is_imported(built, sample_shards):
    import datasets  # noqa: F401 - registers HF's extension type in pyarrow

    _, _, feats, _ = built
    table = read_scenes(sample_shards)  # the schema check sees HF's extension type now
    assert isinstance(table.schema.field("features").type, pa.BaseExtensionType)
    np.testing.assert_array_equal(tensor_numpy(table, "features"), feats)
    from offroad_irl.data import load_scenes

    np.testing.assert_array_equal(load_scenes([sample_shards]).features, feats)
