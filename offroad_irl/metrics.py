"""Figures of a planned path: Hausdorff distance to the expert's and reward by Eq. 1."""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two paths' cells (K, >=2) [row, col], in cells."""
    d = cdist(np.asarray(a)[:, :2].astype(float), np.asarray(b)[:, :2].astype(float))
    return float(max(d.min(1).max(), d.min(0).max()))


def path_reward(reward: np.ndarray, path: np.ndarray, discount: float = 1.0) -> float:
    """Eq. 1: sum over the path's states of discount^(t-1) R(s_t); ``reward`` (H, W)."""
    path = np.asarray(path)
    weights = discount ** np.arange(len(path))
    return float((weights * reward[path[:, 0], path[:, 1]]).sum())


def crosses(mask: np.ndarray, path: np.ndarray) -> bool:
    """True when any cell of the path lies in the (H, W) mask."""
    path = np.asarray(path)
    return bool(mask[path[:, 0], path[:, 1]].any())


def expert_visitation(path: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """mu_D of one demonstration: visits of each cell along the lattice path, (H, W)."""
    mu = np.zeros(shape, np.float64)
    np.add.at(mu, (path[:, 0], path[:, 1]), 1.0)
    return mu
