"""Poses from GNSS/IMU (or odometry): base_link in the local ENU world at any time.

World frame: local ENU with its origin at the first valid GNSS fix, or at a datum the user
gives. Positions come from the GNSS antenna moved to base_link with the extrinsics; the
orientation from the IMU (REP-145: relative to ENU) or from odometry. Between samples,
positions are interpolated linearly and rotations by SLERP. For deskewing, the motion within
a sweep uses the gyro's integral (smooth at 100 Hz, where the attitude filter's output jitters)
and the velocity of the GNSS track smoothed over a second.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from offroad_data.errors import OffroadDataError
from offroad_data.ingest.bags import IngestReport
from offroad_data.ingest.extrinsics import Extrinsic
from offroad_data.ingest.scan import stamp_ns
from offroad_data.mapping.geodesy import geodetic_to_enu

MAX_SPEED = 40.0  # m/s; a fix implying more than this since the last good one is a jump
GAP_S = 0.25  # an IMU or GNSS gap longer than this is reported


@dataclass(frozen=True)
class Datum:
    lat: float
    lon: float
    alt: float


@dataclass(frozen=True)
class PositionTrack:
    t_ns: np.ndarray  # (K,) int64
    xyz: np.ndarray  # (K, 3) metres, of the antenna (GNSS) or base_link (odometry)
    datum: Datum | None


@dataclass(frozen=True)
class OrientationTrack:
    t_ns: np.ndarray  # (K,)
    rot: Rotation  # world <- sensor
    gyro: np.ndarray | None  # (K, 3) rad/s in the sensor frame


def read_gnss(msgs: Iterable[tuple[int, int, Any]], topic: str, report: IngestReport,
              datum: Datum | None = None, max_lost_share: float = 1.0) -> PositionTrack:
    """Valid fixes in ENU; fixes without a fix, NaN, out of order or jumping are skipped.

    Jumps are found without trusting any one fix (``consistent_fixes``); the datum, where not
    given, is the first fix kept. More than ``max_lost_share`` of the fixes skipped is an
    error naming the topic."""
    t, lat, lon, alt = [], [], [], []
    received = 0
    for _, _, msg in msgs:
        received += 1
        if msg.status.status < 0:
            report.add(f"{topic}: fixes without a fix (status < 0), skipped")
            continue
        if not np.isfinite([msg.latitude, msg.longitude, msg.altitude]).all():
            report.add(f"{topic}: fixes with NaN, skipped")
            continue
        s = stamp_ns(msg)
        if t and s <= t[-1]:
            report.add(f"{topic}: fixes out of time order, skipped")
            continue
        t.append(s)
        lat.append(msg.latitude)
        lon.append(msg.longitude)
        alt.append(msg.altitude)
    return geodetic_track(np.array(t, dtype=np.int64), np.array(lat), np.array(lon),
                          np.array(alt), topic, report, datum=datum, received=received,
                          max_lost_share=max_lost_share)


def geodetic_track(t_ns: np.ndarray, lat: np.ndarray, lon: np.ndarray, alt: np.ndarray,
                   topic: str, report: IngestReport, *, datum: Datum | None, received: int,
                   max_lost_share: float) -> PositionTrack:
    """Fixes (time-ordered ns, degrees, metres) in ENU: jumping fixes dropped and counted
    (``consistent_fixes``), the datum, where not given, the first fix kept; more than
    ``max_lost_share`` of the ``received`` fixes lost is an error naming ``topic``."""
    if len(t_ns) < 2:
        why = "; ".join(f"{what.removeprefix(topic + ': ')}: {n}"
                        for what, n in sorted(report.counts.items())
                        if what.startswith(topic + ": ") and n)
        order = (": their header stamps run backwards in the order the bag records them"
                 if "out of time order" in why else "")
        raise OffroadDataError(f"{topic}: {len(t_ns)} usable GNSS fix(es); at least 2 are "
                               f"needed ({received} received"
                               f"{f'; {why}' if why else ''}){order}")
    lat_a, lon_a, alt_a = np.asarray(lat), np.asarray(lon), np.asarray(alt)
    first = datum or Datum(float(lat_a[0]), float(lon_a[0]), float(alt_a[0]))
    enu = geodetic_to_enu(lat_a, lon_a, alt_a, first.lat, first.lon, first.alt)
    t_arr = np.asarray(t_ns, dtype=np.int64)
    keep = consistent_fixes(t_arr, enu)
    if (~keep).any():
        report.add(f"{topic}: fixes jumping faster than {MAX_SPEED:g} m/s, skipped",
                   int((~keep).sum()))
    lost = received - int(keep.sum())
    if lost > max_lost_share * received:
        raise OffroadDataError(
            f"{topic}: {lost} of {received} GNSS fixes are unusable (no fix, NaN, out of "
            f"order or jumping; more than {max_lost_share:.0%}): the position track cannot be "
            "trusted (raise map.max_lost_share to accept it)")
    if datum is None:  # the first fix kept, not the first received
        k0 = int(np.flatnonzero(keep)[0])
        datum = Datum(float(lat_a[k0]), float(lon_a[k0]), float(alt_a[k0]))
        enu = geodetic_to_enu(lat_a, lon_a, alt_a, datum.lat, datum.lon, datum.alt)
    gaps = np.diff(t_arr[keep]) > GAP_S * 1e9
    if gaps.any():
        report.add(f"{topic}: gaps longer than {GAP_S} s (bridged by interpolation)",
                   int(gaps.sum()))
    return PositionTrack(t_arr[keep], enu[keep], datum)


def consistent_fixes(t_ns: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Which fixes to keep: the largest set that a vehicle could have driven, no fix trusted
    on its own (the first included).

    Consecutive fixes no faster apart than MAX_SPEED (plus 2 m of noise) form runs; the kept
    fixes are the chain of runs, in time order, with the most fixes in all whose joins (the
    last fix of one run to the first of the next) are also no faster apart. A bad first fix
    is a run of one, a lasting step two runs that cannot be joined: the larger one wins.
    """
    n = len(t_ns)
    if n < 2:
        return np.ones(n, bool)

    def feasible(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        dt = (t_ns[b] - t_ns[a]) * 1e-9
        return np.linalg.norm(xyz[b, :2] - xyz[a, :2], axis=-1) <= MAX_SPEED * dt + 2.0

    cuts = np.flatnonzero(~feasible(np.arange(n - 1), np.arange(1, n))) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [n]])  # exclusive
    size = ends - starts
    best = size.astype(np.int64).copy()  # most fixes of a chain that ends with run i
    prev = np.full(len(starts), -1)
    for i in range(1, len(starts)):
        j = np.arange(i)
        ok = feasible(ends[j] - 1, np.full(i, starts[i]))
        if ok.any():
            cand = np.where(ok, best[j], -1)
            k = int(np.argmax(cand))
            best[i] = size[i] + cand[k]
            prev[i] = k
    keep = np.zeros(n, bool)
    i = int(np.argmax(best))
    while i >= 0:
        keep[starts[i]:ends[i]] = True
        i = int(prev[i])
    return keep


