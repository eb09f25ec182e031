"""``offroad-data build``: bags (or KITTI raw drives) -> mapped drives -> scene windows with
demonstrations -> shards.

    for each bag or drive: map it (ingest, poses, deskew, registration, height map), cutting windows
    as the vehicle enters them -> trajectory pieces and their lattice paths -> labels (the
    simulator's ground truth where the bag has it) and tags -> one dataset of Parquet shards

Each bag is built by one worker (in this process, a process pool or a Ray task: ``rayexec``),
which writes its scenes as its own shards into the resume cache as soon as it finishes
(``buildcache``); the driver then links them into the dataset and writes stats.json and info.json
last. A build that is interrupted leaves no info.json (the folder is not a dataset), or the old
dataset untouched where it overwrites one, and a cache of the bags it finished; run the same
command again and it resumes from there. A cache entry is named by a key over the bag's sha256
(a KITTI drive's: ``ingest.kitti.drive_digest``, over every file of it that is read), the
effective build config (every option of every stage), the sha256 of each file it names
(extrinsics, per-laser calibration), the labels and the tool version: an entry of another
config, another calibration, another version or that does not parse is built again, never read
as it stands.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data import __version__
from offroad_data.dataset.buildcache import (
    CACHE_VERSION,
    BagEntry,
    read_entry,
    write_built,
    write_entry,
)
from offroad_data.dataset.buildconfig import BuildConfig
from offroad_data.dataset.labels import (
    DETECTED_LABELS,
    TRUTH_LABELS,
    TruthLabels,
    scene_labels,
)
from offroad_data.dataset.output import CACHE, FolderOutput, Output, entry_folder, open_output
from offroad_data.dataset.rayexec import build_on_ray, check_executor
from offroad_data.dataset.rows import SceneRow
from offroad_data.dataset.scenes import CHANNELS, Scene, WindowCutter, assemble_scenes
from offroad_data.errors import OffroadDataError
from offroad_data.groundtruth import Truth, has_truth, truth_dir_for
from offroad_data.hashing import hash_file
from offroad_data.ingest.bags import bag_paths
from offroad_data.ingest.kitti import KittiDrive, drive_digest, open_drive
from offroad_data.lattice import Lattice
from offroad_data.mapping.chain import build_map
from offroad_data.mapping.mapconfig import MAP_FILES, MapConfig, check_map_files
from offroad_data.mapping.negobs import detect_negative_obstacles
from offroad_data.mapping.road import detect_road, pits_on_road
from offroad_data.mapping.sources import BAG_ONLY


def map_file_digests(cfg: MapConfig) -> dict[str, str]:
    """sha256 of every file the mapping config names, by key: part of the cache key, so an
    edited calibration under the same name builds the bags again."""
    check_map_files(cfg)
    return {key: sha256_of(Path(getattr(cfg, key))) for key in MAP_FILES
            if getattr(cfg, key) is not None}


@dataclass
class BuildSummary:
    scenes: int = 0
    by_tag: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    bags: list[str] = field(default_factory=list)
    drives: list[str] = field(default_factory=list)  # KITTI raw drive folders
    # per bag or drive: what mapping skipped or fixed (points dropped, fixes skipped), as map
    # prints
    ingest: dict[str, dict[str, int]] = field(default_factory=dict)


def sha256_of(path: Path) -> str:
    """sha256 of a file, or of a bag folder's files in name order."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    # (a bag built into several views is hashed once: the same files, sizes and times)
    return _sha256_of_files(tuple((str(f), f.stat().st_size, f.stat().st_mtime_ns)
                                  for f in files))


@lru_cache(maxsize=64)
def _sha256_of_files(files: tuple[tuple[str, int, int], ...]) -> str:
    h = hashlib.sha256()
    for f, _, _ in files:
        hash_file(h, f)
    return h.hexdigest()


