"""From a drive to registered poses and a height map: the first half of ``offroad-data build``.

    drive source (a ROS bag, or a KITTI raw drive: mapping/sources.py)
        -> poses (GNSS/IMU, odometry or OXTS) -> deskew each sweep
        -> register (ICP, GNSS-anchored) -> accumulate the height map

One scan is in memory at a time. ``build_map`` calls ``on_scan(record, heightmap)`` after each
scan, so a caller can read the map as it was at that moment (windows "as seen on entering").
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from offroad_data import __version__
from offroad_data.atomic import locked, staged
from offroad_data.errors import OffroadDataError
from offroad_data.ingest.bags import IngestReport
from offroad_data.mapping.deskew import azimuth_times, deskew
from offroad_data.mapping.heightmap import HeightMap
from offroad_data.mapping.mapconfig import MapConfig, check_map_files
from offroad_data.mapping.poses import Datum, PoseStream, format_tum
from offroad_data.mapping.register import Registrar
from offroad_data.mapping.sources import DriveSource, MapInput, input_names, open_source

MAP_FORMAT = "offroad-map"
MAP_VERSION = 1
MAX_RANGE_M = 1000.0  # points farther than this are no return of a vehicle LiDAR
MAX_POINT_TIME_S = 1.0  # per-point times further than this from the stamp are damage


@dataclass(frozen=True)
class ScanRecord:
    index: int
    stamp_ns: int
    points: int
    dropped: int
    fitness: float
    rmse: float
    used_icp: bool
    pose: np.ndarray  # (4, 4) world <- base_link, refined
    prior: np.ndarray  # (4, 4) world <- base_link, GNSS/IMU


@dataclass
class MapResult:
    records: list[ScanRecord]
    heightmap: HeightMap
    datum: Datum | None
    topics: dict[str, Any]
    report: IngestReport
    timings: dict[str, float]
    bag_seconds: float  # the recording's length (bag, or KITTI drive)
    stream: PoseStream | None = None

    def dense_trajectory(self, step_s: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
        """base_link positions every ``step_s`` from the first scan to the end of the pose
        stream: the GNSS/IMU stream corrected by the registration (refined minus prior,
        interpolated between scans, held after the last one).
        """
        t_scan = np.array([r.stamp_ns for r in self.records], dtype=np.int64)
        fix = np.array([r.pose[:3, 3] - r.prior[:3, 3] for r in self.records])
        end = self.stream.end_ns if self.stream is not None else int(t_scan[-1])
        t = np.arange(t_scan[0], end + 1, int(step_s * 1e9), dtype=np.int64)
        if len(t) < 2 or self.stream is None:
            return t_scan, np.array([r.pose[:3, 3] for r in self.records])
        p = self.stream.position(t)
        corr = np.stack([np.interp(t, t_scan, fix[:, k]) for k in range(3)], 1)
        return t, p + corr


def build_map(inputs: MapInput, config: MapConfig | None = None, *, progress: bool = False,
              on_scan: Callable[[ScanRecord, HeightMap], None] | None = None) -> MapResult:
    """Run ingest, poses, deskew, registration and accumulation over a drive: the file(s) of
    a ROS bag, or a KITTI raw drive (``ingest.kitti.open_drive``). An error of bad input
    names the bag(s) or the drive's folder; a file the config names that does not exist,
    the option."""
    cfg = config or MapConfig()
    check_map_files(cfg)
    report = IngestReport()
    t0 = time.perf_counter()
    try:
        with open_source(inputs, cfg, report) as source:
            opened_s = time.perf_counter() - t0
            return _run_chain(source, cfg, report, opened_s=opened_s, progress=progress,
                              on_scan=on_scan)
    except OffroadDataError as err:
        names = input_names(inputs)
        if any(n in str(err) for n in names):
            raise
        raise OffroadDataError(f"{', '.join(names)}: {err}") from err


def _run_chain(source: DriveSource, cfg: MapConfig, report: IngestReport, *, opened_s: float,
               progress: bool, on_scan: Callable[[ScanRecord, HeightMap], None] | None
               ) -> MapResult:
    """The stage chain over one drive source (opened, poses read, in ``opened_s``)."""
    timings = dict.fromkeys(("decode", "poses", "deskew", "registration", "accumulation"), 0.0)
    timings["poses"] = opened_s
    name, stream, lidar = source.lidar_name, source.stream, source.lidar
    base_lidar = lidar.matrix()
    lidar_base = np.linalg.inv(base_lidar)
    registrar = Registrar(cfg.register)
    heightmap = HeightMap(cfg.heightmap)
    records: list[ScanRecord] = []
    bar = tqdm(total=source.total, desc="map", unit="scan", disable=not progress, leave=False)
    last_stamp = None
    while True:
        t = time.perf_counter()  # reading and decoding a sweep
        scan = next(source.scans, None)
        timings["decode"] += time.perf_counter() - t
        if scan is None:
            break
        bar.update(1)
        if scan.dropped:
            report.add(f"{name}: NaN or infinite points, dropped", scan.dropped)
        scan = _plausible(scan, name, report)
        if len(scan.xyz) == 0:
            report.add(f"{name}: empty clouds, skipped")
            continue
        if last_stamp is not None and scan.stamp_ns <= last_stamp:
            report.add(f"{name}: clouds whose stamp goes back in time, skipped")
            continue
        if not stream.covers(scan.stamp_ns):
            report.add(f"{name}: clouds outside the GNSS/IMU time span, skipped")
            continue
        last_stamp = scan.stamp_ns
        # deskew: every point to the sensor pose at the stamp
        t = time.perf_counter()
        xyz = scan.xyz
        if cfg.deskew:
            times = scan.time if scan.time is not None else azimuth_times(xyz, cfg.sweep_s)
            xyz = deskew(xyz, times, stream, scan.stamp_ns, lidar)
        timings["deskew"] += time.perf_counter() - t
        # register: scan-to-local-map ICP from the GNSS/IMU prior, anchored to it
        t = time.perf_counter()
        prior = stream.matrix(scan.stamp_ns) @ base_lidar
        reg = registrar.register(xyz, prior, scan.stamp_ns)
        timings["registration"] += time.perf_counter() - t
        # accumulate: the registered scan into the height map
        t = time.perf_counter()
        world = xyz @ reg.pose[:3, :3].T + reg.pose[:3, 3]
        heightmap.add(world, reg.pose[:3, 3], scan.stamp_ns)
        timings["accumulation"] += time.perf_counter() - t
        rec = ScanRecord(scan.index, scan.stamp_ns, len(xyz), scan.dropped, reg.fitness,
                         reg.rmse, reg.used_icp, reg.pose @ lidar_base, prior @ lidar_base)
        records.append(rec)
        if on_scan is not None:
            on_scan(rec, heightmap)
    bar.close()
    total = source.total
    if not records:
        raise OffroadDataError(f"{name}: no cloud could be placed (see the summary: "
                               f"{'; '.join(report.lines()) or 'none'})")
    if total - len(records) > cfg.max_lost_share * total:
        raise OffroadDataError(
            f"{name}: {total - len(records)} of {total} clouds could not be placed "
            f"(more than {cfg.max_lost_share:.0%}; {'; '.join(report.lines())}): raise "
            "map.max_lost_share to accept a drive this thin")
    return MapResult(records, heightmap, stream.datum, source.topics, report, timings,
                     source.seconds, stream)


def _plausible(scan: Any, topic: str, report: IngestReport) -> Any:
    """The scan without points no LiDAR of this kind returns (farther than MAX_RANGE_M) or
    whose time lies more than MAX_POINT_TIME_S from the stamp (a damaged cloud: deskewing
    such times would span gigabytes of time bins); each kind dropped and counted."""
    xyz = scan.xyz
    ok = np.einsum("ij,ij->i", xyz, xyz) <= MAX_RANGE_M ** 2
    if not ok.all():
        report.add(f"{topic}: points farther than {MAX_RANGE_M:g} m, dropped", int((~ok).sum()))
    if scan.time is not None:
        bad_t = ~(np.abs(scan.time) <= MAX_POINT_TIME_S)  # NaN is bad too
        if (bad_t & ok).any():
            report.add(f"{topic}: points timed over {MAX_POINT_TIME_S:g} s from the stamp, "
                       "dropped", int((bad_t & ok).sum()))
        ok &= ~bad_t
    if ok.all():
        return scan
    def pick(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else a[ok]

    return replace(scan, xyz=xyz[ok], intensity=pick(scan.intensity), ring=pick(scan.ring),
                   time=pick(scan.time))


def _tum_lines(records: list[ScanRecord], attr: str) -> str:
    poses = np.array([getattr(r, attr) for r in records]).reshape(-1, 4, 4)
    return format_tum(np.array([r.stamp_ns for r in records], np.int64), poses[:, :3, 3],
                      Rotation.from_matrix(poses[:, :3, :3]).as_quat() if len(poses)
                      else np.zeros((0, 4)))


def write_map(result: MapResult, out: Path, config: MapConfig, *, sources: list[str],
              overwrite: bool = False) -> Path:
    """Write poses (TUM), per-scan figures, the height map and map.json atomically."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise OffroadDataError(f"{out} already exists; pass --overwrite to replace it")
    if not out.parent.exists():
        raise OffroadDataError(f"output folder {out.parent} does not exist")
    with staged([out]) as (staging,):
        staging.mkdir()
        recs = result.records
        (staging / "poses.tum").write_text(_tum_lines(recs, "pose"))
        (staging / "poses_gnss_imu.tum").write_text(_tum_lines(recs, "prior"))
        pd.DataFrame({
            "index": [r.index for r in recs], "stamp_ns": [r.stamp_ns for r in recs],
            "points": [r.points for r in recs], "dropped": [r.dropped for r in recs],
            "fitness": [r.fitness for r in recs], "rmse": [r.rmse for r in recs],
            "used_icp": [r.used_icp for r in recs],
        }).to_parquet(staging / "scans.parquet", index=False)
        grids, T = result.heightmap.to_grid()
        with open(staging / "heightmap.npz", "wb") as f:
            np.savez_compressed(f, **grids)
        fit = np.array([r.fitness for r in recs], dtype=float)
        info = {
            "format": MAP_FORMAT, "version": MAP_VERSION, "tool": f"offroad-data {__version__}",
            "world_frame": "ENU at the datum (x east, y north, z up, metres)",
            "datum": asdict(result.datum) if result.datum else None,
            "grid": {"resolution": result.heightmap.res, "height": int(grids["max"].shape[0]),
                     "width": int(grids["max"].shape[1]), "T_world_grid": T.tolist(),
                     "channels": list(grids)},
            "topics": result.topics,
            "summary": {
                "scans": len(recs), "bag_seconds": result.bag_seconds,
                "icp_used": int(sum(r.used_icp for r in recs)),
                "fitness_median": float(np.nanmedian(fit)) if np.isfinite(fit).any() else None,
                "skipped": result.report.counts,
                "timings_s": result.timings,
            },
            "config": json.loads(json.dumps(asdict(config))),
            "sources": sources,
        }
        (staging / "map.json").write_text(json.dumps(info, indent=2) + "\n")
    return out


def map_bags(inputs: MapInput, out: str | Path, config: MapConfig | None = None, *,
             overwrite: bool = False, progress: bool = False) -> MapResult:
    """``offroad-data map``: map the bag(s) or the KITTI drive and write the result into
    ``out``; an output that exists without ``overwrite`` is refused before the (long) mapping
    starts; ``out`` is locked while the command runs and replaced only when the new map is
    complete."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise OffroadDataError(f"{out} already exists; pass --overwrite to replace it")
    config = config or MapConfig()
    with locked(out):
        result = build_map(inputs, config, progress=progress)
        write_map(result, out, config, sources=input_names(inputs), overwrite=overwrite)
    return result
