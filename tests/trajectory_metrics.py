"""Trajectory and map error measures written for the tests, independent of the toolkit.

ATE after one rigid (SE3, no scale) alignment by Umeyama's method, and RPE over a travelled
distance, as trajectory tools such as evo compute them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp


def read_tum(path):
    a = np.loadtxt(path, ndmin=2)
    sec = np.array([line.split()[0] for line in open(path)])
    t = np.array([int(s.split(".")[0]) * 10**9 + int(s.split(".")[1].ljust(9, "0")[:9])
                  for s in sec])
    return t, a[:, 1:4], Rotation.from_quat(a[:, 4:8])


def truth_at(truth_dir, t_ns):
    p = pd.read_parquet(f"{truth_dir}/poses.parquet")
    tt = p["t_ns"].to_numpy()
    pos = np.stack([np.interp(t_ns, tt, p[c]) for c in "xyz"], 1)
    slerp = Slerp((tt - tt[0]) * 1e-9, Rotation.from_quat(p[["qx", "qy", "qz", "qw"]].to_numpy()))
    return pos, slerp((t_ns - tt[0]) * 1e-9)


def umeyama(a, b):
    """R, t minimising |R a + t - b|^2."""
    ma, mb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ma).T @ (b - mb))
    d = np.eye(3)
    d[2, 2] = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ d @ u.T
    return r, mb - r @ ma


def ate(est_p, est_r, tru_p, tru_r):
    """(RMS position error m, RMS heading error deg) after one rigid alignment."""
    r, t = umeyama(est_p, tru_p)
    err = np.linalg.norm(est_p @ r.T + t - tru_p, axis=1)
    aligned = Rotation.from_matrix(r) * est_r
    dyaw = aligned.as_euler("ZYX")[:, 0] - tru_r.as_euler("ZYX")[:, 0]
    dyaw = np.degrees(np.angle(np.exp(1j * dyaw)))
    return float(np.sqrt(np.mean(err**2))), float(np.sqrt(np.mean(dyaw**2)))


def rpe(est_p, est_r, tru_p, tru_r, distance=10.0):
    """(RMS translation error m, RMS rotation error deg) of relative poses `distance` apart."""
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tru_p, axis=0), axis=1))])
    et, er = [], []
    for i in range(len(d)):
        j = np.searchsorted(d, d[i] + distance)
        if j >= len(d):
            break
        pe = est_r[i].inv().apply(est_p[j] - est_p[i])
        pt = tru_r[i].inv().apply(tru_p[j] - tru_p[i])
        rel = (tru_r[i].inv() * tru_r[j]).inv() * (est_r[i].inv() * est_r[j])
        et.append(np.linalg.norm(pe - pt))
        er.append(np.degrees(rel.magnitude()))
    assert len(et) > 10
    return float(np.sqrt(np.mean(np.square(et)))), float(np.sqrt(np.mean(np.square(er))))
