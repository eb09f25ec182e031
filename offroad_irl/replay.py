"""A drive replayed as the vehicle saw it: ``offroad-irl costmap MODEL --bag BAG --online``.

The bag is mapped sweep by sweep (the mapping stage of ``build``, registration included),
and after each sweep, from the map as it is then (only what was seen so far):

1. the window ahead: the 100 x 100 heading-up window of the dataset's online scenes, the
   vehicle 1 m above the middle of its bottom edge (``windows.window_transform``), its
   channels sampled as a scene's are (``scenes.features_from_map``);
2. the detected labels, online: the build's road and negative-obstacle detectors run on a
   north-up patch of the map round the window (``PATCH_M`` a side), the road seeded by the
   trajectory driven so far, the pits looked for near that road (the build looks near the
   whole drive's path, which an online planner does not know yet), read at the window's
   cells;
3. the cost map: the network on the window;
4. the path: the lattice path of highest reward (``latticepaths.best_path``, the plan of ``eval``)
   from the vehicle to the point ``goal_ahead`` metres further along the driven trajectory
   (the farthest point of it still inside the window where that one is not).

Steps 1-3 run inside the mapping loop; step 4 needs the goal, a point of the trajectory yet
to be driven, so the paths are planned once the drive's poses are known, each on its
sweep's cost map (the same computation a vehicle that knows its goal makes, timed per
sweep all the same).

It writes ``--out``: a bag in the input's format (``replay.bag`` for ROS1, ``replay/`` for
ROS2 with the input's storage, sqlite3 or mcap) holding every input message and, per sweep,
``/traversability/costmap`` (``nav_msgs/OccupancyGrid``), ``/traversability/path``
(``nav_msgs/Path``) and ``/tf`` (``map`` -> ``base_link``, the registered pose); with
``video``, an MP4 of one frame per sweep (height, cost, path); and ``replay.json``: the
timings per sweep and part, and for a simulated bag with ground truth, for every true pit on
the road the vehicle passed, whether the path planned 5 m and 10 m before it enters it.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.atomic import atomic_write
from offroad_data.dataset.labels import DETECTED_LABELS, LABEL_PREFIX, read_grid
from offroad_data.dataset.scenes import CHANNELS, GROUND_WINDOW_M, channels_of_samples
from offroad_data.dataset.windows import cell_centers_world, window_transform, world_to_grid
from offroad_data.groundtruth import Truth
from offroad_data.lattice import Lattice
from offroad_irl import __version__
from offroad_irl.costmap import CostModel, load_model
from offroad_irl.errors import OffroadIrlError

PATCH_M = 36.0  # side of the north-up patch the online detectors run on, metres: the least
# that holds the heading-up 25 m window at any heading (its diagonal, 35.4 m, and a cell)
COSTMAP_TOPIC = "/traversability/costmap"
PATH_TOPIC = "/traversability/path"
TF_TOPIC = "/tf"
MAP_FRAME, BASE_FRAME = "map", "base_link"
COST_MAX = 20.0  # the cost shown as 100 in the occupancy grid (higher costs too)
BEFORE_M = (5.0, 10.0)  # a pit's entry is judged on the paths planned this far before it


@dataclass
class Sweep:
    """What one sweep gave: its window, cost map and the time each part took."""

    stamp_ns: int
    pose: np.ndarray  # (4, 4) world <- base_link, registered
    T: np.ndarray  # (3, 3) the window's T_world_grid
    cost: np.ndarray  # (H, W) float32
    seen: np.ndarray  # (H, W) bool
    height: np.ndarray  # (H, W) float32, max height relative to the vehicle (for the video)
    times: dict[str, float] = field(default_factory=dict)
    path: np.ndarray | None = None  # (L, 3) row, col, orientation
    goal: tuple[int, int] | None = None


class OnlineCostmap:
    """The ``on_scan`` callback of the mapping chain: steps 1-3 of the module's doc.

    The callback only reads the map (the window's cells and the labels' patch, a few
    milliseconds); the rest (channels, detectors, network) works on those copies, on a
    worker thread where ``pipelined``, while the mapping goes on with the next sweep, as a
    vehicle's two cores would (numpy, scipy and torch leave the interpreter lock while they
    compute). The results are the same either way: each sweep's work reads only its own
    copies of the map.
    """

    def __init__(self, model: CostModel, build_cfg: Any, lattice: Lattice, *,
                 pipelined: bool = True) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self.model, self.cfg = model, build_cfg
        self.windows = build_cfg.scenes.windows
        self.lattice = lattice
        self._futures: list[Any] = []
        self._path_xy: list[np.ndarray] = []
        self._last_map = time.perf_counter()
        self._pool = ThreadPoolExecutor(1) if pipelined else None
        self.first_t: float | None = None
        self.loop_s = 0.0
        self.labels = any(n.startswith(LABEL_PREFIX) for n in model.channels)
        missing = [n for n in model.channels
                   if n not in CHANNELS and n not in {LABEL_PREFIX + d for d in DETECTED_LABELS}]
        if missing:
            raise OffroadIrlError(f"the model ({model.source}) needs the channel"
                                  f"{'s' if len(missing) > 1 else ''} {', '.join(missing)}, "
                                  "which a drive's LiDAR map cannot provide")

    def __call__(self, rec: Any, hm: Any) -> None:
        t0 = time.perf_counter()
        # reading, deskewing, registering and accumulating the sweep (the first one's time
        # holds the opening of the bag too, so it is not counted)
        times = {"map_s": t0 - self._last_map} if self._futures else {}
        if self.first_t is None:
            self.first_t = t0
        xy = rec.pose[:2, 3].copy()
        self._path_xy.append(xy)
        heading = float(np.arctan2(rec.pose[1, 0], rec.pose[0, 0]))
        T = window_transform(xy, heading, self.windows)
        n = self.windows.size
        window = hm.sample(cell_centers_world(T, n))
        patch = _patch(hm, T, n) if self.labels else None
        times["read_s"] = time.perf_counter() - t0
        args = (rec.stamp_ns, rec.pose.copy(), T, window, patch, np.asarray(self._path_xy),
                hm.res, times)
        self._futures.append(self._pool.submit(self._compute, *args) if self._pool
                             else _Done(self._compute(*args)))
        self._last_map = time.perf_counter()

    def _compute(self, stamp_ns: int, pose: np.ndarray, T: np.ndarray, window: dict,
                 patch: tuple | None, driven: np.ndarray, res: float,
                 times: dict[str, float]) -> Sweep:
        from offroad_data.dataset.build import detected_masks

        n = self.windows.size
        t1 = time.perf_counter()
        feats = channels_of_samples(window, (n, n), float(pose[2, 3]),
                                    round(GROUND_WINDOW_M / self.windows.resolution))
        by_name = {name: feats[k] for k, name in enumerate(CHANNELS)}
        t2 = time.perf_counter()
        times["channels_s"] = t2 - t1
        if patch is not None:
            grids, t_patch = patch
            masks = detected_masks(grids, t_patch, driven, self.cfg, online=True)
            xy = cell_centers_world(T, n)
            for name, mask in zip(DETECTED_LABELS, masks, strict=True):
                by_name[LABEL_PREFIX + name] = (read_grid(mask, t_patch, xy).reshape(n, n)
                                                > 0).astype(np.float32)
        t3 = time.perf_counter()
        times["labels_s"] = t3 - t2
        x = np.stack([by_name[c] for c in self.model.channels])[None].astype(np.float32)
        cost = self.model.run(x)[0]
        times["network_s"] = time.perf_counter() - t3
        seen = (by_name["observed"] > 0) | (by_name["free_space"] > 0)
        return Sweep(stamp_ns, pose, T, cost.astype(np.float32), seen,
                     by_name["max_height"].copy(), times)

    def finish(self) -> list[Sweep]:
        """Every sweep's result, in order (waiting for the worker); ``loop_s`` the time from
        the first sweep's arrival to the last one's cost map."""
        out = [f.result() for f in self._futures]
        if self._pool is not None:
            self._pool.shutdown()
        self.loop_s = time.perf_counter() - (self.first_t or time.perf_counter())
        return out


class _Done:
    def __init__(self, value: Any) -> None:
        self.value = value

    def result(self) -> Any:
        return self.value


def _patch(hm: Any, T: np.ndarray, n: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The map's channels on a north-up patch of ``PATCH_M`` round the window (its cells
    the map's own), and the patch's T_world_grid: where the online detectors run."""
    res = hm.res
    centre = (T @ np.array([n / 2, n / 2, 1.0]))[:2]
    half = int(round(PATCH_M / res / 2))
    i0, j0 = (int(np.floor(v / res)) - half for v in centre)  # world cell of the corner
    side = 2 * half
    cols = (np.arange(side) + i0 + 0.5) * res
    rows = (j0 + side - 0.5 - np.arange(side)) * res  # row 0 at the north edge
    cx, ry = np.meshgrid(cols, rows)
    grids = {k: v.reshape(side, side) for k, v in
             hm.sample(np.stack([cx.ravel(), ry.ravel()], 1)).items()}
    t_patch = np.array([[res, 0.0, i0 * res], [0.0, -res, (j0 + side) * res], [0.0, 0.0, 1.0]])
    return grids, t_patch


