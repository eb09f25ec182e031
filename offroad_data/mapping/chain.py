"""From a bag to registered poses and a height map: the first half of ``offroad-data build``.

    ingest -> poses (GNSS/IMU) -> deskew each sweep -> register (ICP, GNSS-anchored)
           -> accumulate the height map

One scan is in memory at a time. ``build_map`` calls ``on_scan(record, heightmap)`` after each
scan, so a caller can read the map as it was at that moment (windows "as seen on entering").
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from offroad_data import __version__
from offroad_data.atomic import locked, staged
from offroad_data.errors import OffroadDataError
from offroad_data.ingest.bags import (
    IngestReport,
    decode_scan,
    find_topics,
    messages,
    messages_of,
    open_bag,
    read_tf_static,
)
from offroad_data.ingest.extrinsics import Extrinsic, resolve_extrinsic
from offroad_data.mapping.deskew import azimuth_times, deskew
from offroad_data.mapping.heightmap import HeightMap, HeightMapConfig
from offroad_data.mapping.poses import (
    Datum,
    PoseStream,
    format_tum,
    read_gnss,
    read_imu,
    read_odometry,
)
from offroad_data.mapping.register import RegisterConfig, Registrar

MAP_FORMAT = "offroad-map"
MAP_VERSION = 1
MAX_RANGE_M = 1000.0  # points farther than this are no return of a vehicle LiDAR
MAX_POINT_TIME_S = 1.0  # per-point times further than this from the stamp are damage


@dataclass(frozen=True)
class MapConfig:
    lidar_topic: str | None = None
    gnss_topic: str | None = None
    imu_topic: str | None = None
    odom_topic: str | None = None
    calib: str | None = None  # TOML file of extrinsics, overriding /tf_static
    datum: tuple[float, float, float] | None = None  # lat, lon, alt; default: first fix kept
    deskew: bool = True
    sweep_s: float = 0.1  # sweep period assumed for clouds without a time field
    # a drive that loses more than this share of its GNSS fixes, or of its clouds (empty,
    # back in time, outside the GNSS/IMU span), is an error rather than a thinner map
    max_lost_share: float = 0.25
    register: RegisterConfig = field(default_factory=RegisterConfig)
    heightmap: HeightMapConfig = field(default_factory=HeightMapConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_lost_share <= 1.0:
            raise OffroadDataError(f"max_lost_share must be in [0, 1], got {self.max_lost_share}")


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
    bag_seconds: float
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


def build_map(bags: Sequence[str | Path], config: MapConfig | None = None, *,
              progress: bool = False,
              on_scan: Callable[[ScanRecord, HeightMap], None] | None = None) -> MapResult:
    """Run ingest, poses, deskew, registration and accumulation over the bag(s). An error
    of bad input names the bag(s)."""
    try:
        return _build_map(bags, config, progress=progress, on_scan=on_scan)
    except OffroadDataError as err:
        names = [str(b) for b in bags]
        if any(n in str(err) for n in names):
            raise
        raise OffroadDataError(f"{', '.join(names)}: {err}") from err


def _build_map(bags: Sequence[str | Path], config: MapConfig | None, *, progress: bool,
               on_scan: Callable[[ScanRecord, HeightMap], None] | None) -> MapResult:
    cfg = config or MapConfig()
    report = IngestReport()
    timings = dict.fromkeys(("decode", "poses", "deskew", "registration", "accumulation"), 0.0)
    t0 = time.perf_counter()
    with open_bag(bags) as reader:
        topics = find_topics(reader, lidar=cfg.lidar_topic, gnss=cfg.gnss_topic,
                             imu=cfg.imu_topic, odom=cfg.odom_topic)
        side = read_side_topics(reader, topics)
        tf = read_tf_static(side[topics.tf_static]) if topics.tf_static else {}
        frames = {"lidar": _first_frame(reader, topics.lidar),
                  "gnss": side[topics.gnss][0][2].header.frame_id if topics.gnss else None,
                  "imu": side[topics.imu][0][2].header.frame_id if topics.imu else None}
        datum = Datum(*cfg.datum) if cfg.datum else None
        if topics.gnss is not None:
            positions = read_gnss(side[topics.gnss], topics.gnss, report, datum,
                                  cfg.max_lost_share)
            position_frame = resolve_extrinsic(frames["gnss"], tf, cfg.calib, topics.gnss)
        else:
            positions, _ = read_odometry(side[topics.odom], topics.odom, report)
            position_frame = Extrinsic.identity()
        if topics.imu is not None:
            orientations = read_imu(side[topics.imu], topics.imu, report)
            orientation_frame = resolve_extrinsic(frames["imu"], tf, cfg.calib, topics.imu)
        else:
            _, orientations = read_odometry(side[topics.odom], topics.odom, report)
            orientation_frame = Extrinsic.identity()
        stream = PoseStream(positions, orientations, position_frame=position_frame,
                            orientation_frame=orientation_frame)
        lidar = resolve_extrinsic(frames["lidar"], tf, cfg.calib, topics.lidar)
        base_lidar = lidar.matrix()
        lidar_base = np.linalg.inv(base_lidar)
        timings["poses"] += time.perf_counter() - t0
        registrar = Registrar(cfg.register)
        heightmap = HeightMap(cfg.heightmap)
        records: list[ScanRecord] = []
        total = next(c.msgcount for c in reader.connections if c.topic == topics.lidar)
        bar = tqdm(total=total, desc="map", unit="scan", disable=not progress, leave=False)
        last_stamp = None
        for index, _, msg in messages(reader, topics.lidar):
            bar.update(1)
            t = time.perf_counter()
            scan = decode_scan(msg, index, topics.lidar)
            timings["decode"] += time.perf_counter() - t
            if scan.dropped:
                report.add(f"{topics.lidar}: NaN or infinite points, dropped", scan.dropped)
            scan = _plausible(scan, topics.lidar, report)
            if len(scan.xyz) == 0:
                report.add(f"{topics.lidar}: empty clouds, skipped")
                continue
            if last_stamp is not None and scan.stamp_ns <= last_stamp:
                report.add(f"{topics.lidar}: clouds whose stamp goes back in time, skipped")
                continue
            if not stream.covers(scan.stamp_ns):
                report.add(f"{topics.lidar}: clouds outside the GNSS/IMU time span, skipped")
                continue
            last_stamp = scan.stamp_ns
            t = time.perf_counter()
            xyz = scan.xyz
            if cfg.deskew:
                times = scan.time if scan.time is not None else azimuth_times(xyz, cfg.sweep_s)
                xyz = deskew(xyz, times, stream, scan.stamp_ns, lidar)
            timings["deskew"] += time.perf_counter() - t
            t = time.perf_counter()
            prior = stream.matrix(scan.stamp_ns) @ base_lidar
            reg = registrar.register(xyz, prior, scan.stamp_ns)
            timings["registration"] += time.perf_counter() - t
            t = time.perf_counter()
            world = xyz @ reg.pose[:3, :3].T + reg.pose[:3, 3]
            heightmap.add(world, reg.pose[:3, 3], scan.stamp_ns)
            timings["accumulation"] += time.perf_counter() - t
            rec = ScanRecord(index, scan.stamp_ns, len(xyz), scan.dropped, reg.fitness, reg.rmse,
                             reg.used_icp, reg.pose @ lidar_base, prior @ lidar_base)
            records.append(rec)
            if on_scan is not None:
                on_scan(rec, heightmap)
        bar.close()
        bag_seconds = (reader.end_time - reader.start_time) * 1e-9
    if not records:
        raise OffroadDataError(f"{topics.lidar}: no cloud could be placed (see the summary: "
                               f"{'; '.join(report.lines()) or 'none'})")
    if total - len(records) > cfg.max_lost_share * total:
        raise OffroadDataError(
            f"{topics.lidar}: {total - len(records)} of {total} clouds could not be placed "
            f"(more than {cfg.max_lost_share:.0%}; {'; '.join(report.lines())}): raise "
            "map.max_lost_share to accept a drive this thin")
    topics_info = {**asdict(topics), "frames": frames}
    return MapResult(records, heightmap, stream.datum, topics_info, report, timings, bag_seconds,
                     stream)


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


def read_side_topics(reader: Any, topics: Any) -> dict[str, list]:
    """All GNSS, IMU, odometry and /tf_static messages, read in one pass over the bag."""
    names = [t for t in (topics.gnss, topics.imu, topics.odom, topics.tf_static) if t]
    out: dict[str, list] = {t: [] for t in names}
    for topic, index, t, msg in messages_of(reader, names):
        out[topic].append((index, t, msg) if topic != topics.tf_static else msg)
    for topic in names:
        if not out[topic] and topic != topics.tf_static:
            raise OffroadDataError(f"topic {topic} has no messages")
    return out


def _first_frame(reader: Any, topic: str) -> str:
    for _, _, msg in messages(reader, topic):
        return msg.header.frame_id
    raise OffroadDataError(f"topic {topic} has no messages")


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


def map_bags(bags: Sequence[str | Path], out: str | Path, config: MapConfig | None = None, *,
             overwrite: bool = False, progress: bool = False) -> MapResult:
    """``offroad-data map``: map the bag(s) and write the result into ``out``; an output that
    exists without ``overwrite`` is refused before the (long) mapping starts; ``out`` is
    locked while the command runs and replaced only when the new map is complete."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise OffroadDataError(f"{out} already exists; pass --overwrite to replace it")
    config = config or MapConfig()
    with locked(out):
        result = build_map(bags, config, progress=progress)
        write_map(result, out, config, sources=[str(b) for b in bags], overwrite=overwrite)
    return result
