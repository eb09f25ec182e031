"""How many of the K = 150 value iterations still change V, on study-like scenes and costs.

    python experiments/vi_convergence.py [--work DIR] [--model docs/results/models/F_onroad]
                                         [--scenes N]

Simulates a 120 s negative-obstacle drive as the study does (2 Hz sweeps, seed 201, the
study's pit config), builds its scenes with the full map, and plans every scene with the
shipped cost function's costs (kinematic lattice, move_reward as the model was trained),
running value iteration once for each K = 1 ... 150. For each scene it reports the last
iteration k at which V changed by more than float32 rounding: max over the states that can
reach the goal of |V_k - V_(k-1)| > eps32 * max |V_k| (the rounding of one iteration's sums),
and the first k from which every start state is reachable. Prints one line per scene and a
summary; the last line is ``scenes=<n> last_change_median=<k> last_change_max=<k>``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]


def scenes_of_a_drive(work: Path) -> Path:
    from offroad_data.dataset.build import BuildConfig, build_dataset
    from offroad_data.dataset.scenes import SceneConfig
    from offroad_data.sim.config import SimConfig
    from offroad_data.sim.simulate import simulate

    bag, data = work / "drive.bag", work / "scenes"
    if not bag.exists():
        cfg = SimConfig.from_dict({"scenario": "negative-obstacles", "duration": 120.0,
                                   "scan_rate": 2.0, "seed": 201,
                                   "pits": {"narrowing_share": 0.3}})
        simulate(cfg, bag, progress=False)
    if not (data / "info.json").exists():
        build_dataset([bag], data, BuildConfig(scenes=SceneConfig(map_mode="full")))
    return data


def main() -> None:
    from offroad_irl.checkpoints import load_checkpoint, net_from_checkpoint
    from offroad_irl.data import load_scenes
    from offroad_irl.maxentstep import make_batch
    from offroad_irl.planning import soft_value_iteration
    from offroad_irl.trainconfig import TrainConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--model", type=Path, default=REPO / "docs/results/models/F_onroad")
    ap.add_argument("--k", type=int, default=150)
    ap.add_argument("--scenes", type=int, default=None, help="the first N scenes only")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="vi-convergence."))
    work.mkdir(parents=True, exist_ok=True)
    data = scenes_of_a_drive(work)
    state = load_checkpoint(args.model)
    cfg = TrainConfig.from_dict(state["config"])
    from offroad_data.lattice import Lattice

    lattice = Lattice.from_dict(state["lattice"])
    scenes = load_scenes([data]).with_label_channels(cfg.label_channels)
    if args.scenes is not None:
        scenes = scenes.subset(range(min(args.scenes, len(scenes))))
    net = net_from_checkpoint(state, torch.device("cpu"))
    eps = float(torch.finfo(torch.float32).eps)
    last, reach = [], []
    torch.set_flush_denormal(True)
    with torch.no_grad():
        for k0 in range(0, len(scenes), 5):
            idx = list(range(k0, min(k0 + 5, len(scenes))))
            batch = make_batch(scenes, idx, lattice, torch.device("cpu"))
            reward = -net(batch.features)
            prev = None
            changed = np.zeros(len(idx), int)
            reached = np.full(len(idx), -1)
            bi = torch.arange(len(idx))
            for k in range(1, args.k + 1):
                v, _, _ = soft_value_iteration(reward, batch.goal, lattice, n_iter=k,
                                               move_reward=cfg.move_reward)
                at_start = v[bi, batch.start[:, 2], batch.start[:, 0], batch.start[:, 1]]
                reached[(reached < 0) & torch.isfinite(at_start).numpy()] = k
                if prev is not None:
                    both = torch.isfinite(v) & torch.isfinite(prev)
                    fresh = torch.isfinite(v) & ~torch.isfinite(prev)
                    for j in range(len(idx)):
                        scale = float(v[j][torch.isfinite(v[j])].abs().max())
                        d = (v[j] - prev[j])[both[j]].abs()
                        if fresh[j].any() or (d.numel() and float(d.max()) > eps * scale):
                            changed[j] = k
                prev = v
            for j, k in enumerate(idx):
                last.append(int(changed[j]))
                reach.append(int(reached[j]))
                print(f"{scenes.ids[k]}: start reachable from K = {reached[j]}, V changes "
                      f"beyond float32 rounding until K = {changed[j]}", flush=True)
    last_a = np.array(last)
    print(f"{len(last)} scenes, model {args.model.name} ({cfg.move_reward}): V stops changing "
          f"after K = {int(np.median(last_a))} (median), {int(last_a.max())} (max) of "
          f"{args.k}; every start reachable from K = {max(reach)}")
    print(f"scenes={len(last)} last_change_median={int(np.median(last_a))} "
          f"last_change_max={int(last_a.max())}")


if __name__ == "__main__":
    main()
