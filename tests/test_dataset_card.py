"""Every dataset carries a card: README.md with the YAML header that Hugging Face reads. The
header parses (with huggingface_hub's own card reader), lists the scenes and the splits as
info.json counts them, and `datasets.load_dataset(folder)` loads the shards through it; the
card is made from info.json alone, so the same dataset gives the same card."""

from __future__ import annotations

import json
from collections import Counter

import pytest
from irl_scenes import write_block_dataset

from offroad_data.dataset.card import CARD, SPLIT, size_category
from offroad_data.dataset.shards import read_rows


def _header(folder) -> dict:
    from huggingface_hub import DatasetCard

    return DatasetCard.load(folder / CARD).data.to_dict()


def test_the_card_of_a_build_lists_its_scenes_and_splits(sample_shards):
    info = json.loads((sample_shards / "info.json").read_text())
    head = _header(sample_shards)
    assert head["scene_splits"] == info["counts"]["by_split"]
    assert head["dataset_info"]["splits"] == [{"name": SPLIT,
                                               "num_examples": info["counts"]["scenes"]}]
    assert head["configs"][0]["data_files"] == [{"split": SPLIT, "path": "data/*.parquet"}]
    assert head["license"] == "unknown" and "lidar" in head["tags"]
    text = (sample_shards / CARD).read_text()
    for channel in info["channels"]:
        assert channel in text
    for source in info["provenance"]["sources"]:
        assert source["sha256"] in text


def test_hugging_face_loads_the_folder_through_its_card(tmp_path):
    datasets = pytest.importorskip("datasets")
    data = write_block_dataset(tmp_path / "d", n_train=3, n_test=2, n_val=1, seed=1)
    head = _header(data)
    rows = read_rows(data)
    assert head["scene_splits"] == dict(Counter(r.split for r in rows))
    ds = datasets.load_dataset(str(data), split=SPLIT, cache_dir=str(tmp_path / "hf"))
    assert ds.num_rows == len(rows) == head["dataset_info"]["splits"][0]["num_examples"]
    assert sorted(ds["scene_id"]) == sorted(r.scene_id for r in rows)
    assert Counter(ds["split"]) == Counter(head["scene_splits"])


def test_the_same_dataset_gives_the_same_card(tmp_path):
    a = write_block_dataset(tmp_path / "a", n_train=2, n_test=1, seed=3)
    b = write_block_dataset(tmp_path / "b", n_train=2, n_test=1, seed=3)
    assert (a / CARD).read_bytes() == (b / CARD).read_bytes()  # text made from info.json


@pytest.mark.parametrize(("n", "name"), [(0, "n<1K"), (999, "n<1K"), (1000, "1K<n<10K"),
                                         (99_999, "10K<n<100K"), (2_000_000, "n>1M")])
def test_size_category(n, name):
    assert size_category(n) == name
