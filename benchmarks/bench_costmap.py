"""Latency of the online cost map (``offroad-irl costmap --online``) at the sensor's rate.

    python benchmarks/bench_costmap.py [--work DIR]
    python benchmarks/bench_costmap.py --quick      # a 2 s drive: a smoke test (CI)

Simulates a 20 s negative-obstacle drive at the HDL-64E's 10 Hz (kept in --work to reuse)
and replays it with the shipped F_avoid-obs cost function, as the command does, in this
process: per sweep the map update (reading, deskewing and registering the sweep and adding it
to the map), the window's channels, the online labels (the road and pit detectors on the map
so far), the network, and the path (the lattice path of highest reward, a graph search on the
cost: no value iteration is needed for it). Value iteration on the window, what a planner
that wants the MaxEnt policy rather than its best path adds, is timed beside it (150
iterations, one window). It prints the median and 90th percentile of each part, then the
rates: the cost map (map update, channels, labels, network) and the cost map with the path,
against the targets of 10 Hz and 5 Hz (``x_target`` is rate / target). Last line:
``costmap_hz=<float> path_hz=<float>``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "docs" / "results" / "models" / "F_avoid-obs"
TARGETS = {"costmap_hz": 10.0, "path_hz": 5.0}


def simulate(work: Path, seconds: float) -> Path:
    from offroad_data.sim.config import SimConfig
    from offroad_data.sim.simulate import simulate as run

    bag = work / f"pits{seconds:g}s.bag"
    if not bag.exists():
        cfg = SimConfig.from_dict({"duration": seconds, "scan_rate": 10.0, "compression": "none",
                                   "seed": 21, "scenario": "negative-obstacles"})
        run(cfg, bag, progress=False)
    return bag


def value_iteration_ms(costs: list, lattice, move_reward: str, repeat: int) -> float:
    """Median time of value iteration (K = 150) on one window's cost."""
    import numpy as np
    import torch

    from offroad_irl.planning import soft_value_iteration

    times = []
    for cost in costs[:repeat]:
        reward = -torch.from_numpy(np.asarray(cost, np.float32))[None]
        goal = torch.tensor([[4, 50]])
        t = time.perf_counter()
        soft_value_iteration(reward, goal, lattice, n_iter=150, move_reward=move_reward)
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None, help="folder for the simulated bag")
    ap.add_argument("--quick", action="store_true", help="a 2 s drive: a smoke test")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_costmap."))
    work.mkdir(parents=True, exist_ok=True)

    import torch

    from offroad_data.dataset.build import BuildConfig
    from offroad_irl.replay import _planning, replay

    bag = simulate(work, 2.0 if args.quick else 20.0)
    out = Path(tempfile.mkdtemp(prefix="replay.", dir=work))
    t = time.perf_counter()
    rep = replay(MODEL, [bag], out / "r", BuildConfig())
    wall = time.perf_counter() - t
    tm = rep["timings_ms"]
    print(f"{bag.name}: {rep['sweeps']} sweeps at 10 Hz replayed in {wall:.1f} s "
          f"(bag copy and writing included), torch threads {torch.get_num_threads()}, "
          f"cpu {os.cpu_count()}")
    for part in ("map", "read", "channels", "labels", "network", "path"):
        print(f"  {part:9s} median {tm[part]['median']:7.1f} ms   p90 {tm[part]['p90']:7.1f} ms")
    import numpy as np

    from offroad_irl.costmap import load_model

    lattice, move_reward = _planning(MODEL, "torch")
    net = load_model(MODEL)
    rng = np.random.default_rng(0)
    windows = [net.run(rng.normal(size=(1, len(net.channels), 100, 100)).astype(np.float32))[0]
               for _ in range(3)]
    vi = value_iteration_ms(windows, lattice, move_reward, 1 if args.quick else 3)
    print(f"  value iteration (the MaxEnt policy of one window, K = 150; not in the path's "
          f"rate) median {vi:.1f} ms")
    if "pits" in rep and rep["pits"].get("entered_share_5m") is not None:
        p = rep["pits"]
        print(f"  pits entered by the path planned 5 m before: {p['entered_share_5m']:.0%} of "
              f"{p['judged_5m']}; 10 m before: {p['entered_share_10m']:.0%} of "
              f"{p['judged_10m']}")
    print(f"  latency from a sweep to its cost map {tm['latency_ms']:.0f} ms; the loop "
          f"{tm['loop_ms_per_sweep']:.0f} ms a sweep (the cost map made beside the next "
          "sweep's mapping)")
    for key, target in TARGETS.items():
        print(f"{key.replace('_hz', '')} rate {tm[key]:.1f} Hz, target {target:g} Hz: "
              f"x_target {tm[key] / target:.2f}")
    print(json.dumps({"sweeps": rep["sweeps"], "timings_ms": tm}))
    print(f"costmap_hz={tm['costmap_hz']:.2f} path_hz={tm['path_hz']:.2f}")


if __name__ == "__main__":
    main()
