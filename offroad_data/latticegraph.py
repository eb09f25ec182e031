"""The lattice's state graph on a grid, and shortest paths over it (scipy's Dijkstra).

States are numbered (orientation * H + row) * W + col. One graph serves every search of the
toolkit: the projection of a trajectory onto the lattice (``offroad_data.projection``), the
synthesized demonstrations (``demos.synth``) and the IRL side's planned paths
(``offroad_irl.latticepaths``). A lattice may have two actions that join the same pair of states
(``Lattice`` accepts any table); the search keeps the cheaper of such parallel edges, since
a sparse matrix built from them would add their costs.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from offroad_data.lattice import Lattice

_MOVES: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def state_moves(lattice: Lattice, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every move that stays on an h x w grid (its end and every cell it sweeps): (action
    j * N + i, source state, next state), in the order (j, i, row, col)."""
    m, n = lattice.next_orientation.shape
    rr, cc = np.mgrid[0:h, 0:w]
    act, src, dst = [], [], []
    for j in range(m):
        for i in range(n):
            dr, dc = (int(x) for x in lattice.offsets[j, i])
            g = int(lattice.next_orientation[j, i])
            r2, c2 = rr + dr, cc + dc
            ok = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
            for sr, sc in lattice.swept[j][i]:
                ok &= (rr + sr >= 0) & (rr + sr < h) & (cc + sc >= 0) & (cc + sc < w)
            act.append(np.full(int(ok.sum()), j * n + i))
            src.append((j * h + rr[ok]) * w + cc[ok])
            dst.append((g * h + r2[ok]) * w + c2[ok])
    return np.concatenate(act), np.concatenate(src), np.concatenate(dst)


def grid_key(lattice: Lattice, h: int, w: int) -> tuple:
    """What a lattice's moves on an h x w grid depend on: the key of the caches below."""
    return (lattice.offsets.tobytes(), lattice.next_orientation.tobytes(), lattice.swept, h, w)


