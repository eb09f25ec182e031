"""Evaluation of a trained cost function on a dataset, and what one scene's figure shows
(drawn by ``offroad_irl.figures``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from offroad_data.dataset.labels import COST_LABEL
from offroad_data.dataset.separability import auc
from offroad_irl.checkpoints import check_compatible, load_checkpoint, net_from_checkpoint
from offroad_irl.data import SceneSet, load_scenes
from offroad_irl.errors import OffroadIrlError
from offroad_irl.latticepaths import best_path, sample_paths
from offroad_irl.maxentstep import make_batch, plan
from offroad_irl.metrics import crosses, hausdorff, path_reward, spearman, turns_per_metre
from offroad_irl.trainconfig import TrainConfig, resolve_device
from offroad_irl.visitation import state_visitation

NEGATIVE_MASKS = ("negative_obstacle", "negative_obstacle_truth")


def _load(run: str | Path, data: list[str | Path], device: str):
    state = load_checkpoint(run)
    cfg = TrainConfig.from_dict(state["config"])
    scenes = load_scenes(data).with_label_channels(cfg.label_channels)
    check_compatible(state, scenes, ", ".join(map(str, data)))
    dev = resolve_device(device)
    from offroad_data.lattice import Lattice

    return (state, scenes, cfg, Lattice.from_dict(state["lattice"]),
            net_from_checkpoint(state, dev), dev)


@torch.no_grad()
def evaluate(run: str | Path, data: list[str | Path], *, split: str = "test",
             device: str = "auto", samples: int | None = None, seed: int = 0) -> dict[str, Any]:
    """Per scene and on average: Hausdorff distance expert vs sampled paths (cells, metres),
    share of samples reaching the goal, rewards by Eq. 1, whether the planned path (the
    path of highest reward, ``best_path``) crosses a negative obstacle (where the data has
    such a mask) and its Hausdorff distance to the expert's, and how often the sampled and the
    expert's paths change direction per metre."""
    state, scenes, cfg, lattice, net, dev = _load(run, data, device)
    scenes = scenes.select_split(split)
    n = samples or cfg.samples
    gen = torch.Generator().manual_seed(seed)
    names = [name for name in NEGATIVE_MASKS if name in scenes.label_names]
    rows = []
    for k0 in range(0, len(scenes), cfg.batch_size):
        idx = list(range(k0, min(k0 + cfg.batch_size, len(scenes))))
        batch = make_batch(scenes, idx, lattice, dev)
        masks = {name: scenes.subset(idx).label(name) for name in names}  # (B, H, W) each
        cost, _, log_policy = plan(net, batch, lattice, cfg)
        reward = (-cost).cpu().numpy()
        sampled = sample_paths(log_policy, batch.start, batch.goal, lattice, n=n,
                               max_steps=cfg.n_steps, generator=gen)
        best = best_path(-cost, batch.start, batch.goal, lattice, cfg.move_reward)
        for j, k in enumerate(idx):
            goal = tuple(scenes.goal[k])
            hd = [hausdorff(scenes.paths[k], p) for p in sampled[j]]
            row = {"scene": scenes.ids[k], "behavior": scenes.behavior[k],
                   "tags": scenes.tags[k],
                   "hd_cells": float(np.mean(hd)),
                   "hd_m": float(np.mean(hd)) * scenes.resolution,
                   "reached": float(np.mean([tuple(p[-1, :2]) == goal for p in sampled[j]])),
                   "expert_reward": path_reward(reward[j], scenes.paths[k], cfg.discount),
                   "policy_reward": float(np.mean([path_reward(reward[j], p, cfg.discount)
                                                   for p in sampled[j]])),
                   "planned_hd_cells": hausdorff(scenes.paths[k], best[j]),
                   "sampled_turns_per_m": float(np.mean([turns_per_metre(p, scenes.resolution)
                                                         for p in sampled[j]])),
                   "expert_turns_per_m": turns_per_metre(scenes.paths[k], scenes.resolution)}
            for name, mask in masks.items():
                if mask[j].any():
                    row[f"crosses_{name}"] = crosses(mask[j], best[j])
                    row[f"expert_crosses_{name}"] = crosses(mask[j], scenes.paths[k])
            rows.append(row)
    summary: dict[str, Any] = {"scenes": len(rows), "split": split, "samples": n,
                               "model": cfg.model, "step": int(state["step"])}
    for key in ("hd_cells", "hd_m", "reached", "expert_reward", "policy_reward",
                "planned_hd_cells", "sampled_turns_per_m", "expert_turns_per_m"):
        summary[key] = float(np.mean([r[key] for r in rows]))
    for name in names:
        hits = [r[f"crosses_{name}"] for r in rows if f"crosses_{name}" in r]
        summary[f"crosses_{name}"] = float(np.mean(hits)) if hits else None
        summary[f"scenes_with_{name}"] = len(hits)
    return {"summary": summary, "scenes": rows}


