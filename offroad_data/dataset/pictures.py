"""Pictures of scenes: a scene's height map with its demonstration, contact sheets, and one
scene's demonstrations of every behaviour (``offroad-data render``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from offroad_data.dataset.inspect import behaviours_of
from offroad_data.dataset.shards import read_info, read_scenes, tensor_numpy
from offroad_data.drawing import colorize, write_png
from offroad_data.errors import OffroadDataError


def scene_image(features: np.ndarray, channels: list[str], *, trajectory=None, lattice_path=None,
                start=None, goal=None, labels=None, label_names=(), resolution: float = 0.25,
                scale: int = 4, title: str = "") -> np.ndarray:
    """A scene's max height (viridis, unobserved black) with its demonstration drawn on it.

    Orange: the continuous trajectory; white dots: the lattice path; green: start; red
    circle: goal; magenta outline: detected negative obstacles, thin red: the truth's; yellow
    outline: the detected road, thin grey: the truth's; with a 5 m scale bar.
    """
    hmax = features[channels.index("max_height")]
    obs = features[channels.index("observed")] > 0
    img = colorize(np.where(obs, hmax, 0.0), -1.0, 1.5, obs)
    size = hmax.shape[0]
    img = cv2.resize(img, (size * scale, size * scale), interpolation=cv2.INTER_NEAREST)
    if labels is not None:
        outlines = {"road_truth": ((170, 170, 170), 1), "road": ((60, 230, 250), 1),
                    "negative_obstacle_truth": ((40, 40, 230), 1),
                    "negative_obstacle": ((230, 60, 230), 2)}  # drawn in this order
        for name, (colour, width) in outlines.items():
            if name in label_names:
                mask = cv2.resize(labels[list(label_names).index(name)].astype(np.uint8),
                                  (size * scale, size * scale), interpolation=cv2.INTER_NEAREST)
                contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                cv2.drawContours(img, contours, -1, colour, width)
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
    feats = tensor_numpy(table, "features")
    labels = tensor_numpy(table, "labels")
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
    return write_png(png, sheet)


BEHAVIOR_COLOURS = {"expert": (0, 140, 255), "avoid": (80, 220, 80),
                    "cross-blocking": (255, 200, 0), "cross-all": (255, 60, 230)}


def render_behaviors(folders: list[str | Path], png: str | Path, scene_id: str,
                     scale: int = 6) -> Path:
    """One scene's demonstrations of every behaviour found in the datasets, on its height map:
    expert orange, avoid green, cross-blocking cyan, cross-all magenta."""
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
    return write_png(png, img)
