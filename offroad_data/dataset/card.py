"""A dataset's card: ``README.md`` with the YAML header that Hugging Face datasets and the Hub
read, written beside info.json by every writer of a dataset.

The header says what the Hub's dataset viewer and ``datasets.load_dataset(folder)`` need:
one config whose data files are the shards, as one split ``scenes`` (the shards hold scenes
of every split side by side: the toolkit's train / val / test assignment is the ``split``
column, and ``scene_splits`` counts it), its size, the tags, and the licence (``unknown``:
the data's licence is that of the drives, which the toolkit cannot know; set it before
publishing). The body lists the grid, the channels, the labels, the lattice, the splits and
behaviours, the sources (with their sha256) and how to read the shards. It is made from
info.json alone, so the same dataset gives the same card, byte for byte.
"""

from __future__ import annotations

import io
from typing import Any

from ruamel.yaml import YAML

CARD = "README.md"
SPLIT = "scenes"  # the one Hugging Face split: every scene (the ``split`` column says which)


def size_category(n: int) -> str:
    """The Hub's size category of ``n`` rows."""
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"),
                        (1_000_000, "100K<n<1M")):
        if n < limit:
            return name
    return "n>1M"


def card_header(info: dict[str, Any]) -> dict[str, Any]:
    counts = info["counts"]
    return {
        "pretty_name": "Off-road LiDAR scenes with demonstrations",
        "license": "unknown",
        "tags": ["robotics", "lidar", "off-road", "traversability",
                 "inverse-reinforcement-learning", "offroad-irl-toolkit"],
        "size_categories": [size_category(counts["scenes"])],
        "configs": [{"config_name": "default",
                     "data_files": [{"split": SPLIT, "path": "data/*.parquet"}]}],
        "dataset_info": {"config_name": "default",
                         "splits": [{"name": SPLIT, "num_examples": counts["scenes"]}]},
        "scene_splits": dict(sorted(counts["by_split"].items())),
    }


def _sources(info: dict[str, Any]) -> list[str]:
    prov = info["provenance"]
    if prov.get("sources") and isinstance(prov["sources"][0], dict):  # a build: bags, drives
        return [f"- `{s.get('bag') or s.get('drive') or s}`: sha256 `{s.get('sha256', '?')}`"
                for s in prov["sources"]]
    made = {k: v for k, v in prov.items() if isinstance(v, (str, int, float))}
    return [f"- {k}: `{v}`" for k, v in sorted(made.items())] or ["- (see info.json)"]


def dataset_card(info: dict[str, Any]) -> str:
    """The card of the dataset whose info.json is ``info``."""
    yaml = YAML(typ="safe", pure=True)
    yaml.default_flow_style = False
    head = io.StringIO()
    yaml.dump(card_header(info), head)
    grid, counts = info["grid"], info["counts"]
    rows = [f"| {name} | {n} |" for name, n in sorted(counts["by_split"].items())]
    behaviours = ", ".join(f"{k} {n}" for k, n in sorted(counts["by_behavior"].items()))
    tags = ", ".join(f"{k} {n}" for k, n in sorted(counts["by_tag"].items())) or "none"
    body = [
        "# Off-road LiDAR scenes with demonstrations",
        "",
        f"{counts['scenes']} scene windows of {grid['height']} x {grid['width']} cells at "
        f"{grid['resolution']} m, each with the expert's trajectory, its lattice path, start "
        f"and goal, written by {info['tool']} (format `{info['format']}` version "
        f"{info['version']}). `info.json` beside this card is the full record: the effective "
        "config, the shards with their sha256, the lattice tables; `stats.json` holds the "
        "channels' mean and standard deviation over the training split.",
        "",
        "## Splits",
        "",
        "The `split` column holds each scene's split (`offroad-data split` assigns whole "
        "stretches of drive; a dataset fresh from `build` is all `train`).",
        "",
        "| split | scenes |",
        "| --- | --- |",
        *rows,
        "",
        f"Behaviours: {behaviours}. Tags: {tags}.",
        "",
        "## Features",
        "",
        f"- `features`: float32 (C, H, W), channels {', '.join(info['channels'])}",
        f"- `labels`: uint8 (L, H, W), masks {', '.join(info['labels']) or 'none'}",
        f"- the planning lattice: `{info['lattice']['name']}`; one row per scene with its "
        "id, source, time span, behaviour, tags, split, `T_world_grid`, `z_ref`, the "
        "trajectory, the lattice path, start, goal and quality figures",
        "",
        "## Sources",
        "",
        *_sources(info),
        "",
        "## Reading it",
        "",
        "    import datasets",
        "    ds = datasets.load_dataset(\"path/to/this/folder\", split=\"scenes\")",
        "    test = ds.filter(lambda row: row[\"split\"] == \"test\")",
        "",
        "pyarrow, pandas, DuckDB and Polars read `data/*.parquet` as they are; the toolkit "
        "reads the folder with `offroad-data inspect` and `offroad-irl train`.",
        "",
        "## Licence",
        "",
        "`unknown` until you set it: the scenes are made from your drives, and their licence "
        "is theirs.",
    ]
    return "---\n" + head.getvalue() + "---\n\n" + "\n".join(body) + "\n"
