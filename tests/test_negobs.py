"""The negative-obstacle detector against the simulator's pits, object by object."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage

from conftest import REPO
from offroad_data.mapping.chain import MapConfig, build_map
from offroad_data.mapping.negobs import detect_negative_obstacles

SAMPLE = REPO / "sample_data" / "sample.bag"


def _objects(bag: Path):
    """(pits seen near the drive as (mask, depth in m), detected components) on the map's
    grid."""
    truth = bag.with_name(bag.name.removesuffix(".bag") + ".truth")
    datum = json.loads((truth / "truth.json").read_text())["datum"]
    res = build_map([bag], MapConfig(datum=(datum["lat"], datum["lon"], datum["alt"])))
    grids, T = res.heightmap.to_grid()
    _, path = res.dense_trajectory(0.2)
    detected = detect_negative_obstacles(grids, T, path[:, :2])
    # Place the truth on the map: true minus estimated positions, averaged over the drive.
    poses = pd.read_parquet(truth / "poses.parquet")
    t = np.array([r.stamp_ns for r in res.records])
    est = np.array([r.pose[:2, 3] for r in res.records])
    true = np.stack([np.interp(t, poses["t_ns"], poses["x"]),
                     np.interp(t, poses["t_ns"], poses["y"])], 1)
    off = (true - est).mean(0)
    h, w = detected.shape
    rr, cc = np.mgrid[0:h, 0:w]
    x = T[0, 0] * (cc + 0.5) + T[0, 2] + off[0]
    y = T[1, 1] * (rr + 0.5) + T[1, 2] + off[1]
    col = ((path[:, 0] - T[0, 2]) / T[0, 0]).astype(int)
    row = ((path[:, 1] - T[1, 2]) / T[1, 1]).astype(int)
    on_path = np.zeros(detected.shape, bool)
    on_path[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)] = True
    near = ndimage.distance_transform_edt(~on_path) * 0.25 < 6.0
    seen = grids["observed"].astype(bool)
    pits = []
    for _, p in pd.read_parquet(truth / "pits.parquet").iterrows():
        c, s = np.cos(p["yaw"]), np.sin(p["yaw"])
        u = ((x - p["x"]) * c + (y - p["y"]) * s) / p["half_length"]
        v = (-(x - p["x"]) * s + (y - p["y"]) * c) / p["half_width"]
        inside = np.hypot(u, v) < 1
        if (inside & near & seen).sum() >= 2:  # a pit the drive saw
            pits.append((ndimage.binary_dilation(inside, iterations=2),  # GNSS offset slack
                         float(p["depth"])))
    labels, n = ndimage.label(detected, structure=np.ones((3, 3)))
    return pits, [labels == k for k in range(1, n + 1)]


def test_pits_of_the_sample_bag_are_found_and_detections_are_real():
    """Every pit deeper than 0.3 m that the drive saw is found, and every detection is a pit.
    The sample's shallow pit (0.23 m deep, 1.2 x 0.7 m, seen by its 10 sparse sweeps) lies
    at the detector's limit: its deepest cell was 0.21 m below the ground with the centre-ray
    sensor and is 0.17 m with the calibrated beams, under min_depth 0.2 m. (A 40 s drive at
    2 sweeps/s, seed 21, gave 4 of 4 pits found with either sensor model.)"""
    pits, found = _objects(SAMPLE)
    deep = [p for p, depth in pits if depth > 0.3]
    assert len(deep) >= 1
    recall = np.mean([any((p & d).any() for d in found) for p in deep])
    assert recall == 1.0, recall
    precision = np.mean([any((p & d).any() for p, _ in pits) for d in found]) if found else 0.0
    assert precision >= 0.9, precision


def test_flat_ground_gives_no_detection():
    rng = np.random.default_rng(0)
    h = w = 120
    mean = rng.normal(0.0, 0.01, (h, w))
    grids = {"observed": np.ones((h, w), np.uint8), "mean": mean, "min": mean - 0.03,
             "count": np.full((h, w), 20)}
    T = np.array([[0.25, 0, 0], [0, -0.25, 30], [0, 0, 1]])
    path = np.stack([np.linspace(1, 29, 100), np.full(100, 15.0)], 1)
    assert detect_negative_obstacles(grids, T, path).sum() == 0
    grids["min"] = grids["min"].copy()
    grids["min"][60:64, 60:64] -= 0.4  # a pit 1 m across, 0.4 m deep, on the path
    out = detect_negative_obstacles(grids, T, path)
    assert out[60:64, 60:64].all() and out.sum() == 16