def build_dataset(bags: Sequence[str | Path], out: str | Path, config: BuildConfig | None = None,
                  *, overwrite: bool = False, progress: bool = False, jobs: int | None = None,
                  kitti: Sequence[str | Path] = (), executor: str = "local",
                  ray_address: str | None = None) -> BuildSummary:
    """Build one dataset from the bags (each a ROS1 .bag file or a ROS2 folder) and the KITTI
    raw drives (``kitti``: drive folders), in that order.

    ``executor`` "local": ``jobs`` (default 1) drives mapped at once, in separate processes
    above 1; "ray": each drive a Ray task on the cluster at ``ray_address``, or on a local Ray
    of ``jobs`` CPUs (default: all). The dataset is the same. The output folder is locked while
    the build runs (``atomic.locked``).
    """
    check_executor(executor, ray_address, jobs)
    options = {"overwrite": overwrite, "progress": progress, "jobs": jobs, "kitti": kitti,
               "executor": executor, "ray_address": ray_address}
    where = open_output(out)
    with where.lock():
        return _build(bags, where, config or BuildConfig(), **options)


def open_drives(folders: Sequence[str | Path], cfg: MapConfig, with_bags: bool
                ) -> list[KittiDrive]:
    """The KITTI drives checked (layout, stamps, calibration), and the mapping options that
    cannot apply to them refused: topics without bags, and one ``--calib`` for both kinds
    (a TOML file of extrinsics for bags, calib_imu_to_velo.txt for a drive)."""
    if not folders:
        return []
    given = [opt for key, opt in BAG_ONLY.items() if getattr(cfg, key) is not None]
    if given and not with_bags:
        raise OffroadDataError(f"{', '.join(given)} name bag topics or raw packets; KITTI "
                               "drives have none")
    if with_bags and cfg.calib is not None:
        raise OffroadDataError("--calib is a TOML file of extrinsics for bags and "
                               "calib_imu_to_velo.txt for KITTI drives: build bags and drives "
                               "with --calib separately")
    return [open_drive(f, cfg.calib) for f in folders]


def _build(bags: Sequence[str | Path], out: Output, cfg: BuildConfig, *,
           overwrite: bool,
           progress: bool, jobs: int | None, kitti: Sequence[str | Path], executor: str,
           ray_address: str | None) -> BuildSummary:
    """The steps of a build: the inputs and their labels, each bag's cache entry (listed,
    then built where the cache has none), the entries read back in the order given, then
    the dataset written from them."""
    files = map_file_digests(cfg.map)  # before hashing the bags: a wrong name fails at once
    inputs, labels = _inputs(bags, kitti, cfg)
    out.check(overwrite)
    shape = {"channels": len(CHANNELS), "labels": len(labels), "size": cfg.scenes.windows.size}
    summary = BuildSummary()
    sources, keys, todo = _list_entries(inputs, cfg, labels, files, out, shape, summary)
    with out.cache_ready():  # a failure leaves no empty cache, nor output folder
        _build_bags(todo, cfg, labels, out, executor, ray_address, jobs, progress)
    entries = _read_entries(sources, keys, out, shape, summary)
    # the old folder, resume cache included, is removed once the new one is in place
    write_built(out, entries, channels=list(CHANNELS), labels=labels,
                lattice=Lattice.kinematic(), size=shape["size"],
                resolution=cfg.scenes.windows.resolution,
                provenance={"sources": sources, "config": _jsonable(asdict(cfg)),
                            "map_files": {k: {"path": getattr(cfg.map, k), "sha256": d}
                                          for k, d in files.items()},
                            "skipped": summary.skipped, "ingest": summary.ingest,
                            "label_source": {name: "detected" if name in DETECTED_LABELS
                                             else "truth" for name in labels}})
    return summary


def _inputs(bags: Sequence[str | Path], kitti: Sequence[str | Path], cfg: BuildConfig
            ) -> tuple[list[Path | KittiDrive], list[str]]:
    """The bags and KITTI drives, and the labels they give: the detected ones, and the
    truth's where every bag has simulator truth."""
    drives = open_drives(kitti, cfg.map, with_bags=bool(bags))
    if not bags and not drives:
        raise OffroadDataError("no bag or KITTI drive given")
    # simulator truth never exists for a KITTI drive
    truth = [has_truth(Path(b)) for b in bags] + [False] * len(drives)
    if any(truth) and not all(truth):
        raise OffroadDataError("some bags have simulator ground truth and some do not (KITTI "
                               "drives never have it); build them into separate datasets")
    labels = list(DETECTED_LABELS) + (list(TRUTH_LABELS) if truth and all(truth) else [])
    return [*map(Path, bags), *drives], labels


