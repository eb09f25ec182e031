"""Demonstrations on the lattice: the lattice path nearest to a continuous trajectory.

The projection is a shortest path over lattice states (row, col, orientation) from the start
state (the cell and nearest orientation where the trajectory enters the grid) to the goal
cell (where it leaves, any orientation). Each step costs its length in cells plus
``weight`` times the squared distance (in cells) of the cell it enters from the trajectory,
and backward steps cost ``backward_penalty`` more, so the path follows the trajectory as
closely as the lattice allows and is always kinematically feasible. Solved exactly as a
shortest path (Dijkstra, scipy.sparse.csgraph) over the state graph of the trajectory's
bounding box plus a margin.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice


def decimate(line: np.ndarray, step: float = 0.25) -> np.ndarray:
    """The polyline's vertices at least ``step`` apart (first and last kept)."""
    line = np.asarray(line, dtype=np.float64)
    if len(line) <= 2:
        return line
    keep = [0]
    for k in range(1, len(line) - 1):
        if np.hypot(*(line[k] - line[keep[-1]])) >= step:
            keep.append(k)
    keep.append(len(line) - 1)
    return line[keep]


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Euclidean distance from each of (P, 2) points to the polyline (K, 2)."""
    if len(line) == 1:
        return np.linalg.norm(points - line[0], axis=1)
    a, b = line[:-1], line[1:]
    ab = b - a
    den = np.maximum((ab * ab).sum(1), 1e-12)
    out = np.full(len(points), np.inf)
    for k0 in range(0, len(points), 4096):
        p = points[k0:k0 + 4096]
        t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(-1) / den[None], 0.0, 1.0)
        proj = a[None] + t[..., None] * ab[None]
        out[k0:k0 + 4096] = np.sqrt(((p[:, None, :] - proj) ** 2).sum(-1)).min(1)
    return out


def project_to_lattice(trajectory: np.ndarray, shape: tuple[int, int], lattice: Lattice, *,
                       weight: float = 4.0, backward_penalty: float = 20.0,
                       margin: int = 6) -> np.ndarray:
    """Lattice path (L, 3) of [row, col, orientation] nearest to the trajectory.

    ``trajectory`` is (K, 2) continuous grid coordinates (col, row), cell [r, c] covering
    col in [c, c+1), row in [r, r+1); its first and last points must lie inside the grid.
    """
    traj = np.asarray(trajectory, dtype=np.float64)
    h, w = shape
    if len(traj) < 2:
        raise OffroadDataError("a trajectory needs at least 2 points to be projected")
    start_cell = np.floor(traj[0, ::-1]).astype(int)
    goal_cell = np.floor(traj[-1, ::-1]).astype(int)
    for name, cell in (("start", start_cell), ("goal", goal_cell)):
        if not (0 <= cell[0] < h and 0 <= cell[1] < w):
            raise OffroadDataError(f"the trajectory's {name} {cell.tolist()} is outside the "
                                   f"{h} x {w} grid")
    # Work on the trajectory's bounding box plus a margin (the path never strays far).
    r0 = max(0, int(np.floor(traj[:, 1].min())) - margin)
    r1 = min(h, int(np.ceil(traj[:, 1].max())) + margin + 1)
    c0 = max(0, int(np.floor(traj[:, 0].min())) - margin)
    c1 = min(w, int(np.ceil(traj[:, 0].max())) + margin + 1)
    hh, ww = r1 - r0, c1 - c0
    rr, cc = np.meshgrid(np.arange(r0, r1) + 0.5, np.arange(c0, c1) + 0.5, indexing="ij")
    # Vertices half a cell apart describe a driven (smooth) line well within a cell.
    d = distance_to_polyline(np.stack([cc.ravel(), rr.ravel()], 1), decimate(traj, 0.5))
    d = d.reshape(hh, ww)
    cell_cost = weight * d * d
    m, n = lattice.n_orientations, lattice.n_actions
    step_len = np.hypot(lattice.offsets[..., 0], lattice.offsets[..., 1])
    step_cost = step_len + np.where(lattice.backward[None, :], backward_penalty, 0.0)
    # The state graph of the box: node (j, r, c) -> j * hh * ww + r * ww + c; one extra node,
    # the sink, reached at no cost from the goal cell in any orientation.
    rows, cols = np.meshgrid(np.arange(hh), np.arange(ww), indexing="ij")
    src, dst, wgt = [], [], []
    for j in range(m):
        for i in range(n):
            dr, dc = lattice.offsets[j, i]
            g = lattice.next_orientation[j, i]
            nr, nc = rows + dr, cols + dc
            ok = (nr >= 0) & (nr < hh) & (nc >= 0) & (nc < ww)
            src.append(j * hh * ww + rows[ok] * ww + cols[ok])
            dst.append(g * hh * ww + nr[ok] * ww + nc[ok])
            wgt.append(cell_cost[nr[ok], nc[ok]] + step_cost[j, i])
    sink = m * hh * ww
    gr, gc = goal_cell[0] - r0, goal_cell[1] - c0
    goal_nodes = np.arange(m) * hh * ww + gr * ww + gc
    src.append(goal_nodes)
    dst.append(np.full(m, sink))
    wgt.append(np.full(m, 1e-9))  # csgraph treats 0 as no edge
    src_a, dst_a, wgt_a = np.concatenate(src), np.concatenate(dst), np.concatenate(wgt)
    moves = {(j, int(lattice.next_orientation[j, i]), *map(int, lattice.offsets[j, i]))
             for j in range(m) for i in range(n)}
    if len(moves) < m * n:
        # Two actions join the same pair of states: keep the cheaper (a sparse matrix sums).
        order = np.lexsort((wgt_a, dst_a, src_a))
        src_a, dst_a, wgt_a = src_a[order], dst_a[order], wgt_a[order]
        first = np.ones(len(src_a), bool)
        first[1:] = (src_a[1:] != src_a[:-1]) | (dst_a[1:] != dst_a[:-1])
        src_a, dst_a, wgt_a = src_a[first], dst_a[first], wgt_a[first]
    graph = csr_matrix((wgt_a, (src_a, dst_a)), shape=(sink + 1, sink + 1))
    drow, dcol = (traj[min(len(traj) - 1, 3), 1] - traj[0, 1],
                  traj[min(len(traj) - 1, 3), 0] - traj[0, 0])
    j0 = lattice.heading_orientation(drow, dcol)
    start_node = j0 * hh * ww + (start_cell[0] - r0) * ww + (start_cell[1] - c0)
    dist, pred = dijkstra(graph, indices=start_node, return_predecessors=True)
    if not np.isfinite(dist[sink]):
        raise OffroadDataError("no lattice path joins the trajectory's start and goal")
    nodes = []
    node = int(pred[sink])
    while node != start_node:
        nodes.append(node)
        node = int(pred[node])
    nodes.append(start_node)
    nodes = np.array(nodes[::-1])
    j, rem = np.divmod(nodes, hh * ww)
    r, c = np.divmod(rem, ww)
    path = np.stack([r + r0, c + c0, j], axis=1).astype(np.int64)
    # Reaching the goal cell ends the path (the sink is entered from its first visit).
    hit = np.flatnonzero((path[:, 0] == goal_cell[0]) & (path[:, 1] == goal_cell[1]))
    return path[: hit[0] + 1]
