"""How well each feature channel alone tells obstacles from road (``inspect --separability``).

For a dataset with the simulator's truth labels, every cell of every scene is a sample: pit
cells (``negative_obstacle_truth``), positive-obstacle cells (``positive_obstacle_truth``)
and flat road cells (``road_truth`` and neither kind of obstacle). For each channel the
AUC is the probability that a random obstacle cell has a larger value than a random road
cell (ties count a half): 0.5 means the channel does not separate them at all, 1 that it
always ranks obstacles above road, 0 that it always ranks them below (as heights do for
pits). It is the Mann-Whitney U statistic over the cells, computed from average ranks.
Where the dataset has the detected ``road`` label, its IoU with ``road_truth`` over every
cell is reported too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import rankdata

from offroad_data.dataset.shards import read_info, read_scenes, tensor_numpy
from offroad_data.errors import OffroadDataError

TRUTH = ("negative_obstacle_truth", "positive_obstacle_truth", "road_truth")


def auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(a positive sample's value > a negative one's) + P(equal) / 2; NaN if a set is empty."""
    positive, negative = np.ravel(positive), np.ravel(negative)
    n_p, n_n = len(positive), len(negative)
    if n_p == 0 or n_n == 0:
        return float("nan")
    ranks = rankdata(np.concatenate([positive, negative]))
    u = ranks[:n_p].sum() - n_p * (n_p + 1) / 2
    return float(u / (n_p * n_n))


def separability(folder: str | Path, *, max_cells: int = 200_000, seed: int = 0
                 ) -> dict[str, Any]:
    """Per channel the AUC of pit against road cells and of positive obstacles against road
    cells, over every scene of the dataset; at most ``max_cells`` cells of each class are used
    (a seeded random subset), which moves an AUC by well under 0.01."""
    folder = Path(folder)
    info = read_info(folder)
    missing = [name for name in TRUTH if name not in info["labels"]]
    if missing:
        raise OffroadDataError(f"{folder}: no {', '.join(missing)} label; separability needs "
                               "the simulator's truth (build from bags with ground truth)")
    table = read_scenes(folder)
    feats = tensor_numpy(table, "features")
    labels = tensor_numpy(table, "labels").astype(bool)
    neg, pos, road = (labels[:, info["labels"].index(name)] for name in TRUTH)
    classes = {"pit": neg, "positive": pos & ~neg, "road": road & ~neg & ~pos}
    rng = np.random.default_rng(seed)
    picks = {}
    for name, mask in classes.items():
        idx = np.flatnonzero(mask.ravel())
        picks[name] = (np.sort(rng.choice(idx, max_cells, replace=False))
                       if len(idx) > max_cells else idx)
    n, c = feats.shape[:2]
    by_channel = feats.transpose(1, 0, 2, 3).reshape(c, -1)  # indexed as [channel, cell]
    out: dict[str, Any] = {"folder": str(folder), "scenes": n,
                           "cells": {k: int(v.sum()) for k, v in classes.items()},
                           "channels": {}}
    for i, name in enumerate(info["channels"]):
        v = by_channel[i]
        out["channels"][name] = {"pit_vs_road": auc(v[picks["pit"]], v[picks["road"]]),
                                 "positive_vs_road": auc(v[picks["positive"]], v[picks["road"]])}
    if "road" in info["labels"]:
        # the road detector (offroad_data.mapping.road) against the truth, over every cell
        det = labels[:, info["labels"].index("road")]
        out["road_iou"] = float((det & road).sum() / max(int((det | road).sum()), 1))
        out["road_cells"] = {"detected": int(det.sum()), "truth": int(road.sum())}
    if "observed" in info["channels"]:
        obs = by_channel[info["channels"].index("observed")] > 0
        out["observed_fraction"] = {k: float(obs[p].mean()) if len(p) else float("nan")
                                    for k, p in picks.items()}
    return out


def format_separability(s: dict[str, Any]) -> str:
    """The table ``offroad-data inspect DIR --separability`` prints."""
    cells = s["cells"]
    lines = [f"{s['folder']}: {s['scenes']} scenes; cells: {cells['pit']} pit, "
             f"{cells['positive']} positive obstacle, {cells['road']} road",
             f"{'channel':<22}{'pit vs road':>14}{'positive vs road':>18}"]
    for name, r in s["channels"].items():
        lines.append(f"{name:<22}{r['pit_vs_road']:>14.3f}{r['positive_vs_road']:>18.3f}")
    if "observed_fraction" in s:
        o = s["observed_fraction"]
        lines.append(f"observed: {o['pit']:.0%} of pit cells, {o['positive']:.0%} of positive "
                     f"obstacle cells, {o['road']:.0%} of road cells")
    if "road_iou" in s:
        rc = s["road_cells"]
        lines.append(f"road label: IoU {s['road_iou']:.3f} with road_truth ({rc['detected']} "
                     f"cells detected, {rc['truth']} true)")
    lines.append("AUC: P(obstacle cell > road cell) for the channel alone; 0.5 = no "
                 "separation, 0 or 1 = complete (0: lower in obstacles)")
    return "\n".join(lines)