def _list_entries(inputs: list[Path | KittiDrive], cfg: BuildConfig, labels: list[str],
                  files: dict[str, str], out: Output, shape: dict[str, int],
                  summary: BuildSummary
                  ) -> tuple[list[dict[str, str]], list[str], list[tuple[Any, str, str]]]:
    """Each input's source record and cache key, and those the cache has no entry of yet
    (bag, digest, key: to build); the inputs' names into ``summary``. An input given twice
    (the same sha256) is an error."""
    for bag in inputs:  # every bag checked (a regular file or a bag folder) before any is read
        if not isinstance(bag, KittiDrive):
            bag_paths([bag])
    seen: dict[str, str] = {}
    sources, keys, todo = [], [], []
    for bag in inputs:
        drive = isinstance(bag, KittiDrive)
        digest = drive_digest(bag) if drive else sha256_of(bag)
        name = input_name(bag)
        if digest in seen:
            raise OffroadDataError(f"{name} and {seen[digest]} are the same "
                                   f"{'drive' if drive else 'bag'}; give it once")
        seen[digest] = name
        if drive:
            sources.append({"kitti": name, "sha256": digest, "calib": str(bag.calib)})
            summary.drives.append(name)
        else:
            sources.append({"bag": name, "sha256": digest})
            summary.bags.append(name)
        key = cache_key(digest, cfg, labels, files)
        keys.append(key)
        if read_entry(out.cache, key, **shape) is None:  # else: finished by an interrupted build
            todo.append((bag, digest, key))
    return sources, keys, todo


def _read_entries(sources: list[dict[str, str]], keys: list[str], out: Output,
                  shape: dict[str, int], summary: BuildSummary) -> list[BagEntry]:
    """Every input's entry from the cache, in the order the inputs were given, their counts
    into ``summary``; a build that cut no scene at all is an error saying why."""
    entries: list[BagEntry] = []
    for src, key in zip(sources, keys, strict=True):
        name = src.get("bag") or src["kitti"]
        entry = read_entry(out.cache, key, **shape)
        if entry is None:
            raise OffroadDataError(f"{out.cache}: the scenes of {name} were written but "
                                   "cannot be read back (another build in this folder?)")
        entries.append(entry)
        summary.ingest[name] = entry.ingest
        summary.scenes += entry.scenes
        for into, counts in ((summary.skipped, entry.skipped),
                             (summary.by_tag, entry.counts["by_tag"])):
            for k, n in counts.items():
                into[k] = into.get(k, 0) + n
    if not summary.scenes:
        mapped = "; ".join(f"{b}: {w}: {n}" for b, c in summary.ingest.items()
                           for w, n in sorted(c.items()) if n)
        raise OffroadDataError(f"no scene could be cut from "
                               f"{', '.join(summary.bags + summary.drives)} "
                               f"(windows skipped: {summary.skipped or 'none'}; mapping "
                               f"skipped or fixed: {mapped or 'nothing'})")
    return entries


def _build_bags(todo: list[tuple[Any, str, str]], cfg: BuildConfig, labels: list[str],
                out: Output, executor: str, ray_address: str | None, jobs: int | None,
                progress: bool) -> None:
    """Build the bags (or drives) of ``todo`` (bag, digest, cache key), each writing its
    entry into the cache of ``out``: in this process, a process pool or on Ray."""
    work = out.cache_where  # what workers write to: a folder or a URI they open themselves
    if executor == "ray":
        build_on_ray(todo, cfg, labels, out, build_one=build_bag, name_of=input_name,
                     address=ray_address, cpus=jobs, progress=progress)
    elif (jobs or 1) > 1 and len(todo) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [(bag, pool.submit(build_bag, bag, digest, cfg, labels, work, False, key))
                       for bag, digest, key in todo]
            for bag, f in futures:
                _named(bag, f.result)
    else:
        for bag, digest, key in todo:
            _named(bag, lambda b=bag, d=digest, k=key: build_bag(b, d, cfg, labels, work,
                                                                  progress, k))


