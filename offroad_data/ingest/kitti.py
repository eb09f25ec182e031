"""KITTI raw drives: a ``YYYY_MM_DD_drive_NNNN_sync`` (or ``_extract``) folder of the public
KITTI raw dataset in, LiDAR sweeps, OXTS records and the LiDAR's mount out.

    DRIVE/velodyne_points/data/NNNNNNNNNN.bin   float32 x, y, z, reflectance per point
    DRIVE/velodyne_points/timestamps.txt        a stamp a sweep: the sensor facing forward
    DRIVE/velodyne_points/timestamps_start.txt  the sweep's start and end (where present)
    DRIVE/velodyne_points/timestamps_end.txt
    DRIVE/oxts/data/NNNNNNNNNN.txt              one OXTS record: 30 numbers on a line
    DRIVE/oxts/timestamps.txt
    DRIVE/../calib_imu_to_velo.txt              R: 9 numbers, T: 3 (x_velo = R x_imu + T)

Frames: base_link is the OXTS unit's IMU frame (x forward, y left, z up); its roll, pitch
and yaw (counter-clockwise from east) are already relative to ENU. Stamps are local time
written as text; they are read as UTC, to the nanosecond. Reflectance (0..1) is intensity.
Bad input is an ``OffroadDataError`` naming the file.
"""

from __future__ import annotations

import hashlib
import os
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from offroad_data.errors import OffroadDataError
from offroad_data.files import check_input
from offroad_data.hashing import hash_file
from offroad_data.ingest.extrinsics import Extrinsic
from offroad_data.ingest.scan import Scan

VELO, OXTS, DATA = "velodyne_points", "oxts", "data"
CALIB_NAME = "calib_imu_to_velo.txt"
POINT_BYTES = 16  # float32 x, y, z, reflectance
OXTS_FIELDS = ("lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu "
               "pos_accuracy vel_accuracy navstat numsats posmode velmode orimode").split()
_STAMP = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d)(?:\.(\d{1,9}))?$")


@dataclass(frozen=True)
class OxtsRecords:
    """A drive's K OXTS records in time order: the INS solution of the IMU frame."""

    t_ns: np.ndarray  # (K,) int64 nanoseconds (UTC)
    lat_deg: np.ndarray  # (K,) WGS-84 latitude, degrees
    lon_deg: np.ndarray  # (K,) longitude, degrees
    alt_m: np.ndarray  # (K,) altitude, metres
    rpy_rad: np.ndarray  # (K, 3) roll, pitch, yaw in radians (yaw 0 = east, counter-clockwise)
    gyro_rad_s: np.ndarray  # (K, 3) wx, wy, wz in the IMU frame, rad/s

    def __post_init__(self) -> None:
        k = self.t_ns.shape
        if len(k) != 1 or any(a.shape != k for a in (self.lat_deg, self.lon_deg, self.alt_m)) \
                or self.rpy_rad.shape != (*k, 3) or self.gyro_rad_s.shape != (*k, 3):
            raise ValueError(f"OXTS arrays must be (K,) and (K, 3), got t {self.t_ns.shape}, "
                             f"rpy {self.rpy_rad.shape}, gyro {self.gyro_rad_s.shape}")


@dataclass(frozen=True)
class KittiDrive:
    """A checked KITTI raw drive: its files, stamps and calibration (nothing read in bulk)."""

    folder: Path
    scan_files: tuple[Path, ...]  # velodyne_points/data/*.bin in name order
    scan_ns: np.ndarray  # (N,) int64: when the sensor faced forward (timestamps.txt)
    sweep_start_ns: np.ndarray | None  # (N,) int64 sweep starts and ends, where the files are
    sweep_end_ns: np.ndarray | None
    oxts_files: tuple[Path, ...]  # oxts/data/*.txt in name order
    oxts_ns: np.ndarray  # (K,) int64
    calib: Path | None  # calib_imu_to_velo.txt; None only where not needed (inspect)
    lost_scans: int = 0  # records lost in recording: an empty stamp line and no file
    lost_oxts: int = 0

    def __post_init__(self) -> None:
        if self.scan_ns.shape != (len(self.scan_files),) or \
                self.oxts_ns.shape != (len(self.oxts_files),):
            raise ValueError(f"{self.folder}: {len(self.scan_files)} scans with "
                             f"{self.scan_ns.shape} stamps, {len(self.oxts_files)} OXTS records "
                             f"with {self.oxts_ns.shape}")

    @property
    def name(self) -> str:
        return self.folder.name

    def files(self) -> list[Path]:
        """Every file the toolkit reads of the drive, in a fixed order."""
        velo = self.folder / VELO
        stamps = [velo / n for n in ("timestamps.txt", "timestamps_start.txt",
                                     "timestamps_end.txt") if (velo / n).is_file()]
        calib = [self.calib] if self.calib is not None else []
        return [*stamps, *self.scan_files, self.folder / OXTS / "timestamps.txt",
                *self.oxts_files, *calib]


