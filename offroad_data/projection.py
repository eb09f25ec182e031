"""Demonstrations on the lattice: the lattice path nearest to a continuous trajectory.

The projection is a shortest path over lattice states (row, col, orientation) from the start
state (the cell and nearest orientation where the trajectory enters the grid) to the goal
cell (where it leaves, any orientation). Each step costs its length in cells plus
``weight`` times the squared distance (in cells) from the trajectory of the cell it enters
(and of each cell it sweeps, on a lattice whose moves sweep cells), and backward steps cost
``backward_penalty`` more, so the path follows the trajectory as closely as the lattice
allows and is always kinematically feasible. Solved exactly as a shortest path over the
lattice's state graph (``offroad_data.latticegraph``) of the trajectory's bounding box plus
a margin.
"""

from __future__ import annotations

import numpy as np

from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice
from offroad_data.latticegraph import decode, has_parallel_moves, shortest_path, state_moves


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
    points = np.asarray(points, dtype=np.float64)
    line = np.asarray(line, dtype=np.float64)
    if len(line) == 1:
        return np.linalg.norm(points - line[0], axis=1)
    ax, ay = line[:-1, 0], line[:-1, 1]
    abx, aby = line[1:, 0] - ax, line[1:, 1] - ay
    inv_den = 1.0 / np.maximum(abx * abx + aby * aby, 1e-12)
    out = np.full(len(points), np.inf)
    # x and y apart, over (points, segments) planes: no (P, K, 2) temporaries to sum over
    for k0 in range(0, len(points), 2048):
        dx = points[k0:k0 + 2048, 0:1] - ax
        dy = points[k0:k0 + 2048, 1:2] - ay
        t = np.clip((dx * abx + dy * aby) * inv_den, 0.0, 1.0)
        dx -= t * abx
        dy -= t * aby
        out[k0:k0 + 2048] = np.sqrt((dx * dx + dy * dy).min(1))
    return out


def project_to_lattice(trajectory: np.ndarray, shape: tuple[int, int], lattice: Lattice, *,
                       weight: float = 4.0, backward_penalty: float = 20.0,
                       margin: int = 6, start_orientation: int | None = None) -> np.ndarray:
    """Lattice path (L, 3) of [row, col, orientation] nearest to the trajectory.

    ``trajectory`` is (K, 2) continuous grid coordinates (col, row), cell [r, c] covering
    col in [c, c+1), row in [r, r+1); its first and last points must lie inside the grid.
    The path starts in the orientation nearest the trajectory's first heading, or in
    ``start_orientation`` where given. On a lattice whose moves sweep cells (the turning
    lattice) a move also pays the distance term of every cell it sweeps, so a long move
    follows the trajectory along its whole length, not only at its end.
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
    step_len = np.hypot(lattice.offsets[..., 0], lattice.offsets[..., 1])
    step_cost = step_len + np.where(lattice.backward[None, :], backward_penalty, 0.0)
    # The lattice's state graph of the box: a step costs its length, the backward penalty and
    # the squared distance of the cell it enters.
    act, src, dst = state_moves(lattice, hh, ww)
    n = lattice.n_actions
    wgt = cell_cost.ravel()[dst % (hh * ww)] + step_cost[act // n, act % n]
    if lattice.sweeps:
        cell = src % (hh * ww)
        r, c = cell // ww, cell % ww
        for a in np.unique(act):
            pick = act == a
            for dr, dc in lattice.swept[a // n][a % n]:
                wgt[pick] += cell_cost[r[pick] + dr, c[pick] + dc]
    drow, dcol = (traj[min(len(traj) - 1, 3), 1] - traj[0, 1],
                  traj[min(len(traj) - 1, 3), 0] - traj[0, 0])
    j0 = (lattice.heading_orientation(drow, dcol) if start_orientation is None
          else int(start_orientation))
    if not 0 <= j0 < lattice.n_orientations:
        raise OffroadDataError(f"start orientation {j0} is not one of the {lattice.name} "
                               f"lattice's {lattice.n_orientations}")
    start_node = (j0 * hh + start_cell[0] - r0) * ww + (start_cell[1] - c0)
    goals = (np.arange(lattice.n_orientations) * hh + goal_cell[0] - r0) * ww + goal_cell[1] - c0
    got = shortest_path(lattice.n_orientations * hh * ww, src, dst, wgt, start_node, goals,
                        parallel=has_parallel_moves(lattice))
    if got is None:
        raise OffroadDataError("no lattice path joins the trajectory's start and goal")
    path = decode(got[0], hh, ww)
    # the goal absorbs: the path ends where it first reaches the goal cell
    return path + np.array([r0, c0, 0])

