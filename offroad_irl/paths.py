"""Paths on the lattice: sampling from a policy, and the path of highest reward.

``sample_paths`` draws paths from the policy of the soft value iteration
(``offroad_irl.planning``); ``best_path`` is a graph search (Dijkstra over the lattice's
states, ``offroad_data.latticegraph``) on the reward itself. A path is an (L, 3) int64
array of [row, col, orientation] states that begins at the scene's start state; on a
lattice whose moves sweep cells (``Lattice.turning``) the swept cells are in it too, in
order, with the orientation of their move's start (``Lattice.expand``), so that every cell a
path covers counts for its distance to the expert's, its crossings and its reward.
"""

from __future__ import annotations

import numpy as np
import torch

from offroad_data.lattice import Lattice
from offroad_data.latticegraph import (
    decode,
    graph,
    grid_key,
    has_parallel_moves,
    moves,
    shortest_path,
)
from offroad_irl.errors import PlanningError
from offroad_irl.planning import move_lengths


def sample_paths(log_policy: torch.Tensor, start: torch.Tensor, goal: torch.Tensor,
                 lattice: Lattice, *, n: int, max_steps: int,
                 generator: torch.Generator | None = None) -> list[list[np.ndarray]]:
    """``n`` lattice paths per scene drawn from the policy, each (L, 3) [row, col, orientation].

    A path ends on reaching the goal cell, after ``max_steps`` actions, or in a state with no
    allowed action. Sampling runs on the CPU with ``generator`` (a CPU generator), so the
    same seed gives the same paths on every device; the policy stays where it is, and only
    the action probabilities of the paths' states come to the CPU at each step (in float64).
    """
    log_pol = log_policy.detach()
    dev = log_pol.device
    b, m, na, h, w = log_pol.shape
    start = torch.as_tensor(start, dtype=torch.long).cpu()
    goal = torch.as_tensor(goal, dtype=torch.long).cpu()
    off = torch.as_tensor(lattice.offsets)
    nxt = torch.as_tensor(lattice.next_orientation)
    state = start[:, None, :].expand(b, n, 3).clone()  # indexed as [b, path, (row, col, o)]
    bi_dev = torch.arange(b, device=dev)[:, None].expand(b, n)
    alive = ~((state[..., 0] == goal[:, None, 0]) & (state[..., 1] == goal[:, None, 1]))
    steps = [state.clone()]
    lengths = torch.ones(b, n, dtype=torch.long)
    for _ in range(max_steps):
        if not alive.any():
            break
        at = state.to(dev)
        probs = torch.exp(log_pol[bi_dev, at[..., 2], :, at[..., 0], at[..., 1]]
                          .to("cpu", torch.float64))  # (b, n, N)
        cdf = probs.cumsum(-1)
        total = cdf[..., -1]
        alive &= total > 0.5  # a state with no allowed action: the path ends there
        u = torch.rand(b, n, generator=generator, dtype=torch.float64) * total
        a = torch.searchsorted(cdf, u.unsqueeze(-1)).squeeze(-1).clamp(max=na - 1)
        o = state[..., 2]
        new = torch.stack([state[..., 0] + off[o, a, 0], state[..., 1] + off[o, a, 1],
                           nxt[o, a]], -1)
        state = torch.where(alive.unsqueeze(-1), new, state)
        lengths += alive.long()
        steps.append(state.clone())
        alive &= ~((state[..., 0] == goal[:, None, 0]) & (state[..., 1] == goal[:, None, 1]))
    seq = torch.stack(steps, 2).numpy()  # (b, n, L, 3)
    return [[lattice.expand(seq[k, j, :int(lengths[k, j])].astype(np.int64)) for j in range(n)]
            for k in range(b)]


