"""Training and evaluation read scenes from the shards a batch at a time (offroad_irl.shardreader):
the same values as the whole read, only the row groups a batch needs, the same weights and
figures as the scenes held in memory."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from irl_scenes import LABELS, block_scene

import offroad_irl.evaluate as evaluate_mod
import offroad_irl.train as train_mod
from offroad_data.dataset.labels import COST_LABEL
from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.shards import INFO, read_scenes, tensor_numpy, write_dataset, write_shard
from offroad_data.dataset.tensors import tensor_array, tensor_field
from offroad_data.lattice import Lattice
from offroad_irl.checkpoints import load_checkpoint
from offroad_irl.data import in_memory, load_scenes
from offroad_irl.errors import OffroadIrlError
from offroad_irl.evaluate import evaluate, obstacle_costs
from offroad_irl.train import train
from offroad_irl.trainconfig import TrainConfig

SMALL = dict(batch_size=5, n_iter=60, n_steps=60, hidden=8, samples=4, eval_every=2,
             checkpoint_every=1000, val_scenes=3)
LABEL_NAMES = [*LABELS, COST_LABEL]


def _write(out, n_train=14, n_test=5, n_val=3, seed=0, shard_size=12):
    """Block scenes in shards of ``shard_size`` (row groups of 8: whole and partial ones),
    with a cost label (for eval's rank correlation) besides the pit mask."""
    lattice = Lattice.kinematic()
    rng = np.random.default_rng(seed)
    splits = ["train"] * n_train + ["test"] * n_test + ["val"] * n_val
    rows = []
    for k, s in enumerate(splits):
        r = block_scene(rng, k, 32, s, lattice)
        code = np.where(r.labels[0] > 0, 100, 1 + rng.integers(0, 3, r.labels[0].shape))
        rows.append(replace(r, labels=np.stack([r.labels[0], code.astype(np.uint8)])))
    write_dataset(out, rows, channels=list(CHANNELS), labels=LABEL_NAMES, lattice=lattice,
                  resolution=0.25, provenance={"made_by": "tests/test_streaming.py"},
                  shard_size=shard_size)
    return out


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("stream") / "blocks")


@pytest.fixture(scope="module")
def eager(data):
    table = read_scenes(data)
    return tensor_numpy(table, "features"), tensor_numpy(table, "labels")


def test_the_shards_are_written_in_row_groups_of_eight(data):
    info = json.loads((data / INFO).read_text())
    sizes = [[pq.ParquetFile(data / s["file"]).metadata.row_group(g).num_rows
              for g in range(pq.ParquetFile(data / s["file"]).metadata.num_row_groups)]
             for s in info["shards"]]
    assert sizes == [[8, 4], [8, 2]]


def test_lazy_arrays_read_what_the_whole_read_gives(data, eager):
    feats, labels = eager
    scenes = load_scenes([data])
    assert scenes.features.shape == feats.shape and scenes.features.dtype == np.float32
    assert scenes.labels.shape == labels.shape and scenes.labels.dtype == np.uint8
    assert len(scenes.features) == len(feats)
    for key in (0, 7, 8, 21, -1, np.int64(13)):
        np.testing.assert_array_equal(scenes.features[key], feats[key])
        np.testing.assert_array_equal(scenes.labels[key], labels[key])
    for key in (slice(None), slice(3, 17), slice(None, None, 5), slice(20, 2, -3),
                [19, 0, 8, 8, 3], np.array([21, 12]), [], np.arange(22) % 3 == 0):
        np.testing.assert_array_equal(scenes.features[key], feats[key])
        np.testing.assert_array_equal(scenes.labels[key], labels[key])
    np.testing.assert_array_equal(scenes.features[:, 3], feats[:, 3])
    np.testing.assert_array_equal(scenes.features[[4, 9], 1, 5:9], feats[[4, 9], 1, 5:9])
    np.testing.assert_array_equal(scenes.features[9, 2], feats[9, 2])
    np.testing.assert_array_equal(np.asarray(scenes.features), feats)
    np.testing.assert_array_equal(scenes.label(COST_LABEL), labels[:, 1] > 0)
    out = scenes.features[[1, 2]]
    assert out.flags.writeable and out.dtype == np.float32  # torch.from_numpy takes it


