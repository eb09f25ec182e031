"""``offroad-data build``: bags -> mapped drives -> scene windows with demonstrations -> shards.

    for each bag: map it (ingest, poses, deskew, registration, height map), cutting windows
    as the vehicle enters them -> trajectory pieces and their lattice paths -> labels (the
    simulator's ground truth where the bag has it) and tags -> one dataset of Parquet shards

A build that is interrupted leaves no info.json (the folder is not a dataset) and a cache of
the bags it finished; run the same command again and it resumes from there.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.dataset.scenes import CHANNELS, Scene, SceneConfig, WindowCutter, assemble_scenes
from offroad_data.dataset.shards import SceneRow, check_output, write_dataset
from offroad_data.dataset.windows import cell_centers_world
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice
from offroad_data.mapping.chain import MapConfig, build_map
from offroad_data.mapping.negobs import detect_negative_obstacles
from offroad_data.sim.truth import read_truth_info, truth_dir_for

DETECTED_LABEL = "negative_obstacle"  # from the LiDAR (offroad_data.mapping.negobs)
TRUTH_LABELS = ("negative_obstacle_truth", "positive_obstacle_truth", "road_truth")
# Scenes of each finished bag are kept here (by the bag's sha256) until the dataset is
# written, so an interrupted build resumes where it stopped; the folder is removed at the end.
CACHE = ".build-cache"


@dataclass(frozen=True)
class BuildConfig:
    map: MapConfig = field(default_factory=MapConfig)
    scenes: SceneConfig = field(default_factory=SceneConfig)
    shard_size: int = 64


@dataclass
class BuildSummary:
    scenes: int = 0
    by_tag: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    bags: list[str] = field(default_factory=list)


def sha256_of(path: Path) -> str:
    """sha256 of a file, or of a bag folder's files in name order."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        with open(f, "rb") as fh:
            for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def _truth_offset(bag: Path, result: Any):
    """t_ns -> (dx, dy): true minus estimated base_link position, interpolated in time.

    The estimated map sits where GNSS put it, a slowly drifting bias away from the truth;
    truth labels are moved by this offset so that they land on the mapped features.
    """
    import pandas as pd

    poses = pd.read_parquet(truth_dir_for(bag) / "poses.parquet")
    t = np.array([r.stamp_ns for r in result.records], dtype=np.float64)
    est = np.array([r.pose[:2, 3] for r in result.records])
    tt = poses["t_ns"].to_numpy(dtype=np.float64)
    true = np.stack([np.interp(t, tt, poses["x"]), np.interp(t, tt, poses["y"])], 1)
    diff = true - est

    def at(t_ns: float) -> np.ndarray:
        return np.array([np.interp(t_ns, t, diff[:, 0]), np.interp(t_ns, t, diff[:, 1])])

    return at


def _load_truth_grid(bag: Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """T_world_grid and the mask grids (negative, positive, road) of a bag's truth, once."""
    folder = truth_dir_for(bag)
    info = read_truth_info(folder)
    with np.load(folder / "grid.npz") as z:
        grids = [z["negative_obstacles"], z["positive_obstacles"], z["road"]]
    return np.asarray(info["grid"]["T_world_grid"]), grids


def _truth_labels(truth: tuple[np.ndarray, list[np.ndarray]], T: np.ndarray, size: int,
                  offset: np.ndarray) -> np.ndarray:
    """The truth masks sampled at the window's cell centres (moved by ``offset``)."""
    tt, grids = truth
    return np.stack([_sample_mask(g, tt, T, size, offset) for g in grids])


def _truth_datum(bag: Path) -> tuple[float, float, float] | None:
    folder = truth_dir_for(bag)
    if not (folder / "truth.json").exists():
        return None
    d = json.loads((folder / "truth.json").read_text())["datum"]
    return d["lat"], d["lon"], d["alt"]


def build_dataset(bags: Sequence[str | Path], out: str | Path, config: BuildConfig | None = None,
                  *, overwrite: bool = False, progress: bool = False,
                  jobs: int = 1) -> BuildSummary:
    """Build one dataset from the bags (each a ROS1 .bag file or a ROS2 folder).

    ``jobs`` > 1 maps that many bags at once in separate processes; the dataset is the same.
    """
    cfg = config or BuildConfig()
    out = Path(out)
    lattice = Lattice.kinematic()
    summary = BuildSummary()
    has_truth = [truth_dir_for(Path(b)).joinpath("truth.json").exists() for b in bags]
    if any(has_truth) and not all(has_truth):
        raise OffroadDataError("some bags have simulator ground truth and some do not; build "
                               "them into separate datasets")
    labels = [DETECTED_LABEL] + (list(TRUTH_LABELS) if has_truth and all(has_truth) else [])
    check_output(out, overwrite)
    cache = out / CACHE
    seen: dict[str, str] = {}
    sources, todo = [], []
    for bag in map(Path, bags):
        digest = sha256_of(bag)
        if digest in seen:
            raise OffroadDataError(f"{bag} and {seen[digest]} are the same bag; give it once")
        seen[digest] = str(bag)
        sources.append({"bag": str(bag), "sha256": digest})
        summary.bags.append(str(bag))
        if not (cache / f"{digest}.pkl").exists():  # else: finished by an interrupted build
            todo.append((bag, digest))
    cache.mkdir(parents=True, exist_ok=True)
    if jobs > 1 and len(todo) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(build_bag, bag, digest, cfg, labels, cache, False)
                       for bag, digest in todo]
            for f in futures:
                f.result()
    else:
        for bag, digest in todo:
            build_bag(bag, digest, cfg, labels, cache, progress)
    rows: list[SceneRow] = []
    for src in sources:  # in the order the bags were given, however they were computed
        bag_rows, bag_skipped = pickle.loads((cache / f"{src['sha256']}.pkl").read_bytes())
        rows.extend(bag_rows)
        for why, n in bag_skipped.items():
            summary.skipped[why] = summary.skipped.get(why, 0) + n
    for r in rows:
        for t in r.tags:
            summary.by_tag[t] = summary.by_tag.get(t, 0) + 1
    summary.scenes = len(rows)
    if not rows:
        raise OffroadDataError(f"no scene could be cut from {', '.join(summary.bags)} "
                               f"(skipped: {summary.skipped or 'none'})")
    write_dataset(out, rows, channels=list(CHANNELS), labels=labels, lattice=lattice,
                  resolution=cfg.scenes.windows.resolution, shard_size=cfg.shard_size,
                  overwrite=True,
                  provenance={"sources": sources, "config": _jsonable(asdict(cfg)),
                              "skipped": summary.skipped,
                              "label_source": {name: "detected" if name == DETECTED_LABEL
                                               else "truth" for name in labels}})
    shutil.rmtree(cache, ignore_errors=True)
    return summary


