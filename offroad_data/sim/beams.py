"""The simulated HDL-64E's beams: the real unit's calibration, inverted with the decoder.

A calibration maps each raw reading (laser, head rotation, distance count) to a point; a
real unit's lasers sit at different heights and sideways offsets on the head and get
distance corrections that differ along x and y (the two-point correction), so that map is
not a ray from the sensor origin. Rather than re-derive it, the simulator asks the decoder
that reads the packets back (velodyne-decoder): it decodes a sweep of probe readings at
``PROBES`` distance counts, and keeps, for every firing and laser, the decoded points as a
function of the count, piecewise linear between probes 4 m apart.

A beam is cast along the straight line through its decoded points at 4 m and 60 m; the
count of a hit is the one whose decoded point lies at the hit's distance along that line
(by the piecewise-linear model), and the points the simulator publishes are the decoder's
own for those counts. So the PointCloud2 sweeps and the packets of a seed give the same
points, and a point lies within the model's error of the surface hit (tests/test_packets.py):
within 1 cm up to 15 m, at most 4 cm beyond (the decoder's points curve off a line by 1-3 cm
at 60-120 m, and step back by up to 3 cm at 25 m, where its two-point distance correction
ends), against the sensor's 2 cm range noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

from offroad_data.ingest.velodyne import LaserCalibration, decoder_config, read_calibration
from offroad_data.sim.packets import COLUMNS_PER_PACKET, encode_packets, n_packets

PROBES = np.concatenate([[1], np.arange(2048, 65536, 2048), [65535]]).astype(np.int64)
_LINE_FROM, _LINE_TO = 2048, 30720  # counts of the two decoded points a beam's line joins


@dataclass(frozen=True)
class BeamModel:
    """Decoded points of every firing and laser as a function of the distance count.

    Arrays indexed [probe, column, laser id]; lengths in metres in the sensor frame.
    """

    calib: LaserCalibration
    rotation: np.ndarray  # (columns,) int, 0.01 degree units
    points: np.ndarray  # (probes, columns, lasers, 3) float32: decoded point at each probe
    along: np.ndarray  # (probes, columns, lasers) float32: its distance along the line
    origin: np.ndarray  # (columns, lasers, 3) float64: the line's point nearest the centre
    direction: np.ndarray  # (columns, lasers, 3) float64 unit vectors
    # (6, lasers) seconds: when the decoder has each laser of each firing of a packet fire,
    # after the packet's timestamp (the HDL-64E fires its lasers in groups, not at once)
    firing_offset: np.ndarray

    @property
    def ring(self) -> np.ndarray:
        return self.calib.ring()

    def counts(self, distance: np.ndarray, col: np.ndarray, laser: np.ndarray) -> np.ndarray:
        """Continuous distance counts whose decoded points lie at ``distance`` along the
        beams (col, laser); NaN beyond the counts a packet can hold."""
        n_probes = len(PROBES)
        rows, first, second, last, step = self._along_rows
        beam = col * self.along.shape[2] + laser
        inside = (distance >= first[beam]) & (distance < last[beam])
        # The probe segment k with along[k] <= distance < along[k + 1]: a first guess from
        # the probes' even spacing (from the second probe on), stepped to the right one.
        k = np.floor((distance - second[beam]) / step).astype(np.int64) + 1
        k = np.where(inside, np.clip(k, 0, n_probes - 2), 0)
        start = beam * n_probes
        for _ in range(n_probes):
            a0, a1 = rows[start + k], rows[start + k + 1]
            up = inside & (a1 <= distance)
            down = inside & (a0 > distance)
            if not (up.any() or down.any()):
                break
            k = k + up - down
        out = PROBES[k] + (distance - a0) / (a1 - a0) * (PROBES[k + 1] - PROBES[k])
        return np.where(inside, out, np.nan)

    @cached_property
    def _along_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """``along`` laid out beam by beam, flat (beam b's probes at [b * probes, ...)); each
        beam's first, second and last probe apart (small arrays: cheap to gather from), and
        the mean spacing of the probes from the second to the last but one."""
        by_beam = np.ascontiguousarray(np.moveaxis(self.along, 0, -1)).reshape(-1, len(PROBES))
        step = float(np.mean(np.diff(by_beam[:, 1:-1], axis=1)))
        return (by_beam.ravel(), by_beam[:, 0].copy(), by_beam[:, 1].copy(),
                by_beam[:, -1].copy(), step)


def column_rotations(n_columns: int) -> np.ndarray:
    """Head rotation of each firing of a sweep, 0.01 degrees: from straight behind (18000),
    turning clockwise seen from above as the real head does."""
    return np.round(18000 + np.arange(n_columns) * (36000.0 / n_columns)).astype(np.int64) % 36000


@cache
def _grid_config(calib_path: str):
    """The decoder's config for a calibration, with no range limits (every count decodes)."""
    import velodyne_decoder as vd

    cfg = decoder_config(read_calibration(calib_path))
    return vd.Config(model=cfg.model, calibration=cfg.calibration, timestamp_first_packet=True,
                     min_range=0.0, max_range=1.0e4)


def decode_grid(calib: LaserCalibration, rotation: np.ndarray, counts: np.ndarray,
                *, times: bool = False):
    """(columns, lasers, 3) the decoder's points for one sweep of readings ``counts``
    (columns, lasers; every count > 0); with ``times`` also (columns, lasers) the decoder's
    firing time of each, in seconds after the start of its packet."""
    import velodyne_decoder as vd

    n_col = len(rotation)
    time_us = np.arange(n_packets(n_col), dtype=np.int64) * 1000
    buf = encode_packets(rotation, counts, np.full(counts.shape, 100, np.uint8), time_us)
    packets = vd.PacketVector([vd.VelodynePacket(float(t) * 1e-6, b.tobytes())
                               for t, b in zip(time_us, buf, strict=True)])
    _, pts = vd.ScanDecoder(_grid_config(calib.path)).decode(packets, as_pcl_structs=True)
    # Times are 1 ms a packet (above), so a point's packet is its time's whole milliseconds.
    packet = np.floor(pts["time"].astype(np.float64) * 1000.0 + 1e-3).astype(np.int64)
    firing = packet * COLUMNS_PER_PACKET + (pts["column"].astype(np.int64) % COLUMNS_PER_PACKET)
    laser = np.argsort(calib.ring())[pts["ring"].astype(np.int64)]
    keep = firing < n_col
    grid = np.full((n_col, calib.n_lasers, 3), np.nan)
    grid[firing[keep], laser[keep]] = np.stack([pts["x"], pts["y"], pts["z"]], axis=1)[keep]
    if np.isnan(grid).any():
        raise RuntimeError("the decoder left out probe readings: cannot model the beams")
    if not times:
        return grid
    when = np.full((n_col, calib.n_lasers), np.nan)
    when[firing[keep], laser[keep]] = (pts["time"].astype(np.float64) - packet * 1e-3)[keep]
    return grid, when


@cache
def beam_model(n_columns: int, calib_path: str | None = None) -> BeamModel:
    """The beams of a sweep of ``n_columns`` firings under a calibration (default: the
    shipped HDL-64E S2)."""
    calib = read_calibration(calib_path)
    rotation = column_rotations(n_columns)
    points = np.stack([decode_grid(calib, rotation, np.full((n_columns, calib.n_lasers), c))
                       for c in PROBES])
    _, when = decode_grid(calib, rotation, np.full((n_columns, calib.n_lasers), 1000), times=True)
    whole = (n_columns // COLUMNS_PER_PACKET) * COLUMNS_PER_PACKET
    offsets = when[:whole].reshape(-1, COLUMNS_PER_PACKET, calib.n_lasers)
    if np.ptp(offsets, axis=0).max() > 1e-6:
        raise RuntimeError("the decoder's firing times differ between packets")
    firing_offset = offsets[0]
    a = points[np.searchsorted(PROBES, _LINE_FROM)]
    b = points[np.searchsorted(PROBES, _LINE_TO)]
    direction = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    origin = a - direction * np.sum(a * direction, axis=-1, keepdims=True)
    along = np.sum((points - origin[None]) * direction[None], axis=-1)
    if not (np.diff(along, axis=0) > 0).all():
        raise RuntimeError(f"{calib.path}: decoded points do not move out along a beam as the "
                           "distance count grows")
    return BeamModel(calib=calib, rotation=rotation, points=points.astype(np.float32),
                     along=along.astype(np.float32), origin=origin, direction=direction,
                     firing_offset=firing_offset)
