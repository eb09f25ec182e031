"""Deep MaxEnt IRL training: the cost network learns from the demonstrations' visitation.

One step (``train_step``): cost = f_theta(features); reward = -cost; soft value iteration
(RL ConvNet) gives the policy, visitation (Svf ConvNet) gives mu_E; the demonstrations give
mu_D; the gradient of the negative log-likelihood with respect to the cost map,
mu_D - mu_E (the paper's Eq. 4 with the sign of a loss), is back-propagated into the
network. No gradient flows through value iteration. The goal cell is left out of both
visitations: its reward is not part of any path's value (V(goal) = 0).

Here: a batch of scenes on the planning lattice (``make_batch``), the cost map and its soft
policy (``plan``), the step (``train_step``) and the validation Hausdorff distance
(``hausdorff_of``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from offroad_data.lattice import Lattice
from offroad_irl.data import SceneSet
from offroad_irl.distributed import SOLO, Ranks
from offroad_irl.errors import DivergedError, OffroadIrlError
from offroad_irl.latticepaths import sample_paths
from offroad_irl.metrics import expert_visitation, hausdorff, path_reward
from offroad_irl.model import CostNet
from offroad_irl.planning import check_reachable, expected_move_length, soft_value_iteration
from offroad_irl.trainconfig import TrainConfig
from offroad_irl.visitation import state_visitation


@dataclass
class Batch:
    """Scenes of one step on the device: features (B, C, H, W), starts, goals, mu_D."""

    ids: list[str]
    features: torch.Tensor
    start: torch.Tensor  # (B, 3) on the planning lattice
    goal: torch.Tensor  # (B, 2)
    mu_d: torch.Tensor  # (B, H, W), goal cell zero
    paths: list[np.ndarray]  # the demonstrations as stored (the dataset's lattice)
    demos: list[np.ndarray]  # the cells they cover on the planning lattice (give mu_d)


def start_states(scenes: SceneSet, lattice: Lattice) -> np.ndarray:
    """(S, 3) the scenes' start states on the planning lattice: the stored cell, and the
    planning lattice's orientation nearest the stored start heading."""
    start = scenes.start.copy()
    if lattice.n_orientations == 1:
        start[:, 2] = 0
    elif not lattice.same_as(scenes.lattice):
        heads = scenes.lattice.headings[start[:, 2]]
        start[:, 2] = [lattice.heading_orientation(-np.sin(a), np.cos(a)) for a in heads]
    return start


def planning_demos(scenes: SceneSet, lattice: Lattice) -> list[np.ndarray | None]:
    """Each scene's demonstration on the planning lattice, as the cells its moves cover.

    A stored demonstration is a path of the dataset's lattice (one-cell moves), which the
    position-only grid can drive as it is. A lattice whose moves sweep several cells (the
    turning lattice) cannot: mu_D from such a path lies outside what any of its paths
    visits, and the likelihood has no maximum (training diverges). There the demonstration
    is projected onto the planning lattice (``project_to_lattice`` of its cell centres, from
    the scene's start state, ``margin`` 24 cells), and the projection's covered cells give
    mu_D. None for a scene whose start cannot reach its goal on that lattice.
    """
    if not lattice.sweeps:
        return list(scenes.paths)
    from offroad_data.errors import OffroadDataError
    from offroad_data.projection import project_to_lattice

    h, w = scenes.features.shape[-2:]
    starts = start_states(scenes, lattice)
    out: list[np.ndarray | None] = []
    for path, start in zip(scenes.paths, starts, strict=True):
        centres = path[:, [1, 0]].astype(np.float64) + 0.5
        try:
            p = project_to_lattice(centres, (h, w), lattice, margin=24,
                                   start_orientation=int(start[2]))
        except OffroadDataError:
            out.append(None)
            continue
        out.append(lattice.expand(p))
    return out