def test_subsets_splits_and_label_channels_stay_lazy_and_read_the_same(data, eager):
    feats, labels = eager
    scenes = load_scenes([data])
    reader = scenes.features.reader
    sub = scenes.subset([20, 3, 11, 8, 15, 0]).subset([5, 1, 3])  # scenes 0, 3, 8
    test = scenes.select_split("test")  # scenes 14..18
    plus = scenes.with_label_channels(LABELS).subset([2, 10, 17]).select_split("train")
    assert reader.decoded == 0  # nothing read yet
    np.testing.assert_array_equal(np.asarray(sub.features), feats[[0, 3, 8]])
    np.testing.assert_array_equal(sub.labels[1:], labels[[3, 8]])
    np.testing.assert_array_equal(np.asarray(test.features), feats[14:19])
    assert test.ids == scenes.ids[14:19]
    want = np.concatenate([feats[[2, 10]], (labels[[2, 10], :1] > 0).astype(np.float32)], 1)
    assert plus.features.shape == want.shape and plus.channels[-1] == "label:" + LABELS[0]
    np.testing.assert_array_equal(np.asarray(plus.features), want)
    np.testing.assert_array_equal(plus.features[1, -1], labels[10, 0] > 0)
    # the in-memory set appends the masks as the lazy one does
    np.testing.assert_array_equal(
        in_memory(scenes).with_label_channels(LABELS).features[[2, 10]], want)


def _decodes(monkeypatch):
    """(the file's rows, row group, columns) of every row group read from now on (the rows
    tell the shards apart: 12 and 10)."""
    seen = []
    real = pq.ParquetFile.read_row_group

    def spy(self, i, columns=None, **kw):
        seen.append((self.metadata.num_rows, i, tuple(columns or ())))
        return real(self, i, columns=columns, **kw)
    monkeypatch.setattr(pq.ParquetFile, "read_row_group", spy)
    return seen


def test_a_batch_decodes_only_the_row_groups_of_its_scenes(data, monkeypatch):
    # shards of 12 rows (groups of 8 + 4) and of 10 (8 + 2): scene 9 is shard 0's group 1,
    # scene 13 shard 1's group 0, scene 21 shard 1's group 1
    whole = []
    real_read = pq.ParquetFile.read
    monkeypatch.setattr(pq.ParquetFile, "read", lambda self, columns=None, **kw: (
        whole.append(tuple(columns or ())), real_read(self, columns=columns, **kw))[1])
    seen = _decodes(monkeypatch)
    scenes = load_scenes([data], cache_bytes=10 * 2**20)
    assert seen == [] and whole and not any({"features", "labels"} & set(c) for c in whole)
    scenes.features[[9, 13, 10]]  # two groups, decoded side by side (in either order)
    assert sorted(seen) == [(10, 0, ("features",)), (12, 1, ("features",))]
    scenes.features[[13, 9]]  # both in the cache
    assert len(seen) == 2
    scenes.subset([21]).labels[0]
    assert seen[2:] == [(10, 1, ("labels",))]
    assert scenes.features.reader.decoded == 3


def test_the_cache_is_bounded_in_bytes(data, monkeypatch):
    seen = _decodes(monkeypatch)
    group = 8 * len(CHANNELS) * 32 * 32 * 4  # one full group's features
    scenes = load_scenes([data], cache_bytes=2 * group)
    reader = scenes.features.reader
    for k in (0, 13, 0, 13):  # two groups fit
        scenes.features[k]
    assert len(seen) == 2
    scenes.features[9]  # a third evicts the least recently used (scene 0's group)
    scenes.features[13]
    assert len(seen) == 3 and reader._held <= 2 * group
    scenes.features[0]
    assert len(seen) == 4
    none = load_scenes([data], cache_bytes=0)
    none.features[0], none.features[1]
    assert none.features.reader.decoded == 2 and none.features.reader._held == 0


def test_reading_ahead_fills_the_cache_for_the_next_read(data):
    from offroad_irl.shardreader import reading_ahead

    scenes = load_scenes([data])
    reader = scenes.features.reader
    with reading_ahead(scenes.subset([13, 21]).features):
        pass  # (a training step computes here)
    assert reader.decoded == 2
    scenes.features[[21, 13]]
    assert reader.decoded == 2  # both found in the cache
    with reading_ahead(np.zeros((3, 9, 32, 32), np.float32)), \
            reading_ahead(scenes.features.take([])):
        pass  # arrays in memory and empty batches: nothing to read
    assert reader.decoded == 2