def is_kitti_drive(path: str | Path) -> bool:
    """Whether ``path`` is a folder with velodyne_points/ and oxts/ in it."""
    p = Path(path)
    return (p / VELO).is_dir() and (p / OXTS).is_dir()


def open_drive(folder: str | Path, calib: str | Path | None = None, *,
               need_calib: bool = True) -> KittiDrive:
    """Check a drive folder's layout and read its stamps; ``calib`` (default: the date folder's
    calib_imu_to_velo.txt) names the IMU-to-Velodyne calibration, which must be found unless
    ``need_calib`` is False."""
    folder = Path(folder)
    if not folder.is_dir():
        raise OffroadDataError(f"KITTI drive {folder} is not a folder")
    scans = _data_files(folder / VELO, (".bin", ".txt"))
    oxts = _data_files(folder / OXTS, (".txt",))
    scan_ns, lost_scans = _stamps_for(folder / VELO / "timestamps.txt", scans, "scans")
    ends = [folder / VELO / f"timestamps_{w}.txt" for w in ("start", "end")]
    start = end = None
    if all(p.is_file() for p in ends):
        start, end = (_stamps_for(p, scans, "scans")[0] for p in ends)
    oxts_ns, lost_oxts = _stamps_for(folder / OXTS / "timestamps.txt", oxts, "OXTS records")
    found = (folder, tuple(scans), scan_ns, start, end, tuple(oxts), oxts_ns)
    lost = (lost_scans, lost_oxts)
    if calib is None:
        calib = folder.parent / CALIB_NAME
        if not calib.is_file() and not need_calib:
            return KittiDrive(*found, None, *lost)
        if not calib.is_file():
            raise OffroadDataError(
                f"{folder}: no calibration found: {calib} does not exist (it lies in the date "
                f"folder of the KITTI download, {folder.parent.name}_calib.zip); give it with "
                "--calib FILE")
    calib = check_input(calib, "calibration file")
    read_calib(calib)  # a bad calibration fails before any scan is read
    return KittiDrive(*found, calib, *lost)


def _data_files(sensor: Path, suffixes: tuple[str, ...]) -> list[Path]:
    """The data files of a sensor folder in index order: KITTI names them by their index
    (``0000000042.bin``); ``_extract`` drives keep the Velodyne's as text (``.txt``)."""
    data = sensor / DATA
    if not data.is_dir():
        raise OffroadDataError(f"{data} does not exist: not a KITTI raw drive (it needs "
                               f"{VELO}/{DATA}/*.bin and {OXTS}/{DATA}/*.txt)")
    kinds = [sorted(data.glob(f"*{suffix}")) for suffix in suffixes]
    kinds = [k for k in kinds if k]
    if len(kinds) != 1:
        raise OffroadDataError(f"{data} holds {'no' if not kinds else 'both'} "
                               f"{' and '.join(f'*{x}' for x in suffixes)} files; it needs one "
                               "kind")
    for f in kinds[0]:
        if not f.stem.isdigit():
            raise OffroadDataError(f"{f}: a KITTI data file is named by its index "
                                   "(0000000042)")
        check_input(f, "KITTI data file")
    return sorted(kinds[0], key=lambda f: int(f.stem))


def _stamps_for(path: Path, files: list[Path], what: str) -> tuple[np.ndarray, int]:
    """The stamps of ``files`` (line k holds the stamp of the file of index k) and how many
    records KITTI lost in recording (an empty line, and no file of its index)."""
    if not os.path.lexists(path):
        raise OffroadDataError(f"{path} does not exist (a KITTI drive has one stamp per file)")
    lines = read_stamps(check_input(path, "KITTI timestamps file"))
    index = [int(f.stem) for f in files]
    given = sum(s is not None for s in lines)
    for f, k in zip(files, index, strict=True):
        if k >= len(lines) or lines[k] is None:
            raise OffroadDataError(
                f"{path}: {given} timestamps for {len(files)} {what} in {path.parent / DATA}; "
                f"line {k + 1} (for {f.name}) is {'empty' if k < len(lines) else 'missing'}: "
                "they must match one to one")
    if given != len(files):
        have = set(index)
        extra = next(k for k, s in enumerate(lines) if s is not None and k not in have)
        raise OffroadDataError(
            f"{path}: {given} timestamps for {len(files)} {what} in {path.parent / DATA}; "
            f"line {extra + 1} has no file of index {extra}: they must match one to one")
    return np.array([lines[k] for k in index], dtype=np.int64), len(lines) - given