def cache_key(digest: str, cfg: BuildConfig, labels: list[str],
              files: dict[str, str] | None = None) -> str:
    """The resume cache's key of one bag: its sha256, the effective build config, the sha256
    of the files it names (``map_file_digests``), the labels, the tool's version and the
    cache's format."""
    doc = {"bag_sha256": digest, "config": _jsonable(asdict(cfg)), "labels": list(labels),
           "files": dict(files or {}), "tool": __version__, "cache": CACHE_VERSION}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def input_name(bag: Path | KittiDrive) -> str:
    """A bag's file name as given, or a KITTI drive's folder."""
    return str(bag.folder) if isinstance(bag, KittiDrive) else str(bag)


def _named(bag: Path | KittiDrive, call: Any) -> Any:
    """Run ``call``; an error of the toolkit raised inside says which bag (or drive) it came
    from."""
    name = input_name(bag)
    try:
        return call()
    except OffroadDataError as err:
        if name in str(err):
            raise
        raise OffroadDataError(f"{name}: {err}") from err


def build_bag(bag: Path | KittiDrive, digest: str, cfg: BuildConfig, labels: list[str],
              cache: str, progress: bool, key: str) -> None:
    """Map one bag (or KITTI drive), cut and assemble its scenes, and write them as its
    shards into the build cache ``cache`` (an ``Output.cache_where``: a folder, or a URI to
    which they are copied from a local temporary folder: ``output.entry_folder``)."""
    cutter = WindowCutter(cfg.scenes)
    truth = _truth_of(bag)
    result = _map_bag(bag, cfg.map, progress, cutter, truth)
    with entry_folder(cache, key) as folder:
        _write_bag(bag, digest, cfg, labels, folder, key, result, cutter, truth)


def _truth_of(bag: Path | KittiDrive) -> Truth | None:
    """A simulated bag's truth (read once for all its uses); None for a KITTI drive or a
    bag without."""
    return None if isinstance(bag, KittiDrive) else Truth.of_bag(bag)


def _map_bag(bag: Path | KittiDrive, map_cfg: MapConfig, progress: bool, on_scan: Any,
             truth: Truth | None) -> Any:
    """Map one bag (or KITTI drive), the simulator's datum applied where it has one."""
    return map_drive(bag if isinstance(bag, KittiDrive) else [bag], map_cfg, progress, on_scan,
                     truth=truth)


def map_drive(inputs: list[str | Path] | KittiDrive, map_cfg: MapConfig, progress: bool = False,
              on_scan: Any = None, *, truth: Truth | None = None) -> Any:
    """Map a drive as the build maps it: the files of one bag, or a KITTI drive; a simulated
    bag's datum (from its truth: ``truth`` where the caller holds it, else the one beside the
    bag) applied where the config gives none."""
    if truth is None and not isinstance(inputs, KittiDrive):
        truth = Truth.of_bag(Path(inputs[0]))
    if truth is not None and map_cfg.datum is None:
        map_cfg = replace(map_cfg, datum=truth.datum)
    return build_map(inputs, map_cfg, progress=progress, on_scan=on_scan)


def _write_bag(bag: Path | KittiDrive, digest: str, cfg: BuildConfig, labels: list[str],
               cache: Path, key: str, result: Any, cutter: WindowCutter,
               truth: Truth | None) -> None:
    """Cut and assemble one mapped bag's scenes and write them into the build cache."""
    lattice = Lattice.kinematic()
    skipped: dict[str, int] = {}

    def skip(why: str) -> None:
        skipped[why] = skipped.get(why, 0) + 1

    scenes = assemble_scenes(result, cutter, lattice, skip)
    rmse = np.array([r.rmse for r in result.records], dtype=float)
    stem = bag.name.removesuffix(".bag")
    grids, t_map = result.heightmap.to_grid()
    detected = (detected_masks(grids, t_map, result.dense_trajectory(0.2)[1][:, :2], cfg), t_map)
    with_truth = None
    if TRUTH_LABELS[0] in labels:
        if truth is None:
            raise OffroadDataError(f"no ground truth: {truth_dir_for(Path(bag)) / 'truth.json'} "
                                   "does not exist")
        with_truth = TruthLabels.of(truth, result)
    rows = [_row(sc, bag, stem, digest, rmse, detected, with_truth) for sc in scenes]
    write_entry(cache, key, rows, channels=len(CHANNELS), labels=len(labels),
                size=cfg.scenes.windows.size, shard_size=cfg.shard_size, skipped=skipped,
                ingest=result.report.counts, about={"bag": input_name(bag), "sha256": digest})


