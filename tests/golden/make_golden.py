"""Regenerate the golden dataset tests/golden/scenes-v2 (format version 2):

    python tests/golden/make_golden.py

Two hand-made scenes with known content: a sloping road with one pit, and a flat one. The
test `test_golden_dataset_still_reads` checks that the files committed here still read and
validate, and that their content is what this script put in, so a format change that breaks
old datasets fails the tests.

tests/golden/scenes-v1 is what an earlier version of this script wrote (format version 1:
tensors as Arrow fixed_shape_tensor, 7 channels). It is kept as it is, never regenerated:
the tests check that it is refused with a clear message and that `offroad-data upgrade`
rewrites it with every value unchanged.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.shards import SceneRow, write_dataset
from offroad_data.lattice import Lattice

OUT = Path(__file__).resolve().parent / "scenes-v2"
LABELS = ["negative_obstacle_truth", "positive_obstacle_truth", "road_truth"]


def scenes() -> list[SceneRow]:
    n = 100
    rr, cc = np.mgrid[0:n, 0:n].astype(np.float32)
    rows = []
    for k, slope in enumerate((0.01, 0.0)):
        height = slope * (n - rr)
        labels = np.zeros((3, n, n), np.uint8)
        labels[2, :, 40:60] = 1
        if k == 0:
            pit = (rr - 50) ** 2 + (cc - 45) ** 2 < 16
            height = np.where(pit, height - 0.5, height)
            labels[0] = pit
        feats = np.zeros((len(CHANNELS), n, n), np.float32)
        feats[0] = feats[1] = feats[2] = height
        feats[CHANNELS.index("observed")] = 1.0
        path = np.array([[99 - i, 50, 2] for i in range(100)])
        traj = np.array([[50.5, 99.5 - i, 0.25 * i / 3.0] for i in range(100)])
        rows.append(SceneRow(
            scene_id=f"golden-{k:04d}", source="golden.bag", behavior="expert",
            derived_from=None, tags=["negative-obstacles" if k == 0 else "flat-road"],
            split="train", t_start_ns=1_600_000_000_000_000_000 + k, t_end_ns=1_600_000_008_000_000_000,
            features=feats, labels=labels,
            T_world_grid=np.array([[0.0, -0.25, 10.0 * k], [0.25, 0.0, 0.0], [0.0, 0.0, 1.0]]),
            z_ref=50.0, trajectory=traj, lattice_path=path, start=(99, 50, 2), goal=(0, 50),
            quality={"observed_fraction": 1.0, "lattice_fit_mean_cells": 0.0,
                     "lattice_fit_max_cells": 0.0, "trajectory_length_m": 25.0,
                     "registration_rmse_m": 0.0}))
    return rows


def main() -> None:
    shutil.rmtree(OUT, ignore_errors=True)
    write_dataset(OUT, scenes(), channels=list(CHANNELS), labels=LABELS,
                  lattice=Lattice.kinematic(), resolution=0.25,
                  provenance={"sources": [], "script": "tests/golden/make_golden.py"})


if __name__ == "__main__":
    main()