def make_batch(scenes: SceneSet, index: list[int], lattice: Lattice,
               device: torch.device, move_reward: str = "state",
               demos: list[np.ndarray | None] | None = None) -> Batch:
    """Scenes ``index`` on the planning lattice; ``mu_d`` their demonstrations' visits, each
    weighted by the length of the move that leaves it where ``move_reward`` is "length".
    ``demos`` (aligned with ``scenes``, from ``planning_demos``) gives the demonstrations on
    the planning lattice; without it, the stored paths."""
    sub = scenes.subset(index)
    h, w = sub.features.shape[-2:]
    start = start_states(sub, lattice)
    own = list(sub.paths) if demos is None else [demos[k] for k in index]
    if any(p is None for p in own):
        bad = [sub.ids[k] for k, p in enumerate(own) if p is None]
        raise OffroadIrlError(f"scene {bad[0]}: its demonstration has no path on the "
                              f"{lattice.name} lattice")
    mu = np.stack([expert_visitation(p, (h, w), weighted=move_reward == "length")
                   for p in own]) if own else np.zeros((0, h, w))  # a rank's empty part
    mu[np.arange(len(sub)), sub.goal[:, 0], sub.goal[:, 1]] = 0.0
    features = np.asarray(sub.features)  # reads these scenes only (a SceneArray's rows)
    return Batch(sub.ids, torch.from_numpy(features).to(device),
                 torch.from_numpy(start).to(device), torch.from_numpy(sub.goal).to(device),
                 torch.from_numpy(mu).float().to(device), sub.paths, own)