def read_stamps(path: str | Path) -> list[int | None]:
    """A KITTI timestamps file (``2011-09-26 13:02:25.964389445`` a line) as nanoseconds,
    read as UTC; None for an empty line (KITTI's mark of a record lost in recording), blank
    lines at the end dropped; a line that does not parse is an error naming the file and
    line."""
    lines = [ln.strip() for ln in Path(path).read_text().splitlines()]
    while lines and not lines[-1]:
        lines.pop()
    return [parse_stamp(ln, f"{path} line {n}") if ln else None
            for n, ln in enumerate(lines, 1)]


def parse_stamp(text: str, where: str) -> int:
    """``YYYY-MM-DD HH:MM:SS.fffffffff`` -> nanoseconds since the epoch (UTC)."""
    m = _STAMP.match(text)
    if m is None:
        raise OffroadDataError(f"{where}: {text!r} is not a time like 2011-09-26 "
                               "13:02:25.964389445")
    try:
        day = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S").replace(tzinfo=timezone.utc)
    except ValueError as err:
        raise OffroadDataError(f"{where}: {text!r}: {err}") from err
    return int(day.timestamp()) * 1_000_000_000 + int((m.group(2) or "0").ljust(9, "0"))


def read_calib(path: str | Path) -> Extrinsic:
    """calib_imu_to_velo.txt (``R:`` 9 numbers row-major, ``T:`` 3, taking IMU-frame points
    into the Velodyne frame) as the Velodyne's pose in base_link (the IMU frame)."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise OffroadDataError(f"calibration {path} cannot be read: {err}") from err
    got: dict[str, np.ndarray] = {}
    for line in lines:
        key, _, rest = line.partition(":")
        if key.strip() in ("R", "T"):
            try:
                got[key.strip()] = np.array(rest.split(), dtype=np.float64)
            except ValueError as err:
                raise OffroadDataError(f"{path}: {key.strip()}: not numbers ({err})") from err
    r, t = got.get("R"), got.get("T")
    if r is None or t is None or r.shape != (9,) or t.shape != (3,):
        raise OffroadDataError(f"{path}: needs a line 'R: ' with 9 numbers and 'T: ' with 3 "
                               "(the IMU-to-Velodyne transform of KITTI's calib_imu_to_velo.txt)")
    r_velo_imu = r.reshape(3, 3)
    if not (np.allclose(r_velo_imu @ r_velo_imu.T, np.eye(3), atol=1e-3)
            and np.linalg.det(r_velo_imu) > 0):
        raise OffroadDataError(f"{path}: R is not a rotation matrix: {r.tolist()}")
    # x_velo = R x_imu + T, so x_imu = R^T x_velo - R^T T: the Velodyne's pose in base_link.
    rot = Rotation.from_matrix(r_velo_imu).inv()
    return Extrinsic(-rot.apply(t), rot)


def read_oxts(drive: KittiDrive) -> OxtsRecords:
    """Every OXTS record of the drive; a file without one line of 30 numbers is an error."""
    rows = np.empty((len(drive.oxts_files), len(OXTS_FIELDS)))
    for k, path in enumerate(drive.oxts_files):
        words = path.read_text().split()
        if len(words) != len(OXTS_FIELDS):
            raise OffroadDataError(f"{path}: {len(words)} numbers, an OXTS record has "
                                   f"{len(OXTS_FIELDS)} ({' '.join(OXTS_FIELDS)})")
        try:
            rows[k] = np.array(words, dtype=np.float64)
        except ValueError as err:
            raise OffroadDataError(f"{path}: not numbers ({err})") from err
    col = {name: k for k, name in enumerate(OXTS_FIELDS)}
    return OxtsRecords(drive.oxts_ns.copy(), rows[:, col["lat"]], rows[:, col["lon"]],
                       rows[:, col["alt"]], rows[:, [col["roll"], col["pitch"], col["yaw"]]],
                       rows[:, [col["wx"], col["wy"], col["wz"]]])


def read_scan(path: Path, index: int, stamp_ns: int) -> Scan:
    """One sweep (.bin, or .txt in _extract drives) as a Scan (no per-point time, no ring);
    NaN and inf dropped, counted."""
    if path.suffix == ".txt":  # _extract drives: a line "x y z reflectance" a point
        try:
            with warnings.catch_warnings():  # an empty file is an empty sweep, counted later
                warnings.simplefilter("ignore", UserWarning)
                pts = np.loadtxt(path, dtype=np.float32, ndmin=2)
        except ValueError as err:
            raise OffroadDataError(f"{path}: not lines of 4 numbers (x, y, z, reflectance): "
                                   f"{err}") from err
        if pts.size == 0:
            pts = pts.reshape(0, 4)
        if pts.shape[1] != 4:
            raise OffroadDataError(f"{path}: lines of {pts.shape[1]} numbers, a point has 4 "
                                   "(x, y, z, reflectance)")
    else:
        size = path.stat().st_size
        if size % POINT_BYTES:
            raise OffroadDataError(f"{path}: {size} bytes is not a whole number of "
                                   f"{POINT_BYTES}-byte points (float32 x, y, z, reflectance): "
                                   "the file is damaged")
        pts = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    ok = np.isfinite(pts).all(axis=1)
    if not ok.all():
        pts = pts[ok]
    return Scan(index=index, stamp_ns=int(stamp_ns), xyz=pts[:, :3].astype(np.float64),
                intensity=pts[:, 3].copy(), ring=None, time=None,
                dropped=int(len(ok) - np.count_nonzero(ok)))


def scans(drive: KittiDrive) -> Iterator[Scan]:
    """The drive's sweeps in file order, one in memory at a time."""
    for index, (path, stamp) in enumerate(zip(drive.scan_files, drive.scan_ns, strict=True)):
        yield read_scan(path, index, int(stamp))


