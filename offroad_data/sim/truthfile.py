"""The simulator's truth files: their layout, names and readers (no open3d, no world).

This is the one module of ``offroad_data.sim`` that the pipeline imports: ``build`` labels
scenes with the truth, ``inspect`` summarises it. The simulator writes it (``sim.truth``).


Layout of ``<bag stem>.truth/`` (format version in ``truth.json``):

    truth.json         version, frames and extrinsics, datum, grid geometry, summary, files
    config.json        the effective simulation config
    poses.parquet      true base_link poses at the IMU rate: t_ns, x, y, z, qx, qy, qz, qw,
                       speed, steer, s (road arc length); world = ENU at the datum
    poses.tum          the same poses in TUM format (seconds, x y z qx qy qz qw) for evo
    path.parquet       the driven path every 0.25 m of travel: distance, t_ns, x, y, z, yaw
    road.parquet       road centreline: s, x, y, heading, half_width
    pits.parquet       negative obstacles: kind, x, y, yaw, half_length, half_width, depth,
                       s, d, wall
    obstacles.parquet  positive obstacles: kind, x, y, z, radius, height, crown_radius
    gnss.parquet       per fix: t_ns, true antenna e/n/u, bias e/n/u
    scans.parquet      per published sweep: index, stamp_ns, n_points
    grid.npz           world grid (row 0 = north edge, col 0 = west edge, cells of
                       `resolution` metres): terrain (float32 height incl. pits, without
                       positive obstacles), negative_obstacles, positive_obstacles, road
                       (uint8 masks), true_cost (float32: the hidden cost the simulated
                       driver chose its line by, per cell; offroad_data.sim.cost)

The grid's ``T_world_grid`` maps continuous grid coordinates (col, row, 1) to world (x, y, 1);
cell [r, c] covers col in [c, c + 1) and row in [r, r + 1).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

import schemas
from offroad_data.errors import OffroadDataError

TRUTH_FORMAT = "offroad-sim-truth"
TRUTH_VERSION = 2  # 2: grid.npz holds true_cost
GRID = "grid.npz"
GRID_LAYERS = ("terrain", "negative_obstacles", "positive_obstacles", "road", "true_cost")


def truth_dir_for(bag: Path) -> Path:
    """``run.bag`` -> ``run.truth``; a ROS2 bag folder ``run`` -> ``run.truth``."""
    bag = Path(bag)
    name = bag.name[: -len(".bag")] if bag.name.endswith(".bag") else bag.name
    return bag.with_name(name + ".truth")


def has_truth(bag: Path) -> bool:
    """Whether the bag has simulator ground truth beside it."""
    return (truth_dir_for(bag) / "truth.json").exists()


def read_truth_info(folder: Path) -> dict[str, Any]:
    """truth.json of a truth folder, checked against the schema."""
    path = Path(folder) / "truth.json"
    try:
        info = json.loads(path.read_text())
        schemas.check("sim_truth", info, str(path))
    except FileNotFoundError as err:
        raise OffroadDataError(f"no ground truth: {path} does not exist") from err
    except (ValueError, json.JSONDecodeError) as err:
        raise OffroadDataError(f"bad ground truth {path}: {err}") from err
    return info


def read_truth_grids(folder: Path) -> dict[str, np.ndarray]:
    """The world grids of ``grid.npz`` by name (see the layout above)."""
    path = Path(folder) / GRID
    try:
        with np.load(path) as z:
            grids = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise OffroadDataError(f"bad ground truth {path}: {err}") from err
    missing = [k for k in GRID_LAYERS if k not in grids]
    if missing:
        raise OffroadDataError(f"bad ground truth {path}: no {', '.join(missing)} (written by "
                               "an older simulator? simulate the drive again)")
    return grids


def read_truth_poses(folder: Path) -> pd.DataFrame:
    """The true base_link poses (``poses.parquet``)."""
    return pd.read_parquet(Path(folder) / "poses.parquet")
