"""The ground truth beside a simulated bag: the files' layout, and ``Truth``, one bag's truth.

The simulator writes these files (``sim.truthwriter``); the pipeline reads them through
``Truth`` alone (``build`` labels scenes with the truth, ``inspect`` summarises it,
``costmap`` measures against it), one object per bag that reads each file once, when first
asked for. Nothing here imports the simulator (or open3d).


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
from functools import cached_property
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


class Truth:
    """The ground truth in ``folder`` (a bag's ``<stem>.truth/``), each file read and checked
    once, when first asked for."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    @classmethod
    def of_bag(cls, bag: str | Path) -> Truth | None:
        """The truth beside ``bag``; None where it has none."""
        return cls(truth_dir_for(Path(bag))) if has_truth(Path(bag)) else None

    @cached_property
    def info(self) -> dict[str, Any]:
        """truth.json, checked against the schema."""
        path = self.folder / "truth.json"
        try:
            info = json.loads(path.read_text())
            schemas.check("sim_truth", info, str(path))
        except FileNotFoundError as err:
            raise OffroadDataError(f"no ground truth: {path} does not exist") from err
        except (ValueError, json.JSONDecodeError) as err:
            raise OffroadDataError(f"bad ground truth {path}: {err}") from err
        return info

    @cached_property
    def grids(self) -> dict[str, np.ndarray]:
        """The world grids of ``grid.npz`` by name (see the layout above)."""
        path = self.folder / GRID
        try:
            with np.load(path) as z:
                grids = {k: z[k] for k in z.files}
        except (OSError, ValueError) as err:
            raise OffroadDataError(f"bad ground truth {path}: {err}") from err
        missing = [k for k in GRID_LAYERS if k not in grids]
        if missing:
            raise OffroadDataError(f"bad ground truth {path}: no {', '.join(missing)} (written "
                                   "by an older simulator? simulate the drive again)")
        return grids

    @cached_property
    def poses(self) -> pd.DataFrame:
        """The true base_link poses (``poses.parquet``)."""
        return pd.read_parquet(self.folder / "poses.parquet")

    @property
    def T_world_grid(self) -> np.ndarray:
        """The grids' map from continuous grid coordinates (col, row, 1) to world (x, y, 1)."""
        return np.asarray(self.info["grid"]["T_world_grid"])

    @property
    def datum(self) -> tuple[float, float, float]:
        """The simulator's datum: latitude, longitude (degrees), altitude (m)."""
        d = self.info["datum"]
        return d["lat"], d["lon"], d["alt"]