def drive_digest(drive: KittiDrive) -> str:
    """sha256 over the names (relative to the drive's folder) and contents of every file the
    toolkit reads of the drive, the calibration included: any edit changes it."""
    h = hashlib.sha256()
    for f in drive.files():
        name = f.relative_to(drive.folder) if f.is_relative_to(drive.folder) else f.name
        h.update(f"{name}\0".encode())
        hash_file(h, f)
    return h.hexdigest()


def drive_info(folder: str | Path, calib: str | Path | None = None) -> dict:
    """``offroad-data inspect DRIVE``: scans, OXTS records, rates, duration, points a scan
    (from the file sizes) and the calibration; reads the stamps only."""
    d = open_drive(folder, calib, need_calib=False)

    def rate(t: np.ndarray) -> float | None:
        return (len(t) - 1) / ((t[-1] - t[0]) * 1e-9) if len(t) > 1 and t[-1] > t[0] else None

    text = d.scan_files[0].suffix == ".txt"  # points a scan: from the .bin files' sizes
    points = np.array([0 if text else f.stat().st_size // POINT_BYTES for f in d.scan_files])
    first, last = min(d.scan_ns[0], d.oxts_ns[0]), max(d.scan_ns[-1], d.oxts_ns[-1])
    sweep = (float(np.median(d.sweep_end_ns - d.sweep_start_ns)) * 1e-9
             if d.sweep_start_ns is not None and d.sweep_end_ns is not None else None)
    mount = read_calib(d.calib) if d.calib is not None else None
    return {"path": str(d.folder), "format": "kitti-raw", "start_ns": int(first),
            "end_ns": int(last), "duration_s": (last - first) * 1e-9,
            "scans": len(d.scan_files), "scan_rate_hz": rate(d.scan_ns), "sweep_s": sweep,
            "points_min": None if text else int(points.min()),
            "points_mean": None if text else float(points.mean()),
            "points_max": None if text else int(points.max()),
            "lost_scans": d.lost_scans, "oxts": len(d.oxts_files), "lost_oxts": d.lost_oxts,
            "oxts_rate_hz": rate(d.oxts_ns), "calib": str(d.calib) if mount else None,
            "velodyne_in_imu_xyz": mount.t.tolist() if mount else None,
            "velodyne_in_imu_rpy_deg": mount.r.as_euler("xyz", degrees=True).tolist()
            if mount else None}


def format_drive_info(info: dict) -> str:
    """Human-readable lines of ``drive_info``."""
    def hz(v: float | None) -> str:
        return f"{v:.2f} Hz" if v is not None else "-"

    sweep = f", sweep {info['sweep_s'] * 1e3:.1f} ms" if info["sweep_s"] is not None else ""
    points = ("points/scan: text files (not counted)" if info["points_min"] is None else
              f"points/scan min {info['points_min']} mean {info['points_mean']:.0f} max "
              f"{info['points_max']}")
    lost_s = f", {info['lost_scans']} lost in recording" if info["lost_scans"] else ""
    lost_o = f", {info['lost_oxts']} lost in recording" if info["lost_oxts"] else ""
    if info["calib"] is None:
        calib = f"none found ({CALIB_NAME} is not in the date folder): give --calib FILE"
    else:
        xyz = " ".join(f"{v:.3f}" for v in info["velodyne_in_imu_xyz"])
        rpy = " ".join(f"{v:.2f}" for v in info["velodyne_in_imu_rpy_deg"])
        calib = f"{info['calib']}: Velodyne in the IMU frame at {xyz} m, rpy {rpy} deg"
    return "\n".join([
        f"drive     {info['path']} (KITTI raw)",
        f"duration  {info['duration_s']:.2f} s   start {info['start_ns']} ns",
        f"scans     {info['scans']} at {hz(info['scan_rate_hz'])}{sweep}, {points}{lost_s}",
        f"oxts      {info['oxts']} records at {hz(info['oxts_rate_hz'])}{lost_o}",
        f"calib     {calib}",
    ])
