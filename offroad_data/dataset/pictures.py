"""Pictures: a simulated drive's ground truth beside the LiDAR map made with the true poses."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation, Slerp

from offroad_data.errors import OffroadDataError
from offroad_data.ingest.baginfo import POINTCLOUD2, bag_format
from offroad_data.ingest.pointcloud import cloud_to_array
from offroad_data.ingest.rostypes import typestore
from offroad_data.sim.truth import read_truth_info, truth_dir_for

MAX_SIDE = 1400  # pixels


def load_truth(bag: Path) -> tuple[dict, dict[str, np.ndarray], pd.DataFrame]:
    """truth.json, the grids and the poses of the simulated drive behind ``bag``."""
    folder = truth_dir_for(Path(bag))
    info = read_truth_info(folder)
    with np.load(folder / "grid.npz") as z:
        grids = {k: z[k] for k in z.files}
    poses = pd.read_parquet(folder / "poses.parquet")
    return info, grids, poses


def colorize(height: np.ndarray, lo: float, hi: float, valid: np.ndarray | None = None
             ) -> np.ndarray:
    """Viridis colours with a light hillshade; invalid cells black."""
    z = np.nan_to_num(height, nan=lo)
    t = np.clip((z - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((t * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS).astype(np.float32)
    gy, gx = np.gradient(z)
    shade = np.clip(1.0 - 3.0 * (gx - gy), 0.55, 1.25)
    img = np.clip(img * shade[..., None], 0, 255).astype(np.uint8)
    if valid is not None:
        img[~valid] = 0
    return img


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
    fmt = bag_format(bag)
    with AnyReader([bag], default_typestore=typestore(fmt)) as reader:
        conns = [c for c in reader.connections if c.topic == lidar_topic
                 and c.msgtype == POINTCLOUD2]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            pts = cloud_to_array(msg)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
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
        _scale_bar(img, info["grid"]["resolution"] / scale)
        cv2.putText(img, title, (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1,
                    cv2.LINE_AA)
        panels.append(img)
    sheet = np.concatenate(panels, axis=0 if w > h else 1)
    png = Path(png)
    if not cv2.imwrite(str(png), sheet):
        raise OffroadDataError(f"cannot write picture {png}")
    return png


def _scale_bar(img: np.ndarray, metres_per_px: float) -> None:
    length_m = 10.0
    px = int(round(length_m / metres_per_px))
    h = img.shape[0]
    cv2.rectangle(img, (10, h - 24), (10 + px, h - 18), (255, 255, 255), -1)
    cv2.putText(img, f"{length_m:.0f} m", (14 + px, h - 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (255, 255, 255), 1, cv2.LINE_AA)


def scene_image(features: np.ndarray, channels: list[str], *, trajectory=None, lattice_path=None,
                start=None, goal=None, labels=None, label_names=(), resolution: float = 0.25,
                scale: int = 4, title: str = "") -> np.ndarray:
    """A scene's max height (viridis, unobserved black) with its demonstration drawn on it.

    Orange: the continuous trajectory; white dots: the lattice path; green: start; red
    circle: goal; magenta outline: detected negative obstacles, thin red: the truth's; with a
    5 m scale bar.
    """
    hmax = features[channels.index("max_height")]
    obs = features[channels.index("observed")] > 0
    img = colorize(np.where(obs, hmax, 0.0), -1.0, 1.5, obs)
    size = hmax.shape[0]
    img = cv2.resize(img, (size * scale, size * scale), interpolation=cv2.INTER_NEAREST)
    if labels is not None:
        for k, name in enumerate(label_names):
            if name.startswith("negative_obstacle"):
                mask = cv2.resize(labels[k].astype(np.uint8), (size * scale, size * scale),
                                  interpolation=cv2.INTER_NEAREST)
                contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                colour = (40, 40, 230) if name.endswith("_truth") else (230, 60, 230)
                cv2.drawContours(img, contours, -1, colour, 1 if name.endswith("_truth") else 2)
    if trajectory is not None and len(trajectory) > 1:
        pts = (np.asarray(trajectory)[:, :2] * scale).round().astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, (0, 140, 255), 1, cv2.LINE_AA)
    if lattice_path is not None:
        for r, c, _ in np.asarray(lattice_path):
            cv2.circle(img, (int((c + 0.5) * scale), int((r + 0.5) * scale)), 1,
                       (255, 255, 255), -1)
    if start is not None:
        cv2.circle(img, (int((start[1] + 0.5) * scale), int((start[0] + 0.5) * scale)), 5,
                   (80, 220, 80), 2)
    if goal is not None:
        cv2.circle(img, (int((goal[1] + 0.5) * scale), int((goal[0] + 0.5) * scale)), 5,
                   (60, 60, 255), 2)
    h = img.shape[0]
    px = int(round(5.0 / resolution * scale))
    cv2.rectangle(img, (6, h - 14), (6 + px, h - 10), (255, 255, 255), -1)
    cv2.putText(img, "5 m", (10 + px, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                cv2.LINE_AA)
    if title:
        cv2.putText(img, title, (6, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return img


def render_dataset(folder: str | Path, png: str | Path, *, scene_id: str | None = None,
                   grid: tuple[int, int] | None = None) -> Path:
    """One scene (``scene_id``) or a contact sheet of the first rows x cols scenes."""
    from offroad_data.dataset.shards import read_info, read_scenes

    info = read_info(Path(folder))
    table = read_scenes(Path(folder))
    ids = table.column("scene_id").to_pylist()
    if scene_id is not None:
        if scene_id not in ids:
            raise OffroadDataError(f"{folder}: no scene {scene_id!r} (first ids: "
                                   f"{', '.join(ids[:5])})")
        picks = [ids.index(scene_id)]
        rows, cols = 1, 1
    else:
        rows, cols = grid or (4, 4)
        picks = list(range(min(len(ids), rows * cols)))
    feats = table.column("features").combine_chunks().to_numpy_ndarray()
    labels = table.column("labels").combine_chunks().to_numpy_ndarray()
    tiles = []
    for k in picks:
        rec = table.slice(k, 1).to_pylist()[0]
        traj = np.array([[p["col"], p["row"]] for p in rec["trajectory"]])
        path = np.array([[s["row"], s["col"], s["orientation"]] for s in rec["lattice_path"]])
        tiles.append(scene_image(
            feats[k], info["channels"], trajectory=traj, lattice_path=path,
            start=(rec["start"]["row"], rec["start"]["col"]),
            goal=(rec["goal"]["row"], rec["goal"]["col"]), labels=labels[k],
            label_names=info["labels"], resolution=info["grid"]["resolution"],
            title=f"{rec['scene_id']} {','.join(rec['tags'])}"))
    blank = np.zeros_like(tiles[0])
    tiles += [blank] * (rows * cols - len(tiles))
    sheet = np.concatenate([np.concatenate(tiles[r * cols:(r + 1) * cols], axis=1)
                            for r in range(rows)], axis=0)
    png = Path(png)
    if not cv2.imwrite(str(png), sheet):
        raise OffroadDataError(f"cannot write picture {png}")
    return png


BEHAVIOR_COLOURS = {"expert": (0, 140, 255), "avoid": (80, 220, 80),
                    "cross-blocking": (255, 200, 0), "cross-all": (255, 60, 230)}


def render_behaviors(folders: list[str | Path], png: str | Path, scene_id: str,
                     scale: int = 6) -> Path:
    """One scene's demonstrations of every behaviour found in the datasets, on its height map:
    expert orange, avoid green, cross-blocking cyan, cross-all magenta."""
    from offroad_data.dataset.shards import read_info
    from offroad_data.demos.split import behaviours_of

    found = behaviours_of(folders, scene_id)
    folder0, base = found[0]
    info = read_info(Path(folder0))
    img = scene_image(base.features, info["channels"], start=base.start, goal=base.goal,
                      labels=base.labels, label_names=info["labels"],
                      resolution=info["grid"]["resolution"], scale=scale,
                      title=base.derived_from or base.scene_id)
    y = 34
    for k, (_, row) in enumerate(found):  # earlier ones drawn wider, so equal paths all show
        colour = BEHAVIOR_COLOURS.get(row.behavior, (255, 255, 255))
        pts = ((row.lattice_path[:, [1, 0]] + 0.5) * scale).round().astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour,
                      2 + 2 * (len(found) - 1 - k), cv2.LINE_AA)
        cv2.putText(img, row.behavior, (8, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1,
                    cv2.LINE_AA)
        y += 18
    png = Path(png)
    if not cv2.imwrite(str(png), img):
        raise OffroadDataError(f"cannot write picture {png}")
    return png