def format_evaluation(result: dict[str, Any]) -> str:
    """The result of ``evaluate`` as a text table: one line per scene, then the means."""
    s = result["summary"]
    cross_keys = sorted({k for r in result["scenes"] for k in r if k.startswith("crosses_")})
    head = f"{'scene':<28}{'HD cells':>10}{'HD m':>8}{'reached':>9}{'R expert':>10}{'R policy':>10}"
    head += "".join(f"  {'crosses ' + k[len('crosses_'):]:>31}" for k in cross_keys)
    lines = [head]
    for r in result["scenes"]:
        line = (f"{r['scene'][:27]:<28}{r['hd_cells']:>10.2f}{r['hd_m']:>8.2f}{r['reached']:>9.2f}"
                f"{r['expert_reward']:>10.1f}{r['policy_reward']:>10.1f}")
        line += "".join(f"  {('yes' if r[k] else 'no') if k in r else '-':>31}"
                        for k in cross_keys)
        lines.append(line)
    lines.append(f"{'mean of ' + str(s['scenes']) + ' scenes':<28}{s['hd_cells']:>10.2f}"
                 f"{s['hd_m']:>8.2f}{s['reached']:>9.2f}{s['expert_reward']:>10.1f}"
                 f"{s['policy_reward']:>10.1f}")
    lines.append(f"model {s['model']} at step {s['step']}, split {s['split']}, {s['samples']} "
                 "sampled paths per scene; HD: Hausdorff distance expert vs sampled path")
    for k, v in s.items():
        if k.startswith("crosses_") and v is not None:
            name = k[len("crosses_"):]
            lines.append(f"planned path crosses {name}: {v:.0%} of the "
                         f"{s['scenes_with_' + name]} scenes that have one")
    return "\n".join(lines)


@torch.no_grad()
def scene_products(run: str | Path, data: list[str | Path], scene_id: str | None, *,
                   device: str = "auto", samples: int = 30, seed: int = 0) -> dict[str, Any]:
    """For one scene: the scene, cost map, visitation map, sampled and planned paths."""
    state, scenes, cfg, lattice, net, dev = _load(run, data, device)
    scene_id = scenes.ids[0] if scene_id is None else scene_id
    if scene_id not in scenes.ids:
        raise OffroadIrlError(f"no scene {scene_id!r} in {', '.join(map(str, data))} (first ids:"
                              f" {', '.join(scenes.ids[:5])})")
    one: SceneSet = scenes.subset([scenes.ids.index(scene_id)])
    batch = make_batch(one, [0], lattice, dev)
    cost, _, log_policy = plan(net, batch, lattice, cfg)
    mu = state_visitation(log_policy, batch.start, batch.goal, lattice, n_steps=cfg.n_steps)
    sampled = sample_paths(log_policy, batch.start, batch.goal, lattice, n=samples,
                           max_steps=cfg.n_steps, generator=torch.Generator().manual_seed(seed))[0]
    best = best_path(-cost, batch.start, batch.goal, lattice, cfg.move_reward)[0]
    return {"scene": one, "scene_id": scene_id, "cost": cost[0].cpu().numpy(),
            "visitation": mu[0].cpu().numpy(), "sampled": sampled, "best": best}


