"""Ablation: how near can a planner with a *known* cost come to the demonstrations?

The study's learned cost functions are judged by the Hausdorff distance between the
demonstration and paths sampled from their MaxEnt policy (and the planned path, of highest
reward). This script replaces the learned cost by costs built from the simulator's truth
and plans with the study's own planners, on the study's test scenes, so that it shows what
a perfect cost function would reach on each lattice:

- ``true``: the hidden true cost the simulated expert steers by (the ``cost_truth`` label,
  docs/simulator.md); unknown cells get the largest cost of the scene;
- ``masks:P``: a cost of the truth masks alone, road 1, off the road 4, positive obstacles
  50 and negative obstacles P; several P, since the behaviours of E2-E4 price pits
  differently (F_avoid-obs dear, F_cross-obs2 cheap);
- ``corridor:P``: the area ``offroad-data synth`` plans on with detected labels (as the
  study's E3 and E4 are made): cost 1 on synth's road (the detected ``road`` label and its
  shoulder; in datasets from before that label, the band within ``road_half_width_m`` of
  the expert's trajectory), 50 off it and on positive obstacles, P on the detected pits;
- ``synth:P``: synth's own cost (``offroad_data.demos.synth.synth_costs``, ``free``: 1 on
  the road's centre line rising to 1 + ``centre_weight`` at its edges, ``shoulder_cost`` on
  the shoulder), 50 where synth never goes, P on the pits. With the road label every term
  of it comes from the dataset's channels and detected labels.
- ``synth``: the very cost map synth planned each scene's demonstration on
  (``SynthResult.cost``, with the dataset's own ``[synth]`` config from its provenance: the
  avoiding or the crossing map of cross-blocking, as the scene's pits block the way or not;
  ``cross_all`` or ``free`` for cross-all), 50 where synth never goes. With
  ``planner = "irl"`` the planned path is the demonstration by construction (a test says
  so: tests/test_synth.py); with ``planner = "lattice"`` it shows what synth's steering
  cost and stages add to a per-cell cost.

For each experiment, cost, lattice (the dataset's 8 x 6 kinematic lattice, the baseline's
8-connected grid, and with ``--lattices`` the turning-radius lattice) it prints the planned
path's mean Hausdorff distance to the demonstration and that of paths sampled from the
soft-value-iteration policy of the cost times each ``--scales`` value (the MaxEnt
temperature; the learned costs set their own), all in cells.
E1's figures are on its flat-road test scenes, as the study's are.

    python3 experiments/truth_planner.py results/experiments --out truth_planner.json

Reads the study's datasets; writes only ``--out``. Figures are means over scenes with
``--samples`` paths a scene from one generator seed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from offroad_data.dataset.labels import COST_LABEL, decode_cost  # noqa: E402
from offroad_data.dataset.shards import read_info, read_rows  # noqa: E402
from offroad_data.demos.synth import (  # noqa: E402
    SynthConfig,
    behaviour_masks,
    synth_costs,
    synthesize,
)
from offroad_data.lattice import Lattice  # noqa: E402
from offroad_irl.data import load_scenes  # noqa: E402
from offroad_irl.latticepaths import best_path, sample_paths  # noqa: E402
from offroad_irl.maxentstep import start_states  # noqa: E402
from offroad_irl.metrics import hausdorff  # noqa: E402
from offroad_irl.planning import soft_value_iteration  # noqa: E402

# the cost families each experiment is planned with (E1 has no pits; E2's expert steers by
# the true cost; E3 and E4 are synthesized, crossing some or all of the pits)
FAMILIES = {"E1": ("true",), "E2": ("true", "masks:4", "corridor:4"),
            "E3": ("true", "masks:0.25", "masks:1", "corridor:0.25", "corridor:1", "synth:1",
                   "synth"),
            "E4": ("true", "masks:0.05", "masks:0.25", "corridor:0.05", "corridor:0.25",
                   "synth:0.05", "synth")}
BEHAVIOUR = {"E3": "cross-blocking", "E4": "cross-all"}


def synth_config(folder: Path) -> SynthConfig:
    """The ``[synth]`` config the dataset's demonstrations were made with (its provenance),
    or the defaults for a dataset that does not record one."""
    known = set(SynthConfig.__dataclass_fields__)
    got = read_info(folder).get("provenance", {}).get("synth_config") or {}
    return SynthConfig(**{k: v for k, v in got.items() if k in known})


def own_costs(folder: Path, scenes, behavior: str) -> np.ndarray:
    """(S, H, W) the ``synth`` costs: per scene the map synth planned its demonstration on."""
    info = read_info(folder)
    rows = {r.scene_id: r for r in read_rows(folder) if r.scene_id in set(scenes.ids)}
    cfg = synth_config(folder)
    out = np.empty(scenes.labels.shape[:1] + scenes.labels.shape[2:])
    for k, sid in enumerate(scenes.ids):
        got = synthesize(rows[sid], scenes.label_names, behavior, scenes.lattice,
                         scenes.resolution, labels="detected", cfg=cfg,
                         channels=info["channels"])
        if got.path is None or not np.array_equal(got.path, scenes.paths[k]):
            raise SystemExit(f"{sid}: synth plans another demonstration with today's code "
                             "and the dataset's config; rerun the study")
        out[k] = np.where(np.isfinite(got.cost), got.cost, 50.0)
    return out


def corridor_costs(folder: Path, scenes, pit: float, own: bool = False) -> np.ndarray:
    """(S, H, W) the ``corridor:P`` costs from the rows' detected masks, or with ``own`` the
    ``synth:P`` ones (synth's own cost)."""
    info = read_info(folder)
    rows = {r.scene_id: r for r in read_rows(folder) if r.scene_id in set(scenes.ids)}
    out = np.empty(scenes.labels.shape[:1] + scenes.labels.shape[2:])
    cfg = synth_config(folder)
    for k, sid in enumerate(scenes.ids):
        row = rows[sid]
        m = behaviour_masks(row, scenes.label_names, scenes.resolution, "detected", cfg,
                            info["channels"])
        if own:
            free = synth_costs(m, cfg, scenes.resolution, row.start, row.goal)["free"]
            cost = np.where(np.isfinite(free), free, 50.0)
        else:
            cost = np.where(m.road & ~m.positive, 1.0, 50.0)
        out[k] = np.where(m.negative & m.road, pit, cost)
    return out


def truth_costs(scenes, family: str, folder: Path, exp: str) -> np.ndarray:
    """(S, H, W) positive costs of one family (see the module docstring)."""
    if family == "synth":
        return own_costs(folder, scenes, BEHAVIOUR[exp])
    if family == "true":
        c = decode_cost(scenes.labels[:, scenes.label_names.index(COST_LABEL)])
        top = np.nanmax(c.reshape(len(c), -1), 1)[:, None, None]
        return np.where(np.isfinite(c), c, top)
    pit = float(family.split(":")[1])
    if family.startswith(("corridor:", "synth:")):
        return corridor_costs(folder, scenes, pit, own=family.startswith("synth:"))
    road = scenes.label("road_truth")
    cost = np.where(road, 1.0, 4.0)
    cost = np.where(scenes.label("positive_obstacle_truth"), 50.0, cost)
    return np.where(scenes.label("negative_obstacle_truth"), pit, cost)


def run(scenes, cost: np.ndarray, lattice: Lattice, scales: list[float], samples: int,
        batch: int, seed: int) -> dict[str, float]:
    # a reward per cell of a move's length (the study's); a lattice whose moves sweep cells
    # counts each swept cell's reward already ("state")
    move_reward = "state" if lattice.sweeps else "length"
    start = torch.from_numpy(start_states(scenes, lattice))
    goal = torch.from_numpy(scenes.goal)
    gen = torch.Generator().manual_seed(seed)
    planned, sampled = [], {s: [] for s in scales}
    for k0 in range(0, len(scenes), batch):
        sl = slice(k0, min(k0 + batch, len(scenes)))
        c = torch.from_numpy(cost[sl]).float()
        best = best_path(-c, start[sl], goal[sl], lattice, move_reward)
        for j, k in enumerate(range(sl.start, sl.stop)):
            planned.append(hausdorff(scenes.paths[k], best[j]))
        for s in scales:
            _, _, logp = soft_value_iteration(-s * c, goal[sl], lattice, n_iter=150,
                                              move_reward=move_reward)
            paths = sample_paths(logp, start[sl], goal[sl], lattice, n=samples,
                                 max_steps=120, generator=gen)
            for j, k in enumerate(range(sl.start, sl.stop)):
                sampled[s].append(float(np.mean([hausdorff(scenes.paths[k], p)
                                                 for p in paths[j]])))
    out = {"planned": float(np.mean(planned))}
    out.update({f"sampled_x{s:g}": float(np.mean(v)) for s, v in sampled.items()})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("experiments", type=Path, help="the study's experiments/ folder")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--only", nargs="*", default=["E1", "E2", "E3", "E4"])
    ap.add_argument("--families", nargs="*", default=None,
                    help="only these cost families (default: each experiment's, FAMILIES)")
    ap.add_argument("--scales", type=float, nargs="*", default=[10.0, 30.0])
    ap.add_argument("--samples", type=int, default=30)
    ap.add_argument("--max-scenes", type=int, default=0, help="0: every test scene")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lattices", nargs="*", default=["kinematic", "grid"],
                    choices=["kinematic", "grid", "turning"],
                    help="kinematic: the dataset's (8 x 6); grid: 8-connected; turning: "
                         "Lattice.turning at --turn-radius-m")
    ap.add_argument("--turn-radius-m", type=float, default=4.5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    result: dict[str, dict] = {}
    if args.out.exists():
        result = json.loads(args.out.read_text())
    for exp in args.only:
        scenes = load_scenes([args.experiments / exp]).select_split("test")
        if exp == "E1":
            scenes = scenes.subset([k for k, t in enumerate(scenes.tags) if "flat-road" in t])
        if args.max_scenes:
            rng = np.random.default_rng(args.seed)
            keep = np.sort(rng.choice(len(scenes), min(args.max_scenes, len(scenes)), False))
            scenes = scenes.subset(keep)
        for fam in [f for f in FAMILIES[exp] if args.families is None or f in args.families]:
            cost = truth_costs(scenes, fam, args.experiments / exp, exp)
            lattices = {"kinematic": scenes.lattice, "grid": Lattice.holonomic(),
                        "turning": Lattice.turning(args.turn_radius_m / scenes.resolution)}
            for name, lat in ((n, lattices[n]) for n in args.lattices):
                key = f"{exp} {fam} {name}"
                if key in result:
                    continue
                t0 = time.perf_counter()
                fig = run(scenes, cost, lat, args.scales, args.samples, 5, args.seed)
                fig.update(scenes=len(scenes), seconds=round(time.perf_counter() - t0, 1))
                result[key] = fig
                print(key, json.dumps(fig), flush=True)
                args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