def read_imu(msgs: Iterable[tuple[int, int, Any]], topic: str, report: IngestReport
             ) -> OrientationTrack:
    """IMU orientations (must be filled) and angular velocities."""
    t, q, w = [], [], []
    for index, _, msg in msgs:
        o = msg.orientation
        quat = np.array([o.x, o.y, o.z, o.w])
        if msg.orientation_covariance[0] == -1 or not 0.5 < np.linalg.norm(quat) < 1.5:
            raise OffroadDataError(
                f"{topic} message {index}: the IMU carries no orientation; give an odometry "
                "topic (--odom-topic) for the orientation"
            )
        s = stamp_ns(msg)
        if t and s <= t[-1]:
            report.add(f"{topic}: samples out of time order, skipped")
            continue
        t.append(s)
        q.append(quat)
        av = msg.angular_velocity
        w.append([av.x, av.y, av.z])
    if len(t) < 2:
        raise OffroadDataError(f"{topic}: {len(t)} IMU sample(s); at least 2 are needed")
    t_arr = np.array(t, dtype=np.int64)
    gaps = np.diff(t_arr) > GAP_S * 1e9
    if gaps.any():
        report.add(f"{topic}: gaps longer than {GAP_S} s (bridged by SLERP)", int(gaps.sum()))
    return OrientationTrack(t_arr, Rotation.from_quat(np.array(q)), np.array(w))