@torch.no_grad()
def obstacle_costs(run: str | Path, data: list[str | Path], *, split: str = "test",
                   device: str = "auto") -> dict[str, Any]:
    """Mean learned cost of negative-obstacle cells and of flat road cells over a split's
    scenes with obstacles, and their ratio (the paper's Fig. 8 comparison); and how well the
    learned cost alone tells the two apart: ``auc``, the probability that a pit cell costs
    more than a flat road cell (0.5: not at all; 1: always dearer; 0: always cheaper).

    Obstacles: the truth mask where the data has it, else the detected one. Flat road: the
    truth road (else the cells within 2.5 m of the expert's trajectory) without obstacles of
    either kind.

    Where the data has the simulator's true cost (``cost_truth``), also ``rank_corr``: the
    Spearman rank correlation of the learned cost with the true cost over each scene's
    observed cells, averaged over every scene of the split (``rank_corr_min``/``_max`` the
    range over scenes); 1 when the learned cost orders the cells as the true cost does.
    """
    state, scenes, cfg, lattice, net, dev = _load(run, data, device)
    scenes = scenes.select_split(split)
    neg_name = next((n for n in ("negative_obstacle_truth", "negative_obstacle")
                     if n in scenes.label_names), None)
    if neg_name is None:
        raise OffroadIrlError(f"{', '.join(map(str, data))}: no negative-obstacle mask")
    source = "truth" if neg_name == "negative_obstacle_truth" else "detected"
    size = scenes.features.shape[-1]
    rr, cc = np.mgrid[0:size, 0:size]
    ob_costs, road_costs = [], []
    ob_cells, road_cells = [], []
    ranks = _RankCorrelations(scenes)
    for k0 in range(0, len(scenes), cfg.batch_size):
        idx = list(range(k0, min(k0 + cfg.batch_size, len(scenes))))
        features = make_batch(scenes, idx, lattice, dev).features
        cost = net(features).cpu().numpy()  # one pass of the network serves both figures
        ranks.add(idx, features, cost)
        sub = scenes.subset(idx)  # the batch's masks, (B, H, W) each
        neg, road, pos = (sub.label(n) for n in (neg_name, "road_truth",
                                                  "positive_obstacle_truth"))
        for j, k in enumerate(idx):
            if not neg[j].any():
                continue
            if road is not None:
                flat = road[j].copy()
            else:
                from scipy.spatial import cKDTree

                d = cKDTree(scenes.paths[k][:, :2] + 0.0).query(
                    np.column_stack([rr.ravel(), cc.ravel()]))[0].reshape(size, size)
                flat = d * scenes.resolution <= 2.5
            flat &= ~neg[j]
            if pos is not None:
                flat &= ~pos[j]
            ob_costs.append(float(cost[j][neg[j]].mean()))
            road_costs.append(float(cost[j][flat].mean()))
            ob_cells.append(cost[j][neg[j]])
            road_cells.append(cost[j][flat])
    ranks = ranks.result()
    if not ob_costs:
        return {"scenes": 0, "mask": source, **ranks}
    ob, rd = float(np.mean(ob_costs)), float(np.mean(road_costs))
    return {"scenes": len(ob_costs), "mask": source, "obstacle_cost": ob, "road_cost": rd,
            "ratio": ob / rd,
            "ratio_per_scene": float(np.mean(np.array(ob_costs) / np.array(road_costs))),
            "auc": auc(np.concatenate(ob_cells), np.concatenate(road_cells)), **ranks}


class _RankCorrelations:
    """Spearman correlation of learned and true cost on each scene's observed cells, over
    the batches of ``obstacle_costs`` (``add``), then summed up (``result``)."""

    def __init__(self, scenes) -> None:
        self.scenes, self.rhos = scenes, []
        self.on = COST_LABEL in scenes.label_names and "observed" in scenes.channels
        if self.on:
            self.code = scenes.label_names.index(COST_LABEL)
            self.obs = scenes.channels.index("observed")

    def add(self, idx: list[int], features: torch.Tensor, cost: np.ndarray) -> None:
        if not self.on:
            return
        observed = (features[:, self.obs] > 0).cpu().numpy()
        codes = self.scenes.subset(idx).labels[:, self.code]  # (B, H, W) uint8
        for j in range(len(idx)):
            known = observed[j] & (codes[j] > 0)
            rho = spearman(cost[j][known], codes[j][known])
            if rho is not None:
                self.rhos.append(rho)

    def result(self) -> dict[str, Any]:
        rhos = self.rhos
        if not rhos:
            return {}
        return {"rank_corr": float(np.mean(rhos)), "rank_corr_min": float(np.min(rhos)),
                "rank_corr_max": float(np.max(rhos)), "rank_corr_scenes": len(rhos)}

