"""The picture of a simulated drive: its ground truth beside the LiDAR map made with the true
poses (``offroad-data inspect BAG --png``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from offroad_data.drawing import colorize, scale_bar, write_png
from offroad_data.ingest.bags import messages, open_bag, stamp_ns
from offroad_data.ingest.pointcloud import cloud_to_array
from offroad_data.sim.truthfile import (
    read_truth_grids,
    read_truth_info,
    read_truth_poses,
    truth_dir_for,
)

MAX_SIDE = 1400  # pixels


def load_truth(bag: Path) -> tuple[dict, dict[str, np.ndarray], pd.DataFrame]:
    """truth.json, the grids and the poses of the simulated drive behind ``bag``."""
    folder = truth_dir_for(Path(bag))
    return read_truth_info(folder), read_truth_grids(folder), read_truth_poses(folder)


def _to_px(T: np.ndarray, xy: np.ndarray, scale: float) -> np.ndarray:
    col = (xy[:, 0] - T[0, 2]) / T[0, 0]
    row = (xy[:, 1] - T[1, 2]) / T[1, 1]
    return np.stack([col * scale, row * scale], axis=1).round().astype(np.int32)


def lidar_max_height(bag: Path, info: dict, poses: pd.DataFrame, shape: tuple[int, int],
                     T: np.ndarray) -> np.ndarray:
    """Max point height per truth cell, every point placed with the true pose at its time."""
    t = (poses["t_ns"].to_numpy() - poses["t_ns"].iloc[0]) * 1e-9
    t0_ns = int(poses["t_ns"].iloc[0])
    rot = Slerp(t, Rotation.from_quat(poses[["qx", "qy", "qz", "qw"]].to_numpy()))
    pos = poses[["x", "y", "z"]].to_numpy()
    lidar_topic = info["topics"]["lidar"]
    frame = info["frames"][info["lidar"]["frame_id"]]
    mount_p = np.array(frame["xyz"])
    mount_r = Rotation.from_quat(frame["quat_xyzw"])
    out = np.full(shape, -np.inf, np.float32)
    with open_bag([bag]) as reader:
        for _, _, msg in messages(reader, lidar_topic):
            pts = cloud_to_array(msg)
            stamp = stamp_ns(msg)
            tp = np.clip((stamp - t0_ns) * 1e-9 + pts["time"].astype(np.float64), t[0], t[-1])
            xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
            base_p = np.stack([np.interp(tp, t, pos[:, k]) for k in range(3)], 1)
            world = base_p + rot(tp).apply(mount_r.apply(xyz) + mount_p)
            col = ((world[:, 0] - T[0, 2]) / T[0, 0]).astype(np.int64)
            row = ((world[:, 1] - T[1, 2]) / T[1, 1]).astype(np.int64)
            ok = (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
            np.maximum.at(out, (row[ok], col[ok]), world[ok, 2].astype(np.float32))
    return out


def render_drive(bag: str | Path, png: str | Path) -> Path:
    """Two panels: true terrain with road, pits, obstacles and path; LiDAR max-height map.

    The driven path is orange, its start a green circle; north is up.
    """
    bag = Path(bag)
    info, grids, poses = load_truth(bag)
    T = np.asarray(info["grid"]["T_world_grid"])
    terrain = grids["terrain"]
    lo, hi = np.percentile(terrain, [1, 99])
    hi = hi + 0.5
    truth_img = colorize(terrain, lo, hi)
    road = grids["road"].astype(bool)
    edge = road ^ cv2.erode(road.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    truth_img[edge] = (200, 200, 200)
    truth_img[grids["positive_obstacles"].astype(bool)] = (255, 255, 255)
    truth_img[grids["negative_obstacles"].astype(bool)] = (40, 40, 230)
    lidar = lidar_max_height(bag, info, poses, terrain.shape, T)
    seen = np.isfinite(lidar)
    lidar_img = colorize(np.where(seen, lidar, lo), lo, hi, seen)
    h, w = terrain.shape
    scale = min(1.0, MAX_SIDE / max(h, w))
    size = (max(1, int(w * scale)), max(1, int(h * scale)))
    panels = []
    path_px = _to_px(T, poses[["x", "y"]].to_numpy()[::10], scale)
    for img, title in ((truth_img, "ground truth: terrain, road edge, pits (red), obstacles"),
                       (lidar_img, "LiDAR max height, true poses")):
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        cv2.polylines(img, [path_px.reshape(-1, 1, 2)], False, (0, 140, 255), 2)
        cv2.circle(img, tuple(int(v) for v in path_px[0]), 6, (80, 220, 80), 2)  # start
        scale_bar(img, info["grid"]["resolution"] / scale)
        cv2.putText(img, title, (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1,
                    cv2.LINE_AA)
        panels.append(img)
    sheet = np.concatenate(panels, axis=0 if w > h else 1)
    return write_png(png, sheet)
