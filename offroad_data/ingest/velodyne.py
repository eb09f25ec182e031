"""Raw Velodyne packets (velodyne_msgs/VelodyneScan) decoded into sweeps.

A VelodyneScan message holds the UDP packets of one rotation (1206 bytes each: 12 firing
blocks of 32 returns, then a 4-byte timestamp in microseconds past the hour and two status
bytes). They are decoded with ``velodyne-decoder`` (the ROS driver's point model, validated
against VeloView) and a per-laser calibration in the ROS driver's YAML layout; the HDL-64E S2
calibration shipped in ``calib/`` is the default. Points come out in the sensor frame with
the ring (0 = lowest laser), the intensity and the firing time of each return, so deskewing
works as it does for PointCloud2 sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from ruamel.yaml import YAML, YAMLError

from offroad_data.errors import OffroadDataError
from offroad_data.ingest.scan import Scan, stamp_ns

VELODYNESCAN = "velodyne_msgs/msg/VelodyneScan"
PACKET_SIZE = 1206
DEFAULT_CALIBRATION = "64e_s2.1-sztaki.yaml"  # a real HDL-64E S2 (ros-drivers/velodyne, BSD)
# The keys every laser of a calibration must give (the others default to 0 in the decoder).
_LASER_KEYS = ("laser_id", "vert_correction", "rot_correction")


def default_calibration_path() -> Path:
    """The shipped HDL-64E S2 per-laser calibration."""
    return Path(str(resources.files("offroad_data.ingest").joinpath("calib", DEFAULT_CALIBRATION)))


@dataclass(frozen=True)
class LaserCalibration:
    """A per-laser calibration as read from its YAML file (angles in radians, lengths in m)."""

    path: str
    text: str  # the YAML, as given to the decoder
    lasers: tuple[dict[str, Any], ...]  # ordered by laser_id
    distance_resolution: float

    @property
    def n_lasers(self) -> int:
        return len(self.lasers)

    def values(self, key: str) -> np.ndarray:
        """One correction of every laser, by laser id (0 where the file leaves it out)."""
        return np.array([float(laser.get(key, 0.0)) for laser in self.lasers])

    def ring(self) -> np.ndarray:
        """(n_lasers,) ring of each laser id: 0 = the lowest elevation."""
        ring = np.empty(self.n_lasers, np.uint16)
        ring[np.argsort(self.values("vert_correction"), kind="stable")] = np.arange(self.n_lasers)
        return ring


def read_calibration(path: str | Path | None = None) -> LaserCalibration:
    """Read and check a per-laser calibration (ROS Velodyne driver YAML); None: the default.
    A file is read again whenever it changed (its size or mtime)."""
    path = Path(path) if path is not None else default_calibration_path()
    try:
        st = path.stat()
    except OSError as err:
        raise OffroadDataError(f"cannot read the per-laser calibration {path}: {err}") from err
    return _read_calibration(str(path), st.st_mtime_ns, st.st_size)


@cache
def _read_calibration(name: str, mtime_ns: int, size: int  # noqa: ARG001 - cache key
                      ) -> LaserCalibration:
    path = Path(name)
    try:
        text = path.read_text()
    except OSError as err:
        raise OffroadDataError(f"cannot read the per-laser calibration {path}: {err}") from err
    try:
        data = YAML(typ="safe").load(text)
    except YAMLError as err:
        raise OffroadDataError(f"{path}: not a YAML file ({str(err).splitlines()[0]})") from err
    if not isinstance(data, dict) or not isinstance(data.get("lasers"), list) or not data["lasers"]:
        raise OffroadDataError(f"{path}: not a per-laser calibration (expected a 'lasers' list, "
                               "as the ROS Velodyne driver's YAML files have)")
    for k, laser in enumerate(data["lasers"]):
        missing = [key for key in _LASER_KEYS if not isinstance(laser, dict) or key not in laser]
        if missing:
            raise OffroadDataError(f"{path}: laser entry {k} has no {', '.join(missing)}")
        bad = [key for key, value in laser.items() if key != "two_pt_correction_available"
               and not (isinstance(value, (int, float)) and np.isfinite(value))]
        if bad:
            raise OffroadDataError(f"{path}: laser {laser['laser_id']}: {', '.join(bad)} must be "
                                   "finite numbers")
    lasers = tuple(sorted(data["lasers"], key=lambda laser: int(laser["laser_id"])))
    ids = [int(laser["laser_id"]) for laser in lasers]
    if ids != list(range(len(ids))):
        raise OffroadDataError(f"{path}: laser ids must be 0..{len(ids) - 1}, each once")
    if "num_lasers" not in data:  # the decoder needs it; some driver files leave it out
        text = text.rstrip("\n") + f"\nnum_lasers: {len(ids)}\n"
    elif data["num_lasers"] != len(ids):
        raise OffroadDataError(f"{path}: num_lasers is {data['num_lasers']}, but the file "
                               f"lists {len(ids)} lasers")
    resolution = float(data.get("distance_resolution", 0.002))
    if not 0.0 < resolution < 1.0:
        raise OffroadDataError(f"{path}: distance_resolution must be in (0, 1) m, got {resolution}")
    return LaserCalibration(str(path), text, lasers, resolution)


def decoder_config(calib: LaserCalibration) -> Any:
    """velodyne-decoder's config for the calibration: HDL-64E S2 timings for 64 lasers (the
    64E sends no model byte), otherwise the model the packets name; times after the first
    packet of the sweep."""
    import velodyne_decoder as vd

    try:
        calibration = vd.Calibration.from_string(calib.text)
    except RuntimeError as err:
        raise OffroadDataError(f"{calib.path}: velodyne-decoder cannot read it ({err})") from err
    model = vd.Model.HDL64E_S2 if calib.n_lasers == 64 else None
    return vd.Config(model=model, calibration=calibration, timestamp_first_packet=True,
                     min_range=0.1, max_range=250.0)


BLOCK_IDS = (0xEEFF, 0xDDFF)  # upper (lasers 0-31) and lower (32-63) firing blocks


def block_ids(packets: np.ndarray) -> np.ndarray:
    """(n, 12) uint16 firing-block ids of (n, 1206) uint8 data packets (little-endian)."""
    head = packets[:, :1200].reshape(-1, 12, 100)
    return head[:, :, 0].astype(np.uint16) | (head[:, :, 1].astype(np.uint16) << 8)


def stamp_s(stamp: Any) -> float:
    """A ROS time (sec, nanosec) in seconds."""
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


class PacketDecoder:
    """Decodes VelodyneScan messages of one topic into sweeps (``Scan``)."""

    def __init__(self, calib_path: str | Path | None = None) -> None:
        import velodyne_decoder as vd

        self._vd = vd
        self.calib = read_calibration(calib_path)
        self._config = decoder_config(self.calib)

    def _check_blocks(self, block: np.ndarray, where: str) -> None:
        """Every firing block starts with a block id the calibration has lasers for: the
        decoder itself does not check (a damaged packet, or a 32-laser calibration given
        for 64-laser packets)."""
        bad = ~np.isin(block, BLOCK_IDS)
        if bad.any():
            k, b = (int(v[0]) for v in np.nonzero(bad))
            raise OffroadDataError(f"{where}: packet {k} block {b} starts with 0x{block[k, b]:04X},"
                                   " not a Velodyne firing block id (0xEEFF or 0xDDFF)")
        if self.calib.n_lasers < 64 and (block == BLOCK_IDS[1]).any():
            raise OffroadDataError(f"{where}: the packets hold lasers 32-63 (lower blocks), but "
                                   f"the calibration {self.calib.path} has "
                                   f"{self.calib.n_lasers}; give the sensor's with --lidar-calib")

    def decode(self, msg: Any, index: int, topic: str) -> Scan:
        """A VelodyneScan message as a Scan (sensor frame; times after the header stamp)."""
        vd = self._vd
        where = f"{topic} message {index}"
        raw = [np.asarray(packet.data, dtype=np.uint8) for packet in msg.packets]
        for k, data in enumerate(raw):
            if data.size != PACKET_SIZE:
                raise OffroadDataError(f"{where}: packet {k} has {data.size} bytes, not the "
                                       f"{PACKET_SIZE} of a Velodyne data packet")
        if raw:
            data = np.stack(raw)
            self._check_blocks(block_ids(data), where)
        packets = vd.PacketVector([vd.VelodynePacket(stamp_s(packet.stamp), d.tobytes())
                                   for packet, d in zip(msg.packets, raw, strict=True)])
        stamp = stamp_ns(msg)
        if len(packets) == 0:
            return Scan(index=index, stamp_ns=stamp, xyz=np.empty((0, 3)), intensity=None,
                        ring=None, time=None, dropped=0)
        try:
            first, pts = vd.ScanDecoder(self._config).decode(packets, as_pcl_structs=True)
        except (RuntimeError, ValueError, IndexError) as err:
            raise OffroadDataError(f"{where}: the packets cannot be decoded ({err}); is "
                                   f"{self.calib.path} the calibration of this sensor?") from err
        xyz = np.empty((len(pts), 3))
        xyz[:, 0], xyz[:, 1], xyz[:, 2] = pts["x"], pts["y"], pts["z"]
        ok = np.isfinite(xyz).all(axis=1)
        ring = pts["ring"].astype(np.uint16)
        if ring.size and int(ring.max()) >= self.calib.n_lasers:
            raise OffroadDataError(f"{where}: ring {int(ring.max())} in packets decoded with "
                                   f"{self.calib.n_lasers} lasers ({self.calib.path})")
        # The decoder counts point times from the first packet's sensor clock, which wraps
        # at the hour: a sweep that crosses it gets its later points back by 3600 s.
        time = pts["time"].astype(np.float64)
        time[time < -1800.0] += 3600.0
        time += float(first.host) - stamp * 1e-9
        dropped = int(np.count_nonzero(~ok))
        return Scan(index=index, stamp_ns=stamp, xyz=xyz[ok],
                    intensity=pts["intensity"][ok].astype(np.float32), ring=ring[ok],
                    time=time[ok], dropped=dropped)