def build_bag(bag: Path, digest: str, cfg: BuildConfig, labels: list[str], cache: Path,
              progress: bool) -> None:
    """Map one bag, cut and assemble its scenes, and keep them in the build cache."""
    lattice = Lattice.kinematic()
    map_cfg = cfg.map
    datum = _truth_datum(bag)
    if datum is not None and map_cfg.datum is None:
        map_cfg = replace(map_cfg, datum=datum)
    cutter = WindowCutter(cfg.scenes)
    result = build_map([bag], map_cfg, progress=progress, on_scan=cutter)
    skipped: dict[str, int] = {}

    def skip(why: str) -> None:
        skipped[why] = skipped.get(why, 0) + 1

    scenes = assemble_scenes(result, cutter, lattice, skip)
    rmse = np.array([r.rmse for r in result.records], dtype=float)
    stem = bag.name.removesuffix(".bag")
    grids, t_map = result.heightmap.to_grid()
    detected = (detect_negative_obstacles(grids, t_map, result.dense_trajectory(0.2)[1][:, :2]),
                t_map)
    truth = ((_load_truth_grid(bag), _truth_offset(bag, result))
             if TRUTH_LABELS[0] in labels else None)
    rows = [_row(sc, bag, stem, digest, rmse, detected, truth) for sc in scenes]
    done = cache / f"{digest}.pkl"
    tmp = done.with_name(f".{done.name}.tmp-{os.getpid()}")
    tmp.write_bytes(pickle.dumps((rows, skipped)))
    tmp.replace(done)


def _sample_mask(mask: np.ndarray, T_mask: np.ndarray, T: np.ndarray, size: int,
                 offset: np.ndarray | None = None) -> np.ndarray:
    """A world-grid mask read at a window's cell centres (nearest cell), (size, size) uint8."""
    xy = cell_centers_world(T, size)
    if offset is not None:
        xy = xy + offset
    col = np.floor((xy[:, 0] - T_mask[0, 2]) / T_mask[0, 0]).astype(int)
    row = np.floor((xy[:, 1] - T_mask[1, 2]) / T_mask[1, 1]).astype(int)
    h, w = mask.shape
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.zeros(size * size, np.uint8)
    out[ok] = mask[row[ok], col[ok]]
    return out.reshape(size, size)


def _row(sc: Scene, bag: Path, stem: str, digest: str, rmse: np.ndarray, detected: Any,
         truth: Any) -> SceneRow:
    size = sc.features.shape[-1]
    layers = [_sample_mask(detected[0], detected[1], sc.T_world_grid, size)]
    if truth is not None:
        grid, offset = truth
        layers += list(_truth_labels(grid, sc.T_world_grid, size, offset(sc.t_enter_ns)))
    lab = np.stack(layers).astype(np.uint8)
    tags = ["negative-obstacles" if lab[0].any() else "flat-road"]
    finite = rmse[np.isfinite(rmse)]
    quality = {**sc.quality,
               "registration_rmse_m": float(np.median(finite)) if finite.size else float("nan")}
    return SceneRow(
        scene_id=f"{stem}-{digest[:8]}-{sc.index:04d}", source=str(bag.name), behavior="expert",
        derived_from=None, tags=tags, split="train", t_start_ns=sc.t_enter_ns,
        t_end_ns=sc.t_leave_ns, features=sc.features, labels=lab, T_world_grid=sc.T_world_grid,
        z_ref=sc.z_ref, trajectory=sc.trajectory, lattice_path=sc.lattice_path, start=sc.start,
        goal=sc.goal, quality=quality)


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist")
                                 else str(o)))
