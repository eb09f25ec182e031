"""The lattice's state graph on a grid, and shortest paths over it (scipy's Dijkstra).

States are numbered (orientation * H + row) * W + col. Used by the synthesized
demonstrations (``synth``) and by the IRL side's planned and most likely paths.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from offroad_data.lattice import Lattice

_MOVES: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def moves(lattice: Lattice, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every move that stays on the grid: (action j * N + i, source state, next state),
    in the order (j, i, row, col). Cached per lattice and grid size."""
    key = (lattice.offsets.tobytes(), lattice.next_orientation.tobytes(), h, w)
    if key not in _MOVES:
        m, n = lattice.next_orientation.shape
        rr, cc = np.mgrid[0:h, 0:w]
        act, src, dst = [], [], []
        for j in range(m):
            for i in range(n):
                dr, dc = (int(x) for x in lattice.offsets[j, i])
                g = int(lattice.next_orientation[j, i])
                r2, c2 = rr + dr, cc + dc
                ok = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
                act.append(np.full(int(ok.sum()), j * n + i))
                src.append((j * h + rr[ok]) * w + cc[ok])
                dst.append((g * h + r2[ok]) * w + c2[ok])
        _MOVES[key] = (np.concatenate(act), np.concatenate(src), np.concatenate(dst))
    return _MOVES[key]


def shortest_path(n_states: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray,
                  start: int, goals: np.ndarray) -> tuple[list[int], float] | None:
    """The states from ``start`` to the nearest of ``goals`` and the path's cost, or None.

    Edges (src, dst, weight >= 0); the goals absorb (no edge leaves one).
    """
    sink = n_states
    keep = ~np.isin(src, goals)
    graph = csr_matrix((np.concatenate([weight[keep], np.full(len(goals), 1e-9)]),
                        (np.concatenate([src[keep], goals]),
                         np.concatenate([dst[keep], np.full(len(goals), sink)]))),
                       shape=(n_states + 1, n_states + 1))
    dist, pred = dijkstra(graph, indices=start, return_predecessors=True)
    if not np.isfinite(dist[sink]):
        return None
    node, out = int(pred[sink]), []
    while node >= 0:
        out.append(node)
        if node == start:
            break
        node = int(pred[node])
    return out[::-1], float(dist[sink])


def decode(states: list[int] | np.ndarray, h: int, w: int) -> np.ndarray:
    """(L, 3) [row, col, orientation] of state numbers (any stage: taken modulo M * H * W
    by the caller)."""
    s = np.asarray(states, np.int64)
    return np.column_stack([s // w % h, s % w, s // (h * w)])