def start_state(lattice: Lattice, T: np.ndarray, pose: np.ndarray, size: int
                ) -> tuple[int, int, int]:
    """The vehicle's lattice state in its window: its cell and the orientation nearest its
    heading seen in the grid (up, for a heading-up window)."""
    col, row = world_to_grid(T, pose[None, :2, 3])[0]
    fwd = pose[:2, 0]
    dcol, drow = np.linalg.solve(T[:2, :2], fwd)
    angle = math.atan2(-drow, dcol)  # counter-clockwise from (0, +1) as seen on the picture
    diff = np.angle(np.exp(1j * (np.asarray(lattice.headings) - angle)))
    r, c = (min(size - 1, max(0, int(np.floor(v)))) for v in (row, col))
    return r, c, int(np.argmin(np.abs(diff)))


def goal_cell(T: np.ndarray, size: int, s: np.ndarray, xy: np.ndarray, s_now: float,
              ahead: float) -> tuple[int, int] | None:
    """The cell of the trajectory point ``ahead`` metres past arc length ``s_now``, or of
    the farthest point before it still inside the window (None: none ahead is inside)."""
    k0 = int(np.searchsorted(s, s_now))
    k1 = int(np.searchsorted(s, s_now + ahead, side="right"))
    g = world_to_grid(T, xy[k0:max(k1, k0 + 1)])
    inside = (g[:, 0] >= 0) & (g[:, 0] < size) & (g[:, 1] >= 0) & (g[:, 1] < size)
    if not inside.any():
        return None
    # the run inside the window from the vehicle on: up to where the trajectory first leaves
    out = np.flatnonzero(~inside)
    last = (out[0] - 1) if len(out) else len(g) - 1
    if last < 0:
        return None
    col, row = g[last]
    return int(np.floor(row)), int(np.floor(col))