def test_nan_features_are_refused_naming_the_scene_when_read(tmp_path):
    data = _write(tmp_path / "d", n_train=20, n_test=0, n_val=0)  # shards of 12 and 8
    info = json.loads((data / INFO).read_text())
    shard = info["shards"][0]
    table = pq.read_table(data / shard["file"])
    feats = tensor_numpy(table, "features").copy()
    feats[5, 2, 5, 5] = np.nan  # scene block-0005: shard 0, row group 0
    feats[10, 0, 7, 1] = np.inf  # scene block-0010: shard 0, row group 1
    table = table.set_column(table.schema.get_field_index("features"),
                             tensor_field("features", "float32", feats.shape[1:]),
                             tensor_array(feats))
    info["shards"][0] = write_shard(data, shard["file"], table)
    (data / INFO).write_text(json.dumps(info))
    scenes = load_scenes([data])  # reads no features
    np.testing.assert_array_equal(scenes.features[12:20],  # another shard
                                  tensor_numpy(read_scenes(data), "features")[12:20])
    for index, bad in (([9], "block-0010"), ([9, 1], "block-0010"), ([1, 9], "block-0005")):
        with pytest.raises(OffroadIrlError, match=rf"scene {bad} \(.*shard-00000\.parquet\): "
                                                  "features hold NaN or inf"):
            scenes.features[index]  # the first group needed that holds one is named
    with pytest.raises(OffroadIrlError, match=r"scene block-00(05|10) .*NaN or inf"):
        train([data], tmp_path / "run", TrainConfig(**{**SMALL, "iterations": 4}),
              progress=False, device="cpu")


def test_a_changed_shard_is_refused_at_load(data, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    f = copy / json.loads((copy / INFO).read_text())["shards"][1]["file"]
    f.write_bytes(f.read_bytes()[:-100])
    with pytest.raises(OffroadIrlError, match="sha256 differs"):
        load_scenes([copy])


def _eagerly(monkeypatch, module):
    real = module.load_scenes
    monkeypatch.setattr(module, "load_scenes", lambda data: in_memory(real(data)))


@pytest.mark.parametrize("labels", [[], ["negative_obstacle"]])
def test_training_and_eval_read_lazily_give_the_in_memory_weights_and_figures(
        data, tmp_path, monkeypatch, labels):
    cfg = TrainConfig(**SMALL, iterations=4, lr=3e-3, label_channels=labels)
    runs = {}
    for how in ("lazy", "memory"):
        if how == "memory":
            _eagerly(monkeypatch, train_mod)
            _eagerly(monkeypatch, evaluate_mod)
        run = tmp_path / how
        train([data], run, cfg, progress=False, device="cpu")
        runs[how] = (load_checkpoint(run)["model"], (run / "metrics.jsonl").read_text(),
                     evaluate(run, [data], split="test", samples=3, device="cpu"),
                     obstacle_costs(run, [data], split="all", device="cpu"))
        monkeypatch.undo()
    (w_lazy, log_lazy, ev_lazy, ob_lazy), (w_mem, log_mem, ev_mem, ob_mem) = runs.values()
    assert w_lazy.keys() == w_mem.keys()
    for k in w_lazy:
        assert torch.equal(w_lazy[k], w_mem[k]), k
    assert log_lazy == log_mem and "val_hd_cells" in log_lazy
    assert ev_lazy == ev_mem
    assert ob_lazy == ob_mem and ob_lazy["scenes"] > 0 and "rank_corr" in ob_lazy
    assert "crosses_negative_obstacle" in ev_lazy["scenes"][0]


def test_two_datasets_read_as_one(data, eager, tmp_path):
    other = _write(tmp_path / "other", n_train=6, n_test=0, n_val=0, seed=3)
    feats, _ = eager
    theirs = tensor_numpy(read_scenes(other), "features")
    scenes = load_scenes([data, other])
    assert scenes.ids[len(feats)] == "other/block-0000"
    np.testing.assert_array_equal(scenes.features[[len(feats) + 2, 1]],
                                  np.stack([theirs[2], feats[1]]))


def test_an_old_single_group_shard_reads_the_same(tmp_path, data, eager):
    """Shards written before row groups of 8 (one group a shard) read as well."""
    import hashlib
    import shutil

    copy = tmp_path / "one-group"
    shutil.copytree(data, copy)
    info = json.loads((copy / INFO).read_text())
    for s in info["shards"]:
        t = pq.read_table(copy / s["file"])
        pq.write_table(t, copy / s["file"], compression="zstd")
        s["sha256"] = hashlib.sha256((copy / s["file"]).read_bytes()).hexdigest()
    (copy / INFO).write_text(json.dumps(info))
    assert pq.ParquetFile(copy / info["shards"][0]["file"]).metadata.num_row_groups == 1
    scenes = load_scenes([copy])
    np.testing.assert_array_equal(scenes.features[[13, 2]], eager[0][[13, 2]])
    np.testing.assert_array_equal(scenes.labels[21], eager[1][21])