def detected_masks(grids: dict[str, np.ndarray], t_map: np.ndarray, path_xy: np.ndarray,
                   cfg: BuildConfig, *, online: bool = False) -> list[np.ndarray]:
    """The DETECTED_LABELS' grids of a drive's height map: the pits (the negative obstacles
    on the road) and the road with them (``offroad_data.mapping.road``). The road grows from
    the driven path; the negative-obstacle detector looks near the path, or with ``online``
    (``path_xy`` the trajectory driven so far, as a vehicle has it) near the detected road,
    since the path ahead is not driven yet."""
    road = detect_road(grids, t_map, path_xy, cfg.road)
    if online:
        rr, cc = np.nonzero(road)
        near = (t_map @ np.stack([cc + 0.5, rr + 0.5, np.ones(len(rr))]))[:2].T
        negative = detect_negative_obstacles(grids, t_map, near if len(near) else path_xy,
                                             cfg.detector)
    else:
        negative = detect_negative_obstacles(grids, t_map, path_xy, cfg.detector)
    pits, road = pits_on_road(negative, road, abs(float(t_map[0, 0])), cfg.road)
    return [pits.astype(np.uint8), road.astype(np.uint8)]


def build_views(bag: str | Path, views: Sequence[tuple[str | Path, BuildConfig]], *,
                overwrite: bool = False) -> list[BuildSummary]:
    """Build one bag into several datasets whose configs map alike (the same ``[map]``) and
    differ in what they cut (``map_mode`` full and online, say): the bag is mapped once, each
    view's scenes written into its folder's build cache, then every dataset finished by
    ``build_dataset``, which finds them there. The datasets are those ``build_dataset``
    would make one by one (the same cache keys, shards and info.json); only the mapping,
    registration included, runs once instead of once a view."""
    bag = Path(bag)
    if len({repr(c.map) for _, c in views}) > 1:
        raise OffroadDataError(f"{bag}: the views of one mapping must share its [map] config")
    outs = [Path(o) for o, _ in views]
    if len(set(outs)) != len(outs):
        raise OffroadDataError(f"{bag}: one output folder given for two views")
    bag_paths([bag])
    files = map_file_digests(views[0][1].map)
    digest = sha256_of(bag)
    truth = Truth.of_bag(bag)
    labels = list(DETECTED_LABELS) + (list(TRUTH_LABELS) if truth is not None else [])
    todo = []
    for out, cfg in zip(map(FolderOutput, outs), (c for _, c in views), strict=True):
        out.check(overwrite)
        key = cache_key(digest, cfg, labels, files)
        shape = {"channels": len(CHANNELS), "labels": len(labels),
                 "size": cfg.scenes.windows.size}
        if read_entry(out.cache, key, **shape) is None:
            todo.append((out, cfg, key, WindowCutter(cfg.scenes)))
    if todo:
        cutters = [c for *_, c in todo]

        def every(rec: Any, hm: Any) -> None:
            for c in cutters:
                c(rec, hm)

        result = _named(bag, lambda: _map_bag(bag, views[0][1].map, False, every, truth))
        for out, cfg, key, cutter in todo:
            with out.lock(), out.cache_ready():  # a failure leaves no empty folder
                _named(bag, lambda o=out, c=cfg, k=key, cu=cutter: _write_bag(
                    bag, digest, c, labels, o.folder / CACHE, k, result, cu, truth))
    return [build_dataset([bag], out, cfg, overwrite=overwrite) for out, (_, cfg)
            in zip(outs, views, strict=True)]


def _row(sc: Scene, bag: Path | KittiDrive, stem: str, digest: str, rmse: np.ndarray,
         detected: Any, truth: TruthLabels | None) -> SceneRow:
    lab = scene_labels(sc.T_world_grid, sc.features.shape[-1], sc.t_enter_ns, detected, truth)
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