def plan_paths(sweeps: list[Sweep], result: Any, lattice: Lattice, move_reward: str,
               ahead: float, size: int) -> None:
    """Step 4: each sweep's path to its goal on its cost map, timed."""
    import torch

    from offroad_irl.latticepaths import best_path

    t_ns, p = result.dense_trajectory(0.02)
    xy = p[:, :2]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    for sw in sweeps:
        t0 = time.perf_counter()
        k = min(int(np.searchsorted(t_ns, sw.stamp_ns)), len(s) - 1)
        goal = goal_cell(sw.T, size, s, xy, float(s[k]), ahead)
        start = start_state(lattice, sw.T, sw.pose, size)
        if goal is not None and goal != start[:2]:
            reward = -torch.from_numpy(sw.cost[None].astype(np.float64))
            sw.path = best_path(reward, torch.tensor([start]), torch.tensor([goal]), lattice,
                                move_reward)[0]
            sw.goal = goal
        sw.times["path_s"] = time.perf_counter() - t0


def pit_entries(truth: Truth, result: Any, sweeps: list[Sweep], size: int) -> dict[str, Any]:
    """For every true pit on the road within 2 m of the driven trajectory: whether the path
    planned ``BEFORE_M`` metres before the vehicle reached it (the sweep nearest that point
    of the trajectory, before it) enters the pit (the truth moved onto the map by the offset
    between the true and the estimated pose, as the scenes' truth labels are)."""
    from scipy import ndimage

    from offroad_data.dataset.labels import TruthLabels

    labels = TruthLabels.of(truth, result)
    T_truth, grids, offset = labels.T_grid, labels.grids, labels.offset
    negative, road = grids[0] > 0, grids[2] > 0
    groups, n = ndimage.label(negative & ndimage.binary_dilation(road, iterations=2),
                              structure=np.ones((3, 3)))
    if n == 0:
        return {"pits": 0}
    t_ns, p = result.dense_trajectory(0.02)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))])
    stamps = np.array([sw.stamp_ns for sw in sweeps])
    rr, cc = np.nonzero(groups)
    cells = np.stack([cc + 0.5, rr + 0.5, np.ones(len(rr))])
    world = (T_truth @ cells)[:2].T
    label_of = groups[rr, cc]
    # the (estimated) trajectory in true coordinates (the offset drifts slowly: every 0.5 s)
    true_traj = p[:, :2] + np.array([offset(float(t)) for t in t_ns[::25]]).repeat(
        25, axis=0)[:len(t_ns)]
    rows: list[dict[str, Any]] = []
    for g in range(1, n + 1):
        pts = world[label_of == g]  # true world positions of the pit's cells
        centre = pts.mean(0)
        d = np.hypot(*(true_traj - centre).T)  # where the trajectory passes the pit
        k = int(np.argmin(d))
        if d[k] > 2.0 + 0.5 * np.ptp(pts, axis=0).max():
            continue  # a pit the vehicle did not pass by
        row: dict[str, Any] = {"pit": g, "centre_m": [float(v) for v in centre],
                               "cells": int(len(pts)), "distance_m": float(d[k])}
        for before in BEFORE_M:
            j = int(np.searchsorted(s, s[k] - before, side="right")) - 1
            if j < 0:
                row[f"entered_{before:g}m"] = None
                continue
            i = int(np.searchsorted(stamps, t_ns[j], side="right")) - 1
            sw = sweeps[i] if i >= 0 else None
            if sw is None or sw.path is None:
                row[f"entered_{before:g}m"] = None
                continue
            # the pit's true cells onto the map, then into the sweep's window
            on_map = pts - offset(float(sw.stamp_ns))
            g_cells = np.floor(world_to_grid(sw.T, on_map)).astype(int)
            pit_set = {(int(r), int(c)) for c, r in g_cells}
            row[f"entered_{before:g}m"] = any((int(a), int(b)) in pit_set
                                               for a, b in sw.path[:, :2])
        rows.append(row)
    out: dict[str, Any] = {"pits": len(rows), "by_pit": rows}
    for before in BEFORE_M:
        judged = [r[f"entered_{before:g}m"] for r in rows if r[f"entered_{before:g}m"] is not None]
        out[f"judged_{before:g}m"] = len(judged)
        out[f"entered_share_{before:g}m"] = float(np.mean(judged)) if judged else None
    return out