def read_odometry(msgs: Iterable[tuple[int, int, Any]], topic: str, report: IngestReport
                  ) -> tuple[PositionTrack, OrientationTrack]:
    """Positions and orientations of nav_msgs/Odometry (its frame taken as the local world)."""
    t, p, q = [], [], []
    for _, _, msg in msgs:
        s = stamp_ns(msg)
        if t and s <= t[-1]:
            report.add(f"{topic}: samples out of time order, skipped")
            continue
        pp, oo = msg.pose.pose.position, msg.pose.pose.orientation
        t.append(s)
        p.append([pp.x, pp.y, pp.z])
        q.append([oo.x, oo.y, oo.z, oo.w])
    if len(t) < 2:
        raise OffroadDataError(f"{topic}: {len(t)} odometry message(s); at least 2 are needed")
    t_arr = np.array(t, dtype=np.int64)
    return (PositionTrack(t_arr, np.array(p), None),
            OrientationTrack(t_arr, Rotation.from_quat(np.array(q)), None))


class PoseStream:
    """base_link in the world at any time, from a position and an orientation track."""

    def __init__(self, positions: PositionTrack, orientations: OrientationTrack, *,
                 position_frame: Extrinsic, orientation_frame: Extrinsic,
                 extrapolate_ns: int = 0) -> None:
        """``extrapolate_ns``: how far past either end of the tracks poses are given, at the
        end's velocity and turn rate (0: the tracks' span only)."""
        if extrapolate_ns < 0:
            raise ValueError(f"extrapolate_ns must be >= 0, got {extrapolate_ns}")
        self.datum = positions.datum
        self._ot = orientations.t_ns
        self._t0 = int(orientations.t_ns[0])
        base_rot = orientations.rot * orientation_frame.r.inv()  # world <- base
        self._slerp = Slerp((orientations.t_ns - self._t0) * 1e-9, base_rot)
        # Antenna (or odometry frame origin) -> base_link, with the orientation at each fix.
        r_at = self.rotation(positions.t_ns)
        self._pt = positions.t_ns
        self._p = positions.xyz - r_at.apply(position_frame.t)
        self._v = _smoothed_velocity(self._pt, self._p, window_s=1.0)
        if orientations.gyro is not None:
            gyro_base = orientation_frame.r.apply(orientations.gyro)
            dt = np.diff(orientations.t_ns) * 1e-9
            inc = 0.5 * (gyro_base[1:] + gyro_base[:-1]) * dt[:, None]
            self._gyro_int = np.concatenate([np.zeros((1, 3)), np.cumsum(inc, axis=0)])
        else:
            self._gyro_int = None
        self.start_ns = max(int(positions.t_ns[0]), int(orientations.t_ns[0])) - extrapolate_ns
        self.end_ns = min(int(positions.t_ns[-1]), int(orientations.t_ns[-1])) + extrapolate_ns
        # turn rates (rad/s, in the body frame) over the first and last orientation steps
        self._rate = [np.zeros(3), np.zeros(3)]
        if len(self._ot) > 1:
            self._rate = [(base_rot[a].inv() * base_rot[b]).as_rotvec()
                          / ((self._ot[b] - self._ot[a]) * 1e-9) for a, b in ((0, 1), (-2, -1))]

    def covers(self, t_ns: int) -> bool:
        return self.start_ns <= t_ns <= self.end_ns

    def rotation(self, t_ns: np.ndarray) -> Rotation:
        """world <- base_link at the times; past the track's ends, turning at its end's rate."""
        t = np.asarray(t_ns)
        lo, hi = self._ot[0], self._ot[-1]
        out = self._slerp((np.clip(t, lo, hi) - self._t0) * 1e-9)
        before, after = np.atleast_1d(t < lo), np.atleast_1d(t > hi)
        if not (before.any() or after.any()):
            return out
        tt = np.atleast_1d(t)
        q = np.atleast_2d(out.as_quat())
        for mask, end, rate in ((before, lo, self._rate[0]), (after, hi, self._rate[1])):
            if mask.any():
                edge = self._slerp([(end - self._t0) * 1e-9])
                turn = Rotation.from_rotvec(np.outer((tt[mask] - end) * 1e-9, rate))
                q[mask] = (edge * turn).as_quat()
        return Rotation.from_quat(q if t.ndim else q[0])

    def position(self, t_ns: np.ndarray) -> np.ndarray:
        """base_link's world position at the times; past the track's ends, moving at its
        end's velocity."""
        t = np.asarray(t_ns, dtype=np.float64)
        p = np.stack([np.interp(t, self._pt, self._p[:, k]) for k in range(3)], axis=-1)
        lo, hi = float(self._pt[0]), float(self._pt[-1])
        if (t < lo).any() or (t > hi).any():
            dt = (np.minimum(t - lo, 0.0) + np.maximum(t - hi, 0.0)) * 1e-9
            v = np.where((t < lo)[..., None], self._v[0], self._v[-1])
            p = p + v * dt[..., None]
        return p

    def velocity(self, t_ns: np.ndarray) -> np.ndarray:
        t = np.asarray(t_ns, dtype=np.float64)
        return np.stack([np.interp(t, self._pt, self._v[:, k]) for k in range(3)], axis=-1)

    def matrix(self, t_ns: int) -> np.ndarray:
        """4x4 world <- base_link at one time."""
        m = np.eye(4)
        m[:3, :3] = self.rotation(np.array([t_ns])).as_matrix()[0]
        m[:3, 3] = self.position(np.array([t_ns]))[0]
        return m

    def relative_motion(self, t0_ns: int, dt_s: np.ndarray) -> tuple[Rotation, np.ndarray]:
        """base_link at t0 + dt expressed in base_link at t0: rotation and translation."""
        t = t0_ns + np.asarray(dt_s) * 1e9
        r0 = self.rotation(np.array([t0_ns]))[0]
        if self._gyro_int is not None:
            g = np.stack([np.interp(t, self._ot, self._gyro_int[:, k]) for k in range(3)], 1)
            g0 = np.array([np.interp(t0_ns, self._ot, self._gyro_int[:, k]) for k in range(3)])
            rel = Rotation.from_rotvec(g - g0)
        else:
            rel = r0.inv() * self.rotation(t)
        v = self.velocity(np.array([t0_ns]))[0]
        trans = r0.inv().apply(v)[None, :] * np.asarray(dt_s)[:, None]
        return rel, trans


def _smoothed_velocity(t_ns: np.ndarray, p: np.ndarray, window_s: float) -> np.ndarray:
    """Velocity by a local least-squares line over +-window_s/2 (robust to white noise)."""
    t = (t_ns - t_ns[0]) * 1e-9
    v = np.zeros_like(p)
    lo = np.searchsorted(t, t - window_s / 2)
    hi = np.searchsorted(t, t + window_s / 2, side="right")
    for k in range(len(t)):
        a, b = lo[k], max(hi[k], lo[k] + 2)
        b = min(b, len(t))
        a = max(0, min(a, b - 2))
        tt = t[a:b] - t[a:b].mean()
        den = (tt * tt).sum()
        if den > 0:
            v[k] = (tt[:, None] * (p[a:b] - p[a:b].mean(0))).sum(0) / den
    return v


def format_tum(t_ns: np.ndarray, xyz: np.ndarray, quat_xyzw: np.ndarray) -> str:
    """Poses as TUM text (evo's format): one line ``seconds x y z qx qy qz qw`` per pose."""
    return "".join(
        f"{int(t) // 1_000_000_000}.{int(t) % 1_000_000_000:09d} "
        f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"
        for t, p, q in zip(t_ns, xyz, quat_xyzw, strict=True))