def best_path(reward: torch.Tensor, start: torch.Tensor, goal: torch.Tensor,
              lattice: Lattice, move_reward: str = "state") -> list[np.ndarray]:
    """The lattice path of highest reward from start to goal, per scene: the plan a planner
    makes with the learned cost, and the mode of the MaxEnt distribution over paths
    (P(path) proportional to exp R(path)). A shortest path (Dijkstra over lattice states,
    scipy) where each step costs -R of the cell it leaves; ``reward`` (B, H, W) must be
    negative where finite (-inf: impassable). A start that cannot reach its goal gets the
    start state alone. With ``move_reward = "length"`` a step costs -R times its length in
    cells (as in ``soft_value_iteration``).

    Planning on the reward rather than on the product of the policy's action probabilities
    avoids that product's pull towards the grid's edges, where fewer actions are allowed and
    so each one is likelier; with K and T shorter than needed to converge on a 100 x 100
    grid that pull is strong, so evaluation and figures use this path.
    """
    rew = reward.detach().to("cpu", torch.float64).numpy()
    b, h, w = rew.shape
    if np.nanmax(np.where(np.isfinite(rew), rew, -1.0)) >= 0:
        raise PlanningError("best_path needs a negative reward (a positive cost) in every cell")
    act, src, dst = moves(lattice, h, w)
    src_cell, dst_cell, length = _move_cells(lattice, h, w)
    cells = rew.reshape(b, -1)
    # a step costs -R of the cell it leaves (and of the cells it sweeps); no step enters
    # an impassable cell
    cost = np.negative(cells[:, src_cell])
    if move_reward == "length":
        cost *= length
    cost[~np.isfinite(cells)[:, dst_cell]] = np.inf
    if lattice.sweeps:
        n = lattice.n_actions
        cell = src % (h * w)
        for a in np.unique(act):
            sel = act == a
            for dr, dc in lattice.swept[a // n][a % n]:
                cost[:, sel] -= cells[:, cell[sel] + dr * w + dc]
        cost = np.where(np.isfinite(cost), cost, np.inf)
    parallel = has_parallel_moves(lattice)
    plans = _plans(cost, src, dst, start, goal, lattice.n_orientations, h, w, parallel=parallel,
                   scene_graph=None if parallel else graph(lattice, h, w))
    return [lattice.expand(p) for p in plans]


_MOVE_CELLS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _move_cells(lattice: Lattice, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per move of ``moves(lattice, h, w)``: the cell it leaves, the cell it enters and its
    length in cells; cached per lattice and grid size."""
    key = grid_key(lattice, h, w)
    if key not in _MOVE_CELLS:
        act, src, dst = moves(lattice, h, w)
        n = lattice.n_actions
        _MOVE_CELLS[key] = (src % (h * w), dst % (h * w), move_lengths(lattice)[act // n, act % n])
    return _MOVE_CELLS[key]


def _plans(cost: np.ndarray, src: np.ndarray, dst: np.ndarray, start, goal, m: int, h: int,
           w: int, *, parallel: bool = True, scene_graph=None) -> list[np.ndarray]:
    """Per scene the cheapest lattice path with step costs ``cost[b]`` (+inf: no move), over
    ``scene_graph`` (the moves' matrix built once, ``latticegraph.graph``) where given."""
    start = torch.as_tensor(start, dtype=torch.long).cpu().numpy()
    goal = torch.as_tensor(goal, dtype=torch.long).cpu().numpy()
    paths = []
    for k in range(len(cost)):
        goals = (np.arange(m) * h + goal[k, 0]) * w + goal[k, 1]
        s0 = int((start[k, 2] * h + start[k, 0]) * w + start[k, 1])
        if tuple(start[k, :2]) == tuple(goal[k]):
            got = None
        elif scene_graph is not None:
            got = scene_graph.search(np.maximum(cost[k], 0.0) + 1e-12, s0, goals)
        else:
            ok = np.isfinite(cost[k])
            got = shortest_path(m * h * w, src[ok], dst[ok], np.maximum(cost[k][ok], 0.0) + 1e-12,
                                s0, goals, parallel=parallel)
        if got is None:  # at the goal already, or it cannot reach it
            paths.append(start[k:k + 1].astype(np.int64))
            continue
        paths.append(decode(got[0], h, w))
    return paths
