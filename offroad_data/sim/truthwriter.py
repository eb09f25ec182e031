"""Ground truth of a simulated drive, written beside the bag in open formats.

The layout, the names and the reader are in ``offroad_data.groundtruth``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

import schemas
from offroad_data.groundtruth import GRID, TRUTH_FORMAT, TRUTH_VERSION
from offroad_data.mapping.poses import format_tum
from offroad_data.sim.cost import true_cost
from offroad_data.sim.mesh import TILE
from offroad_data.sim.sensors import GnssFixes
from offroad_data.sim.vehicle import Trajectory
from offroad_data.sim.world import World


def grid_geometry(xy: np.ndarray, margin: float, res: float) -> dict[str, Any]:
    """A north-up grid over the path's bounding box plus margin, aligned to ``res``."""
    x0 = np.floor((xy[:, 0].min() - margin) / res) * res
    x1 = np.ceil((xy[:, 0].max() + margin) / res) * res
    y0 = np.floor((xy[:, 1].min() - margin) / res) * res
    y1 = np.ceil((xy[:, 1].max() + margin) / res) * res
    width = int(round((x1 - x0) / res))
    height = int(round((y1 - y0) / res))
    t = [[res, 0.0, float(x0)], [0.0, -res, float(y1)], [0.0, 0.0, 1.0]]
    return {"resolution": res, "height": height, "width": width, "T_world_grid": t}


def cell_centers(geom: dict[str, Any], rows: slice) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(geom["T_world_grid"])
    r = np.arange(rows.start, rows.stop) + 0.5
    c = np.arange(geom["width"]) + 0.5
    cc, rr = np.meshgrid(c, r)
    return t[0, 0] * cc + t[0, 2], t[1, 1] * rr + t[1, 2]


def write_grid(world: World, geom: dict[str, Any], path: Path) -> None:
    """Evaluate the truth grids in bands of rows (memory bounded by one band at a time)."""
    h, w = geom["height"], geom["width"]
    terrain = np.empty((h, w), np.float32)
    neg = np.empty((h, w), np.uint8)
    pos = np.empty((h, w), np.uint8)
    road = np.empty((h, w), np.uint8)
    cost = np.empty((h, w), np.float32)
    band = max(1, 200_000 // max(w, 1))
    for r0 in range(0, h, band):
        rows = slice(r0, min(h, r0 + band))
        x, y = cell_centers(geom, rows)
        located = world.road.locate(x, y)  # one road lookup for the four layers
        terrain[rows] = world.height(x, y, located=located)
        neg[rows] = world.negative_mask(x, y)
        pos[rows] = world.positive_mask(x, y, TILE)
        road[rows] = world.road_mask(x, y, located=located)
        cost[rows] = true_cost(world, x, y, pos[rows], located=located)
    with open(path, "wb") as f:
        np.savez_compressed(f, terrain=terrain, negative_obstacles=neg, positive_obstacles=pos,
                            road=road, true_cost=cost)


def _parquet(df: pd.DataFrame, path: Path) -> None:
    df.to_parquet(path, index=False, compression="zstd")


def write_truth(out: Path, *, world: World, traj: Trajectory, gnss: GnssFixes,
                scans: list[tuple[int, int]], start_ns: int, meta: dict[str, Any]) -> None:
    """Write every ground-truth file into the folder ``out`` (created)."""
    out.mkdir(parents=True)
    cfg = world.config
    t_ns = start_ns + np.round(traj.t * 1e9).astype(np.int64)
    q = traj.quat
    _parquet(pd.DataFrame({
        "t_ns": t_ns, "x": traj.position[:, 0], "y": traj.position[:, 1],
        "z": traj.position[:, 2], "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3],
        "speed": traj.speed, "steer": traj.steer, "s": traj.s,
    }), out / "poses.parquet")
    (out / "poses.tum").write_text(format_tum(t_ns, traj.position, q))
    step = np.hypot(*np.diff(traj.position[:, :2], axis=0).T)
    dist = np.concatenate([[0.0], np.cumsum(step)])
    grid_d = np.arange(0.0, dist[-1], 0.25)
    t_path = np.interp(grid_d, dist, traj.t)
    p_path, r_path = traj.pose_at(t_path)
    _parquet(pd.DataFrame({
        "distance": grid_d, "t_ns": start_ns + np.round(t_path * 1e9).astype(np.int64),
        "x": p_path[:, 0], "y": p_path[:, 1], "z": p_path[:, 2],
        "yaw": r_path.as_euler("ZYX")[:, 0],
    }), out / "path.parquet")
    road = world.road
    _parquet(pd.DataFrame({"s": road.s, "x": road.xy[:, 0], "y": road.xy[:, 1],
                           "heading": road.heading, "half_width": road.half_width}),
             out / "road.parquet")
    geom = grid_geometry(traj.position[:, :2], cfg.truth.margin, cfg.truth.resolution)
    t = np.asarray(geom["T_world_grid"])
    x0, y1 = t[0, 2], t[1, 2]
    x1 = x0 + geom["width"] * geom["resolution"]
    y0 = y1 - geom["height"] * geom["resolution"]
    # Pits and obstacles of the road ahead beyond the grid are not part of this drive's truth.
    pits = [p for p in world.pits
            if x0 - p.radius <= p.x <= x1 + p.radius and y0 - p.radius <= p.y <= y1 + p.radius]
    pit_cols = ["kind", "x", "y", "yaw", "half_length", "half_width", "depth", "s", "d", "wall"]
    _parquet(pd.DataFrame([{c: getattr(p, c) for c in pit_cols} for p in pits],
                          columns=pit_cols), out / "pits.parquet")
    ob_cols = ["kind", "x", "y", "z", "radius", "height", "crown_radius"]
    obstacles = world.obstacles_in_box(x0, y0, x1, y1, TILE)
    _parquet(pd.DataFrame([{c: getattr(o, c) for c in ob_cols} for o in obstacles],
                          columns=ob_cols), out / "obstacles.parquet")
    g_ns = start_ns + np.round(gnss.t * 1e9).astype(np.int64)
    _parquet(pd.DataFrame({
        "t_ns": g_ns, "true_e": gnss.true_enu[:, 0], "true_n": gnss.true_enu[:, 1],
        "true_u": gnss.true_enu[:, 2], "bias_e": gnss.bias_enu[:, 0],
        "bias_n": gnss.bias_enu[:, 1], "bias_u": gnss.bias_enu[:, 2],
    }), out / "gnss.parquet")
    _parquet(pd.DataFrame(scans, columns=["stamp_ns", "n_points"]).rename_axis("index")
             .reset_index(), out / "scans.parquet")
    write_grid(world, geom, out / GRID)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    info = {
        "format": TRUTH_FORMAT,
        "version": TRUTH_VERSION,
        "world_frame": "ENU at the datum (x east, y north, z up, metres)",
        "datum": {"lat": cfg.gnss.datum_lat, "lon": cfg.gnss.datum_lon,
                  "alt": cfg.gnss.datum_alt},
        "grid": geom,
        "summary": {
            "scenario": cfg.scenario,
            "seed": cfg.seed,
            "duration_s": float(traj.t[-1]),
            "distance_m": float(dist[-1]),
            "scans": len(scans),
            "pits": len(pits),
            "obstacles": len(obstacles),
        },
        **meta,
        "files": sorted(p.name for p in out.iterdir()) + ["truth.json"],
    }
    schemas.check("sim_truth", info, str(out / "truth.json"))
    (out / "truth.json").write_text(json.dumps(info, indent=2) + "\n")