def moves(lattice: Lattice, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``state_moves``, cached per lattice and grid size (for the scene grid searched again
    and again; a one-off box is better built with ``state_moves``)."""
    key = grid_key(lattice, h, w)
    if key not in _MOVES:
        _MOVES[key] = state_moves(lattice, h, w)
    return _MOVES[key]


def has_parallel_moves(lattice: Lattice) -> bool:
    """Whether two actions of one orientation join the same pair of states."""
    m, n = lattice.next_orientation.shape
    unique = {(j, int(lattice.next_orientation[j, i]), *map(int, lattice.offsets[j, i]))
              for j in range(m) for i in range(n)}
    return len(unique) < m * n


def shortest_path(n_states: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray,
                  start: int, goals: np.ndarray, *, parallel: bool = True
                  ) -> tuple[list[int], float] | None:
    """The states from ``start`` to the nearest of ``goals`` and the path's cost, or None.

    Edges (src, dst, weight >= 0); the goals absorb (no edge leaves one). Of parallel edges
    (the same src and dst) the cheapest counts; ``parallel=False`` promises there are none
    (``has_parallel_moves`` of the lattice is False) and skips that pass.
    """
    sink = n_states
    keep = ~np.isin(src, goals)
    src, dst, weight = src[keep], dst[keep], weight[keep]
    if parallel and len(src):
        order = np.lexsort((weight, dst, src))
        src, dst, weight = src[order], dst[order], weight[order]
        first = np.ones(len(src), bool)
        first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
        src, dst, weight = src[first], dst[first], weight[first]
    # csgraph reads an explicit 0 as no edge: the goals reach the sink at 1e-9
    graph = csr_matrix((np.concatenate([weight, np.full(len(goals), 1e-9)]),
                        (np.concatenate([src, goals]),
                         np.concatenate([dst, np.full(len(goals), sink)]))),
                       shape=(n_states + 1, n_states + 1))
    return _search(graph, start, sink)


def _search(graph: csr_matrix, start: int, sink: int) -> tuple[list[int], float] | None:
    """Dijkstra from ``start``: the states to ``sink`` (which only goals reach, so the last
    state before it is the nearest goal) and the cost, or None where it is not reached."""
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


class SceneGraph:
    """The moves of ``moves(lattice, h, w)`` laid out once as a sparse matrix sorted by
    (source, next state), for searches that differ only in their move costs and goals (the
    planned path of every scene). ``search`` gives what ``shortest_path`` gives over the same
    moves, from the same matrix (the same rows, in the same order), so the same path: it only
    skips sorting the moves again on each search. For lattices without parallel moves
    (``has_parallel_moves`` False); ``graph`` caches one per lattice and grid size.
    """

    def __init__(self, lattice: Lattice, h: int, w: int) -> None:
        if has_parallel_moves(lattice):
            raise ValueError(f"the {lattice.name} lattice has parallel moves: use shortest_path")
        _, src, dst = moves(lattice, h, w)
        self.n_states = lattice.n_orientations * h * w
        self.order = np.lexsort((dst, src))
        self.src = src[self.order]
        self.dst = dst[self.order].astype(np.int32)
        # where each state's moves begin in that order
        self.row_start = np.searchsorted(self.src, np.arange(self.n_states + 1))

    def search(self, weight: np.ndarray, start: int, goals: np.ndarray
               ) -> tuple[list[int], float] | None:
        """``shortest_path`` over the moves with costs ``weight`` (in the order of ``moves``;
        > 0, +inf where there is no move) from ``start`` to the nearest of ``goals``."""
        sink = self.n_states
        goals = np.unique(np.asarray(goals, np.int64))
        w_sorted = weight[self.order]
        keep = np.isfinite(w_sorted)
        for g in goals:  # the goals absorb
            keep[self.row_start[g]:self.row_start[g + 1]] = False
        src = self.src[keep]
        counts = np.bincount(src, minlength=sink + 1)
        at = np.searchsorted(src, goals)  # each goal's row is empty: its edge to the sink
        counts[goals] += 1
        indptr = np.concatenate([[0], np.cumsum(counts)])
        data = np.insert(w_sorted[keep], at, 1e-9)
        indices = np.insert(self.dst[keep], at, sink).astype(np.int32)
        graph = csr_matrix((data, indices, indptr), shape=(sink + 1, sink + 1))
        return _search(graph, start, sink)


_GRAPHS: dict[tuple, SceneGraph] = {}


def graph(lattice: Lattice, h: int, w: int) -> SceneGraph:
    """``SceneGraph`` of the lattice on an h x w grid, cached."""
    key = grid_key(lattice, h, w)
    if key not in _GRAPHS:
        _GRAPHS[key] = SceneGraph(lattice, h, w)
    return _GRAPHS[key]


def decode(states: list[int] | np.ndarray, h: int, w: int) -> np.ndarray:
    """(L, 3) [row, col, orientation] of state numbers (any stage: taken modulo M * H * W
    by the caller)."""
    s = np.asarray(states, np.int64)
    return np.column_stack([s // w % h, s % w, s // (h * w)])


_MOVE_CELLS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def move_cells(lattice: Lattice, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per move of ``moves(lattice, h, w)``: the cell it leaves, the cell it enters and its
    length in cells (1 straight, 1.41 diagonal); cached per lattice and grid size."""
    key = grid_key(lattice, h, w)
    if key not in _MOVE_CELLS:
        act, src, dst = moves(lattice, h, w)
        n = lattice.n_actions
        off = np.asarray(lattice.offsets, float)
        length = np.hypot(off[..., 0], off[..., 1])
        _MOVE_CELLS[key] = (src % (h * w), dst % (h * w), length[act // n, act % n])
    return _MOVE_CELLS[key]


def cheapest_paths(cost: np.ndarray, start: np.ndarray, goal: np.ndarray, lattice: Lattice,
                   *, by_length: bool = True) -> list[np.ndarray | None]:
    """Per scene the cheapest lattice path from ``start`` (B, 3: row, col, orientation) to
    the cell ``goal`` (B, 2) on the per-cell ``cost`` (B, H, W; > 0, +inf: never entered),
    (L, 3) [row, col, orientation] of the moves' end states (``Lattice.expand`` adds the
    swept cells); None where the goal cannot be reached, and the start alone where it is
    the goal.

    A move costs the cost of the cell it leaves, times its length in cells with
    ``by_length``, plus that of each cell it sweeps. This is the plan of the IRL side
    (``offroad_irl.latticepaths.best_path``, on the cost -R) and of synthesized demonstrations
    planned with ``[synth] planner = "irl"``: one function, so that a demonstration planned
    on a cost is the path the IRL side plans on that cost."""
    cost = np.asarray(cost, np.float64)
    b, h, w = cost.shape
    m = lattice.n_orientations
    act, src, dst = moves(lattice, h, w)
    src_cell, dst_cell, length = move_cells(lattice, h, w)
    cells = cost.reshape(b, -1)
    step = cells[:, src_cell]
    if by_length:
        step = step * length
    step[~np.isfinite(cells)[:, dst_cell]] = np.inf
    if lattice.sweeps:
        n = lattice.n_actions
        for a in np.unique(act):
            sel = act == a
            for dr, dc in lattice.swept[a // n][a % n]:
                step[:, sel] += cells[:, src_cell[sel] + dr * w + dc]
    step = np.where(np.isfinite(step), step, np.inf)
    parallel = has_parallel_moves(lattice)
    scene_graph = None if parallel else graph(lattice, h, w)
    start = np.asarray(start, np.int64).reshape(b, 3)
    goal = np.asarray(goal, np.int64).reshape(b, 2)
    paths: list[np.ndarray | None] = []
    for k in range(b):
        if tuple(start[k, :2]) == tuple(goal[k]):
            paths.append(start[k:k + 1].copy())
            continue
        goals = (np.arange(m) * h + goal[k, 0]) * w + goal[k, 1]
        s0 = int((start[k, 2] * h + start[k, 0]) * w + start[k, 1])
        weight = np.maximum(step[k], 0.0) + 1e-12
        if scene_graph is not None:
            got = scene_graph.search(weight, s0, goals)
        else:
            ok = np.isfinite(weight)
            got = shortest_path(m * h * w, src[ok], dst[ok], weight[ok], s0, goals,
                                parallel=parallel)
        paths.append(None if got is None else decode(got[0], h, w))
    return paths
