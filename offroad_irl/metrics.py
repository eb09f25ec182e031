"""Figures of a planned path: Hausdorff distance to the expert's, reward by Eq. 1, shape."""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist
from scipy.stats import rankdata


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two paths' cells (K, >=2) [row, col], in cells."""
    d = cdist(np.asarray(a)[:, :2].astype(float), np.asarray(b)[:, :2].astype(float))
    return float(max(d.min(1).max(), d.min(0).max()))


def turns_per_metre(path: np.ndarray, resolution: float) -> float:
    """How often a path's direction of travel changes, per metre driven: the shape figure
    that tells a smooth line from one zig-zagging between lattice moves (0 for a straight
    path or one of fewer than three cells)."""
    d = np.diff(np.asarray(path)[:, :2].astype(float), axis=0)
    d = d[np.any(d != 0, axis=1)]
    if len(d) < 2:
        return 0.0
    unit = d / np.hypot(d[:, 0], d[:, 1])[:, None]
    changes = int((np.abs(unit[1:] - unit[:-1]).max(axis=1) > 1e-9).sum())
    return changes / float(np.hypot(d[:, 0], d[:, 1]).sum() * resolution)


def path_reward(reward: np.ndarray, path: np.ndarray, discount: float = 1.0) -> float:
    """Eq. 1: sum over the path's states of discount^(t-1) R(s_t); ``reward`` (H, W)."""
    path = np.asarray(path)
    weights = discount ** np.arange(len(path))
    return float((weights * reward[path[:, 0], path[:, 1]]).sum())


def crosses(mask: np.ndarray, path: np.ndarray) -> bool:
    """True when any cell of the path lies in the (H, W) mask."""
    path = np.asarray(path)
    return bool(mask[path[:, 0], path[:, 1]].any())


def expert_visitation(path: np.ndarray, shape: tuple[int, int], *,
                      weighted: bool = False) -> np.ndarray:
    """mu_D of one demonstration: visits of each cell along the lattice path, (H, W); with
    ``weighted``, each visit counts the length in cells of the move that leaves the cell
    (the last cell, where the path ends, counts 0)."""
    mu = np.zeros(shape, np.float64)
    if weighted:
        step = np.diff(np.asarray(path)[:, :2].astype(float), axis=0)
        w = np.append(np.hypot(step[:, 0], step[:, 1]), 0.0)
    else:
        w = np.ones(len(path))
    np.add.at(mu, (path[:, 0], path[:, 1]), w)
    return mu


def spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman's rank correlation of two paired samples (ties take their mean rank); None
    when either is constant or has fewer than 3 values."""
    a, b = np.ravel(a), np.ravel(b)
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(np.corrcoef(rankdata(a), rankdata(b))[0, 1])