def plan(net: CostNet, batch: Batch, lattice: Lattice, cfg: TrainConfig,
         stats: dict | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """cost (B, H, W) with autograd, soft values V and log-policy (no autograd); ``stats``
    gets the value iterations run (``iterations``)."""
    cost = net(batch.features)
    bad = ~torch.isfinite(cost.detach()).flatten(1).all(1)
    if bad.any():
        raise DivergedError(f"scene {batch.ids[int(bad.nonzero()[0, 0])]}: the cost network "
                            "gives NaN or inf costs")
    v, _, log_policy = soft_value_iteration(-cost.detach(), batch.goal, lattice,
                                            n_iter=cfg.n_iter, discount=cfg.discount,
                                            move_reward=cfg.move_reward,
                                            tolerance=cfg.vi_tolerance, stats=stats)
    check_reachable(v, batch.start, scene_ids=batch.ids)
    return cost, v, log_policy


def policy_visitation(log_policy: torch.Tensor, batch: Batch, lattice: Lattice,
                      cfg: TrainConfig) -> torch.Tensor:
    """E[mu] of the policy, (B, H, W): the gradient of log Z in R, so weighted by the expected
    move length where ``move_reward`` is "length" (as ``mu_d`` is)."""
    if cfg.move_reward == "state":
        return state_visitation(log_policy, batch.start, batch.goal, lattice,
                                n_steps=cfg.n_steps, scene_ids=batch.ids)
    d = state_visitation(log_policy, batch.start, batch.goal, lattice, n_steps=cfg.n_steps,
                         per_orientation=True, scene_ids=batch.ids)
    return (d * expected_move_length(log_policy, lattice)).sum(1)


# vi_iterations: the value iterations a scene's batch ran (of n_iter; train.vi_tolerance)
FIGURES = ("loss", "expert_reward", "policy_reward", "mu_mass_expert", "mu_mass_policy",
           "vi_iterations")


def train_step(net: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: Batch,
               lattice: Lattice, cfg: TrainConfig, generator: torch.Generator, *,
               ranks: Ranks = SOLO) -> dict[str, float]:
    """One MaxEnt gradient step on a batch; returns the step's figures (means over its scenes).

    In a distributed run ``batch`` is this rank's part of the step's batch (maybe empty) and
    ``net`` is under DDP, which averages the ranks' gradients: each rank scales its backward
    pass by ranks / B (B: the whole batch's scenes), so that the average is the whole
    batch's sum_k (mu_D - mu_E)_k / B, the single-process gradient. The figures are summed
    over the ranks; an error on any rank raises on every rank before the gradients meet.
    """
    net.train()
    mine: dict[str, torch.Tensor] = {}

    def local() -> dict[str, float]:
        mine["cost"], mine["mu_e"], sums = _step_figures(net, batch, lattice, cfg, generator)
        return sums

    total = ranks.sum(ranks.together(local))
    optimizer.zero_grad(set_to_none=True)
    mine["cost"].backward((batch.mu_d - mine["mu_e"]) / (total["scenes"] / ranks.size))
    optimizer.step()
    return {k: total[k] / total["scenes"] for k in FIGURES}


def _step_figures(net: torch.nn.Module, batch: Batch, lattice: Lattice, cfg: TrainConfig,
                  generator: torch.Generator
                  ) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """The cost map (with autograd), mu_E (goal cells zero) and the figures summed over the
    batch's scenes (``scenes``: how many)."""
    b = len(batch.ids)
    if b == 0:  # a rank without a scene this step still joins the gradients' all-reduce
        cost = net(batch.features)
        return cost, torch.zeros_like(cost.detach()), dict.fromkeys((*FIGURES, "scenes"), 0.0)
    ran: dict = {}
    cost, v, log_policy = plan(net, batch, lattice, cfg, ran)
    mu_e = policy_visitation(log_policy, batch, lattice, cfg)
    bi = torch.arange(b, device=mu_e.device)
    mu_e[bi, batch.goal[:, 0], batch.goal[:, 1]] = 0.0
    with torch.no_grad():
        c = cost.detach()
        v0 = v[bi, batch.start[:, 2], batch.start[:, 0], batch.start[:, 1]]
        # -log p(demonstration) = sum of its costs + log Z, with log Z = V(start)
        nll = (batch.mu_d * c).sum((1, 2)) + v0
    reward = (-c).cpu().numpy()
    sampled = sample_paths(log_policy, batch.start, batch.goal, lattice, n=cfg.samples,
                           max_steps=cfg.n_steps, generator=generator)
    expert_r = [path_reward(reward[k], batch.demos[k], cfg.discount) for k in range(b)]
    policy_r = [np.mean([path_reward(reward[k], p, cfg.discount) for p in sampled[k]])
                for k in range(b)]
    return cost, mu_e, {"loss": float(nll.double().sum()), "expert_reward": float(np.sum(expert_r)),
                        "policy_reward": float(np.sum(policy_r)),
                        "mu_mass_expert": float(batch.mu_d.double().sum()),
                        "mu_mass_policy": float(mu_e.double().sum()),
                        "vi_iterations": float(ran["iterations"] * b), "scenes": float(b)}


@torch.no_grad()
def hausdorff_of(net: CostNet, scenes: SceneSet, lattice: Lattice, cfg: TrainConfig,
                 device: torch.device, generator: torch.Generator) -> dict[str, Any]:
    """Per scene: mean Hausdorff distance (cells) between the expert and sampled paths, and
    the share of samples that reach the goal."""
    net.eval()
    out: dict[str, Any] = {"scene": [], "hd_cells": [], "reached": []}
    for k0 in range(0, len(scenes), cfg.batch_size):
        batch = make_batch(scenes, list(range(k0, min(k0 + cfg.batch_size, len(scenes)))),
                           lattice, device)
        _, _, log_policy = plan(net, batch, lattice, cfg)
        sampled = sample_paths(log_policy, batch.start, batch.goal, lattice, n=cfg.samples,
                               max_steps=cfg.n_steps, generator=generator)
        for k, sid in enumerate(batch.ids):
            g = tuple(batch.goal[k].tolist())
            out["scene"].append(sid)
            out["hd_cells"].append(float(np.mean([hausdorff(batch.paths[k], p)
                                                  for p in sampled[k]])))
            out["reached"].append(float(np.mean([tuple(p[-1, :2]) == g for p in sampled[k]])))
    return out
