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
from offroad_data.latticegraph import cheapest_paths
from offroad_irl.errors import PlanningError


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
    if np.nanmax(np.where(np.isfinite(rew), rew, -1.0)) >= 0:
        raise PlanningError("best_path needs a negative reward (a positive cost) in every cell")
    start = torch.as_tensor(start, dtype=torch.long).cpu().numpy()
    plans = cheapest_paths(np.negative(rew), start, torch.as_tensor(goal).cpu().numpy(),
                           lattice, by_length=move_reward == "length")
    # a start that cannot reach its goal: the start state alone
    plans = [start[k:k + 1].astype(np.int64) if p is None else p for k, p in enumerate(plans)]
    return [lattice.expand(p) for p in plans]

