"""Deskew: move every point of a sweep into the sensor frame at the sweep's stamp.

Each point was measured at its own time while the vehicle moved. With a per-point time field
that time is used; without one (KITTI-style clouds carry only x, y, z, intensity) it is
estimated from the point's azimuth, assuming the Velodyne's clockwise spin starting straight
behind (the ROS driver's default cut) over one sweep period. The motion comes from the pose
stream: gyro-integrated rotation and the smoothed GNSS velocity.
"""

from __future__ import annotations

import numpy as np

from offroad_data.ingest.extrinsics import Extrinsic
from offroad_data.mapping.poses import PoseStream

TIME_QUANTUM = 1e-4  # seconds; points within 0.1 ms share one motion (0.5 mm at 5 m/s)


def azimuth_times(xyz: np.ndarray, sweep_s: float) -> np.ndarray:
    """Seconds after the sweep start for a clockwise spin that starts straight behind."""
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    return np.mod(np.pi - az, 2 * np.pi) / (2 * np.pi) * sweep_s


def deskew(xyz: np.ndarray, times: np.ndarray, stream: PoseStream, stamp_ns: int,
           lidar: Extrinsic) -> np.ndarray:
    """Points (N, 3) in the lidar frame at their own times -> the lidar frame at ``stamp_ns``."""
    q = np.round(np.asarray(times) / TIME_QUANTUM).astype(np.int64)
    q0 = int(q.min()) if len(q) else 0
    q = q - q0
    bins = np.flatnonzero(np.bincount(q))  # the distinct time bins, without sorting
    lookup = np.zeros(int(bins[-1]) + 1 if len(bins) else 1, np.int64)
    lookup[bins] = np.arange(len(bins))
    inverse = lookup[q]
    rel_r, rel_t = stream.relative_motion(stamp_ns, (bins + q0) * TIME_QUANTUM)
    # base_link(t) -> base_link(stamp) per bin, then lidar -> base and back.
    r_l = lidar.r.as_matrix()
    m = np.einsum("ij,njk,kl->nil", r_l.T, rel_r.as_matrix(), r_l)  # lidar(t) -> lidar(stamp)
    off = np.einsum("ij,nj->ni", r_l.T,
                    rel_r.apply(np.tile(lidar.t, (len(rel_t), 1))) + rel_t - lidar.t)
    out = np.empty_like(xyz, dtype=np.float64)
    # row by row: cheaper than gathering a 3x3 matrix per point; each entry's bins gathered
    # from a contiguous column, and the points' coordinates as contiguous columns (numpy is
    # slower on the strided views)
    cols = [np.ascontiguousarray(xyz[:, k], dtype=np.float64) for k in range(3)]
    mc = m.reshape(len(m), 9).T.copy()
    oc = off.T.copy()
    for k in range(3):
        out[:, k] = (mc[3 * k].take(inverse) * cols[0] + mc[3 * k + 1].take(inverse) * cols[1]
                     + mc[3 * k + 2].take(inverse) * cols[2] + oc[k].take(inverse))
    return out