def occupancy(cost: np.ndarray, seen: np.ndarray, cost_max: float) -> np.ndarray:
    """The cost as occupancy values: 0-100 linear in the cost up to ``cost_max`` (and 100
    above it), -1 where unseen; (H, W) int8, rows as in the window."""
    occ = np.clip(np.round(100.0 * cost / cost_max), 0, 100).astype(np.int8)
    return np.where(seen, occ, np.int8(-1)).astype(np.int8)


def grid_origin(T: np.ndarray, size: int) -> tuple[np.ndarray, float]:
    """The OccupancyGrid's origin (x, y) and yaw for a window: its cell (i, j) is the
    window's cell (row size - 1 - j, col i), so that x runs along the columns and y up the
    rows (a right-handed frame; the window's rows run down the picture)."""
    corner = (T @ np.array([0.0, float(size), 1.0]))[:2]  # (col 0, row size): bottom-left
    x_axis = T[:2, 0]
    return corner, float(math.atan2(x_axis[1], x_axis[0]))


def _quat_yaw(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def _quat_of(R: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return float(x), float(y), float(z), float(w)


class ReplayBag:
    """The output bag: the input's messages copied as they are, and the replay's topics."""

    def __init__(self, src: Path | None, fmt: str, out: Path) -> None:
        from offroad_data.sim.bagwrite import BagSink

        self.src, self.fmt = src, fmt  # src None: no input bag (a KITTI drive)
        storage = "sqlite3"
        if fmt == "ros2" and src is not None:
            storage = "mcap" if any(src.glob("*.mcap")) else "sqlite3"
        self.sink = BagSink(out, fmt, "none", storage)
        self.storage = storage
        self.sink.add_topic(COSTMAP_TOPIC, "nav_msgs/msg/OccupancyGrid")
        self.sink.add_topic(PATH_TOPIC, "nav_msgs/msg/Path")

    def copy_input(self) -> int:
        """Every message of the input bag, raw, on connections like the input's."""
        writer = self.sink.writer
        n = 0
        if self.src is None:
            self.sink.add_topic(TF_TOPIC, "tf2_msgs/msg/TFMessage")
            return 0
        if self.fmt == "ros1":
            from rosbags.rosbag1 import Reader
        else:
            from rosbags.rosbag2 import Reader
        with Reader(self.src) as reader:
            conns = {}
            for c in reader.connections:
                if self.fmt == "ros1":
                    conns[c.id] = writer.add_connection(
                        c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest,
                        callerid=c.ext.callerid, latching=c.ext.latching)
                else:
                    conns[c.id] = writer.add_connection(
                        c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                        serialization_format=c.ext.serialization_format,
                        offered_qos_profiles=c.ext.offered_qos_profiles)
                if c.topic == TF_TOPIC:
                    self.sink._conns[TF_TOPIC] = conns[c.id]
            for c, t, raw in reader.messages():
                writer.write(conns[c.id], t, raw)
                n += 1
        if TF_TOPIC not in self.sink._conns:
            self.sink.add_topic(TF_TOPIC, "tf2_msgs/msg/TFMessage")
        return n

    def write_sweep(self, sw: Sweep, size: int, res: float, cost_max: float) -> None:
        t = self.sink.types
        stamp = sw.stamp_ns
        occ = occupancy(sw.cost, sw.seen, cost_max)[::-1]  # row j of the grid: window row H-1-j
        origin, yaw = grid_origin(sw.T, size)
        pose_type = t["geometry_msgs/msg/Pose"]
        point, quat = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"]
        qx, qy, qz, qw = _quat_yaw(yaw)
        info = t["nav_msgs/msg/MapMetaData"](
            map_load_time=self.sink.header(stamp, MAP_FRAME, "_").stamp, resolution=float(res),
            width=size, height=size,
            origin=pose_type(position=point(x=float(origin[0]), y=float(origin[1]),
                                            z=float(sw.pose[2, 3])),
                             orientation=quat(x=qx, y=qy, z=qz, w=qw)))
        grid = t["nav_msgs/msg/OccupancyGrid"](
            header=self.sink.header(stamp, MAP_FRAME, COSTMAP_TOPIC), info=info,
            data=np.ascontiguousarray(occ).reshape(-1))
        self.sink.write(COSTMAP_TOPIC, stamp, grid)
        poses = []
        if sw.path is not None:
            heads = self._world_headings(sw)
            for (r, c, _), h in zip(sw.path, heads, strict=True):
                xy = (sw.T @ np.array([c + 0.5, r + 0.5, 1.0]))[:2]
                qx, qy, qz, qw = _quat_yaw(h)
                poses.append(t["geometry_msgs/msg/PoseStamped"](
                    header=self.sink.header(stamp, MAP_FRAME, PATH_TOPIC + "/pose"),
                    pose=pose_type(position=point(x=float(xy[0]), y=float(xy[1]),
                                                  z=float(sw.pose[2, 3])),
                                   orientation=quat(x=qx, y=qy, z=qz, w=qw))))
        self.sink.write(PATH_TOPIC, stamp, t["nav_msgs/msg/Path"](
            header=self.sink.header(stamp, MAP_FRAME, PATH_TOPIC), poses=poses))
        tf = self.sink.tf_static(stamp, TF_TOPIC, [(MAP_FRAME, BASE_FRAME, sw.pose[:3, 3],
                                                    np.array(_quat_of(sw.pose[:3, :3])))])
        self.sink.write(TF_TOPIC, stamp, tf)

    @staticmethod
    def _world_headings(sw: Sweep) -> list[float]:
        """The world heading of each path state: the direction of the move out of it (the
        last state keeps the one before)."""
        path = sw.path
        xy = (sw.T @ np.stack([path[:, 1] + 0.5, path[:, 0] + 0.5, np.ones(len(path))]))[:2].T
        d = np.diff(xy, axis=0)
        if len(d) == 0:
            return [float(np.arctan2(sw.pose[1, 0], sw.pose[0, 0]))]
        heads = list(np.arctan2(d[:, 1], d[:, 0]))
        return [float(h) for h in heads + heads[-1:]]

    def close(self) -> None:
        self.sink.close()


def video_frame(sw: Sweep, scale: int = 3, cost_max: float = COST_MAX) -> np.ndarray:
    """One frame (BGR): the window's max height, its cost and its path side by side."""
    import cv2

    def colour(a: np.ndarray, lo: float, hi: float, cmap: int) -> np.ndarray:
        u8 = np.clip((a - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
        img = cv2.applyColorMap(u8, cmap)
        img[~sw.seen] = (200, 200, 200)
        return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    height = colour(sw.height, -1.0, 1.0, cv2.COLORMAP_VIRIDIS)
    cost = colour(sw.cost, 0.0, cost_max, cv2.COLORMAP_MAGMA)
    plan = cost.copy()
    if sw.path is not None:
        pts = np.stack([(sw.path[:, 1] + 0.5) * scale, (sw.path[:, 0] + 0.5) * scale], 1)
        cv2.polylines(plan, [pts.astype(np.int32)], False, (255, 255, 0), 2)
    if sw.goal is not None:
        cv2.circle(plan, (int((sw.goal[1] + 0.5) * scale), int((sw.goal[0] + 0.5) * scale)), 4,
                   (0, 255, 0), -1)
    frame = np.concatenate([height, cost, plan], axis=1)
    for k, text in enumerate(("height", "cost", "path")):
        cv2.putText(frame, text, (k * frame.shape[1] // 3 + 6, 16), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, (255, 255, 255), 1)
    return frame


def write_video(path: Path, sweeps: list[Sweep], fps: float) -> int:
    import cv2

    frames = [video_frame(sw) for sw in sweeps]
    h, w = frames[0].shape[:2]
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    if not writer.isOpened():
        raise OffroadIrlError(f"{path}: opencv cannot write an MP4 here (no mp4v encoder)")
    for f in frames:
        writer.write(f)
    writer.release()
    tmp.replace(path)
    return len(frames)


def replay(model: str | Path, inputs: Any, out: str | Path, build_cfg: Any, *,
           goal_ahead: float = 20.0, video: Path | None = None, engine: str = "torch",
           device: str = "cpu", cost_max: float = COST_MAX, pipelined: bool = True,
           overwrite: bool = False, progress: bool = False) -> dict[str, Any]:
    """Replay one bag (a list of its files), or a KITTI drive (``ingest.kitti.KittiDrive``:
    its replay is a ROS2 bag, sqlite3, of the replay's topics alone), as the module's doc
    says; returns replay.json's content."""
    import shutil

    from offroad_data.dataset.build import map_drive
    from offroad_data.ingest.bags import bag_paths
    from offroad_data.ingest.kitti import KittiDrive

    if isinstance(inputs, KittiDrive):
        files, fmt, src, where = inputs, "ros2", None, inputs.folder
    else:
        files, fmt = bag_paths(inputs)
        if len(files) > 1:
            raise OffroadIrlError("--online replays one bag at a time (a split ROS1 bag: "
                                  "merge its parts first)")
        src = where = files[0]
    if goal_ahead <= 0:
        raise OffroadIrlError(f"--goal-ahead must be > 0 metres, got {goal_ahead}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OffroadIrlError(f"--out {out} is a file, not a folder")
    name = "replay.bag" if fmt == "ros1" else "replay"
    if (out / "replay.json").exists() and not overwrite:
        raise OffroadIrlError(f"{out} already holds a replay; pass --overwrite to replace it, "
                              "or choose another folder")
    net = load_model(model, engine, device)
    lattice, move_reward = _planning(model, engine)
    size, res = build_cfg.scenes.windows.size, build_cfg.scenes.windows.resolution
    online = OnlineCostmap(net, build_cfg, lattice, pipelined=pipelined)
    import torch

    threads = torch.get_num_threads()
    if pipelined:  # the mapping keeps a core busy: the network takes one thread, not all
        torch.set_num_threads(max(1, threads - 1))
    try:
        result = map_drive(files, build_cfg.map, progress, online)
    finally:
        sweeps = online.finish()
        torch.set_num_threads(threads)
    if not sweeps:
        raise OffroadIrlError(f"{where}: no sweep could be placed")
    plan_paths(sweeps, result, lattice, move_reward, goal_ahead, size)
    out.mkdir(parents=True, exist_ok=True)
    staged = out / f".{name}.tmp"
    if staged.is_dir():
        shutil.rmtree(staged)
    elif staged.exists():
        staged.unlink()
    writer = ReplayBag(src, fmt, staged)
    try:
        copied = writer.copy_input()
        for sw in sweeps:
            writer.write_sweep(sw, size, res, cost_max)
    finally:
        writer.close()
    final = out / name
    if final.is_dir():
        shutil.rmtree(final)
    staged.replace(final)
    frames = None
    if video is not None:
        span = (sweeps[-1].stamp_ns - sweeps[0].stamp_ns) * 1e-9
        fps = (len(sweeps) - 1) / span if span > 0 and len(sweeps) > 1 else 10.0
        frames = write_video(Path(video), sweeps, fps)
    report: dict[str, Any] = {
        "model": net.source, "engine": net.engine, "input": str(where), "format": fmt,
        "bag": str(final), "storage": writer.storage if fmt == "ros2" else None,
        "sweeps": len(sweeps), "copied_messages": copied, "goal_ahead_m": goal_ahead,
        "cost_max": cost_max, "lattice": lattice.name, "move_reward": move_reward,
        "video": None if video is None else {"file": str(video), "frames": frames},
        "timings_ms": _timing_table(sweeps, online.loop_s), "pipelined": pipelined,
        "tool": f"offroad-irl {__version__}"}
    truth = None if src is None else Truth.of_bag(src)
    if truth is not None:
        report["pits"] = pit_entries(truth, result, sweeps, size)
    atomic_write(out / "replay.json", json.dumps(report, indent=2) + "\n")
    return report


def _planning(model: str | Path, engine: str) -> tuple[Lattice, str]:
    """The lattice and move reward the model was trained to plan with."""
    from offroad_irl.checkpoints import CONFIG, chosen_checkpoint

    model = Path(model)
    if (model / "cost.onnx").exists():
        meta = json.loads((model / CONFIG).read_text())
        if "lattice_tables" not in meta:
            raise OffroadIrlError(f"{model}: config.json has no lattice tables (an export of "
                                  "an older toolkit): export the model again")
        return Lattice.from_dict(meta["lattice_tables"]), meta["train"].get("move_reward",
                                                                            "state")
    state = chosen_checkpoint(model)[1]
    return Lattice.from_dict(state["lattice"]), state["config"].get("move_reward", "state")


def _timing_table(sweeps: list[Sweep], wall_s: float) -> dict[str, Any]:
    """Median and 90th percentile per part (milliseconds), and the rates: ``costmap_hz``
    the sweeps a second the mapping loop kept up with, cost maps included (measured: the
    sweeps over the loop's wall time; with ``pipelined`` each sweep's cost map is made
    beside the next sweep's mapping), ``path_hz`` that with each sweep's path planned after
    its cost map (the loop's time a sweep plus the path's median), and ``latency_ms``: from
    a sweep's arrival to its cost map (map, read, channels, labels, network)."""
    parts = sorted({k for sw in sweeps for k in sw.times})
    table: dict[str, Any] = {}
    for k in parts:
        v = np.array([sw.times[k] for sw in sweeps if k in sw.times]) * 1e3
        table[k.removesuffix("_s")] = {"median": float(np.median(v)),
                                       "p90": float(np.percentile(v, 90))}
    med = {k: table[k]["median"] for k in table}
    per_sweep = wall_s / max(1, len(sweeps) - 1) * 1e3  # the first sweep starts the clock
    table["loop_ms_per_sweep"] = per_sweep
    table["latency_ms"] = sum(med.get(k, 0.0) for k in ("map", "read", "channels", "labels",
                                                          "network"))
    table["costmap_hz"] = 1e3 / per_sweep
    table["path_hz"] = 1e3 / (per_sweep + med.get("path", 0.0))
    return table
