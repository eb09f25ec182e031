"""Read speed of each Parquet reader on the shards, format version 2 against version 1.

    python benchmarks/bench_readers.py [--scenes 256] [--repeat 5]
    python benchmarks/bench_readers.py --quick      # 16 scenes, one repeat: a smoke test (CI)

Writes a dataset of random scenes in the real schema (its channels, 5 labels, 100 x 100 cells,
64 scenes a shard) with the project's writer (version 2: tensors as HF datasets' Array3D
nested lists), and the same shards in version 1's storage (Arrow fixed_shape_tensor), then
times, best of ``--repeat`` taken in turns, each reader taking the whole ``features`` column
of every shard to one (S, C, H, W) float32 numpy array, checked against the values written:
pyarrow (``shards.tensor_numpy``), pandas (``read_parquet``, cells stacked), DuckDB (SQL,
then Arrow), Polars (``read_parquet``, cast to Array), Hugging Face datasets
(``load_dataset("parquet")`` into a fresh cache, numpy format) and HF streaming (numpy
batches of 64). One line per
reader: scenes/s for version 2, for version 1 ("fails" where the reader cannot read it)
and their ratio; last line, a summary. The first line, ``toolkit``, is ``load_scenes``
(offroad_irl.data) against the code it replaced (``v1_load_scenes``, kept here). HF is
imported last: it registers its extension type in pyarrow, which changes how pyarrow and
pandas read the new files.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from offroad_data.dataset.labels import DETECTED_LABELS, TRUTH_LABELS
from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.shards import (
    SceneRow,
    read_info,
    read_stats,
    tensor_numpy,
    write_dataset,
)
from offroad_data.dataset.upgrade import v1_schema
from offroad_data.lattice import Lattice

SIZE = 100
LABELS = [*DETECTED_LABELS, *TRUTH_LABELS]


def random_rows(n: int, seed: int = 0) -> list[SceneRow]:
    """Scenes of random features (60 % of the cells observed) and labels, straight paths."""
    rng = np.random.default_rng(seed)
    path = np.array([[SIZE - 1 - i, SIZE // 2, 2] for i in range(SIZE)], np.int64)
    traj = np.column_stack([np.full(SIZE, SIZE / 2 + 0.5), SIZE - 0.5 - np.arange(SIZE),
                            np.linspace(0, 5, SIZE)])
    rows = []
    for k in range(n):
        observed = rng.random((SIZE, SIZE)) < 0.6
        feats = (rng.normal(0, 0.3, (len(CHANNELS), SIZE, SIZE)) * observed).astype(np.float32)
        labels = (rng.random((len(LABELS), SIZE, SIZE)) < 0.05).astype(np.uint8)
        rows.append(SceneRow(
            scene_id=f"bench-{k:05d}", source="bench.bag", behavior="expert", derived_from=None,
            tags=["flat-road"], split="train", t_start_ns=k * 10**9, t_end_ns=k * 10**9 + 5,
            features=feats, labels=labels, T_world_grid=np.eye(3), z_ref=0.0,
            trajectory=traj, lattice_path=path, start=(SIZE - 1, SIZE // 2, 2),
            goal=(0, SIZE // 2), quality={"observed_fraction": 0.6}))
    return rows


def write_v1(src: Path, out: Path) -> list[Path]:
    """The dataset ``src`` again as version 1 wrote it: tensors as fixed_shape_tensor."""
    info = read_info(src)
    (out / "data").mkdir(parents=True)
    schema = v1_schema(len(CHANNELS), len(LABELS), SIZE)
    for shard in info["shards"]:
        t = pq.read_table(src / shard["file"])
        cols = [pa.FixedShapeTensorArray.from_numpy_ndarray(np.ascontiguousarray(
                    tensor_numpy(t, c.name))) if c.name in ("features", "labels")
                else t.column(c.name).cast(c.type) for c in schema]
        pq.write_table(pa.Table.from_arrays(cols, schema=schema), out / shard["file"],
                       compression="zstd")
        shard["sha256"] = hashlib.sha256((out / shard["file"]).read_bytes()).hexdigest()
    shutil.copy(src / "stats.json", out / "stats.json")
    (out / "info.json").write_text(json.dumps({**info, "version": 1}))
    return [out / s["file"] for s in info["shards"]]


def v1_load_scenes(folder: Path) -> np.ndarray:
    """The features as the toolkit's ``load_scenes`` read them at version 1 (the previous
    code, with the paths, splits and checks it made on the way)."""
    info = read_info(folder, old_versions=True)
    read_stats(folder, info)
    expected = v1_schema(len(info["channels"]), len(info["labels"]), info["grid"]["height"])
    tables = []
    for shard in info["shards"]:
        data = (folder / shard["file"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == shard["sha256"]
        table = pq.read_table(pa.BufferReader(data))
        assert table.num_rows == shard["rows"] and table.schema.equals(expected,
                                                                       check_metadata=False)
        tables.append(table)
    table = pa.concat_tables(tables)
    paths = [np.array([[s["row"], s["col"], s["orientation"]] for s in rec["lattice_path"]])
             for rec in table.select(["lattice_path", "start", "goal"]).to_pylist()]
    assert len(paths) == len(table.column("split").to_pylist())
    feats = [table.column("features").combine_chunks().to_numpy_ndarray()]
    labels = [table.column("labels").combine_chunks().to_numpy_ndarray()]
    features = np.concatenate(feats).astype(np.float32)
    assert np.isfinite(features).all() and len(np.concatenate(labels)) == len(features)
    return features


def _nested(v) -> np.ndarray:
    v = np.asarray(v)
    return np.stack([_nested(x) for x in v]) if v.dtype == object else v


def _flat(column, n: int) -> np.ndarray:
    """Any nesting of lists of float32 (one chunk at a time) as (n, C, H, W)."""
    parts = []
    for arr in column.chunks:
        arr = arr.storage if isinstance(arr, pa.ExtensionArray) else arr
        while pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type) \
                or pa.types.is_fixed_size_list(arr.type):
            arr = arr.flatten()
        parts.append(arr.to_numpy())
    return np.concatenate(parts).reshape(n, len(CHANNELS), SIZE, SIZE)


def readers(tmp: Path):
    """(name, read(files) -> array) for every reader, the non-HF ones first."""
    import duckdb
    import pandas as pd
    import polars as pl

    from offroad_irl.data import load_scenes

    def toolkit_read(files):  # v2: today's load_scenes; v1: the previous code
        folder = files[0].parents[1]
        if json.loads((folder / "info.json").read_text())["version"] == 1:
            return v1_load_scenes(folder)
        return load_scenes([folder]).features

    def pyarrow_read(files):
        return tensor_numpy(pa.concat_tables([pq.read_table(f, columns=["features"])
                                              for f in files]), "features")

    def pandas_read(files):
        cells = pd.concat([pd.read_parquet(f, columns=["features"]) for f in files])
        return np.stack([_nested(v) for v in cells["features"]]).reshape(
            -1, len(CHANNELS), SIZE, SIZE)

    def duckdb_read(files):
        rel = duckdb.sql(f"SELECT features FROM read_parquet({[str(f) for f in files]!r})")
        table = (getattr(rel, "to_arrow_table", None) or rel.fetch_arrow_table)()
        return _flat(table.column("features"), table.num_rows)

    def polars_read(files):
        s = pl.read_parquet([str(f) for f in files], columns=["features"])["features"]
        if isinstance(s.dtype, getattr(pl, "Extension", ())):  # Polars 2 keeps the type name
            s = s.ext.storage()
        if isinstance(s.dtype, pl.List):  # v2's nested lists; v1's is an Array already
            s = s.cast(pl.Array(pl.Float32, (len(CHANNELS), SIZE, SIZE)))
        return s.to_numpy().reshape(-1, len(CHANNELS), SIZE, SIZE)

    def hf_read(files):
        import datasets

        datasets.disable_progress_bars()
        with tempfile.TemporaryDirectory(dir=tmp) as cache:
            ds = datasets.load_dataset("parquet", data_files=[str(f) for f in files],
                                       split="train", cache_dir=cache)
            return ds.with_format("numpy")[:]["features"]

    def hf_stream(files):
        import datasets

        datasets.disable_progress_bars()
        it = datasets.load_dataset("parquet", data_files=[str(f) for f in files],
                                   split="train", streaming=True)
        return np.concatenate([b["features"] for b in
                               it.with_format("numpy").iter(batch_size=64)])

    return [("toolkit", toolkit_read), ("pyarrow", pyarrow_read), ("pandas", pandas_read),
            ("duckdb", duckdb_read), ("polars", polars_read), ("hf datasets", hf_read),
            ("hf streaming", hf_stream)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="16 scenes, one repeat")
    args = ap.parse_args()
    if args.quick:
        args.scenes, args.repeat = 16, 1
    logging.getLogger("datasets").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        rows = random_rows(args.scenes)
        want = np.stack([r.features for r in rows])
        write_dataset(tmp / "v2", rows, channels=list(CHANNELS), labels=LABELS,
                      lattice=Lattice.kinematic(), resolution=0.25, provenance={})
        new = [tmp / "v2" / s["file"] for s in read_info(tmp / "v2")["shards"]]
        old = write_v1(tmp / "v2", tmp / "v1")
        mb = {k: sum(f.stat().st_size for f in fs) / 1e6 for k, fs in (("v2", new), ("v1", old))}
        print(f"{args.scenes} scenes, {len(new)} shards, features {want.shape[1:]} float32; "
              f"files {mb['v2']:.0f} MB (v2), {mb['v1']:.0f} MB (v1); best of {args.repeat}")

        def rates(read) -> dict[str, float | None]:
            """Scenes/s on each storage, best of the repeats, run in turns (v2, v1, v2, ...)
            so that a load that changes meanwhile (a shared machine) hits both alike."""
            best: dict[str, float | None] = {"v2": float("inf"), "v1": float("inf")}
            for _ in range(args.repeat):
                for key, files in (("v2", new), ("v1", old)):
                    if best[key] is None:
                        continue
                    t = time.perf_counter()
                    try:
                        got = read(files)
                    except Exception:  # whatever a reader raises, it cannot read these files
                        best[key] = None
                        continue
                    best[key] = min(best[key], time.perf_counter() - t)
                    if got.dtype != np.float32 or not np.array_equal(got, want):
                        raise SystemExit(f"{read.__name__}: other values than were written")
            return {k: None if v is None else args.scenes / v for k, v in best.items()}

        ratios, ok_new, ok_old = [], 0, 0
        readers_list = readers(tmp)
        for name, read in readers_list:
            r = rates(read)
            r_new, r_old = r["v2"], r["v1"]
            ok_new, ok_old = ok_new + (r_new is not None), ok_old + (r_old is not None)
            show = {k: "fails" if v is None else f"{v:8.1f} scenes/s" for k, v in r.items()}
            ratio = "" if None in (r_new, r_old) else f"  ratio {r_new / r_old:5.2f}"
            if ratio:
                ratios.append(r_new / r_old)
            print(f"{name:<13} v2 {show['v2']:>16}   v1 {show['v1']:>16}{ratio}")
        print(f"readers_v2={ok_new}/{len(readers_list)} readers_v1={ok_old}/{len(readers_list)} "
              f"median_ratio_v2_over_v1={statistics.median(ratios):.2f}")


if __name__ == "__main__":
    main()
