"""RL and Svf stages per sample at the paper's setting, against their floors and a literal
conv2d, for both move rewards and both lattices, on 1 and 2 threads.

    python benchmarks/bench_irl.py [--device auto|cpu|cuda] [--repeat 5] [--threads 1 2]
    python benchmarks/bench_irl.py --quick      # a small grid, one repeat: a smoke test (CI)

Setting: 100 x 100 cells, K = 150 value iterations, T = 120 visitation steps, batch 5,
float32, denormals flushed; the kinematic lattice (8 orientations x 6 actions) and the grid
(1 x 8, the Wulfmeier baseline); ``move_reward`` "length" (what the study trains with) and
"state" (the paper's). In one process it times, each the median of ``--repeat`` runs
(each stage and its floor in turns, and the ratio to the floor the median of the ratios of
those pairs: this machine's speed drifts by a third from one minute to the next, which moves
both runs of a pair alike):

(a) this toolkit's ``soft_value_iteration`` (RL) and ``state_visitation`` (Svf);
(b) the floors, measured in the same run on the same (B, M, N, H, W) shape: for RL the
    transcendentals of a logsumexp over the N actions, K times: one ``exp`` per (state,
    action) and one ``log`` per state (value iteration is bound by exp and log, and its
    working set stays in cache); for Svf ``addcmul_`` over the same shape, T times (the same
    traffic of multiply-adds). Beside them, the machine's copy bandwidth. On the kinematic
    lattice the toolkit factors the soft maximum (16 shifted maps, pairwise, then over three
    successors: ``planning``), so it needs fewer exponentials than that floor and can run
    below it;
(c) the literal Algorithms 3 and 4 (one conv2d per (orientation, action)), kinematic
    lattice, "state", first thread count only (they take seconds);
(d) the study's path ("length") on scenes laid out as the study's windows (start on the
    near edge, goal on the far one), where the planner skips the rows not reached yet;
(e) the early stop (``tolerance`` 0, the default: value iteration ends once an iteration
    leaves V unchanged bit for bit) on those windows with costs of 2.5-4.5 a cell, where
    the soft value converges (the random costs of (a) are below log 8 in places, so the sum
    over ever longer paths grows and V never settles): the iterations run, and RL against
    all K iterations on the same costs (every other RL figure runs all K: ``tolerance=None``);
(f) one training step of the cost network on the kinematic lattice with "length", the
    early stop on (as the study trains).

Times are per sample (batch time / 5). The last line is
``rl_ms=<> svf_ms=<> rl_x_floor=<> svf_x_floor=<> step_ms=<>``: the study's path (kinematic,
"length") on the first thread count given.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import torch
import torch.nn.functional as F

from offroad_data.lattice import Lattice
from offroad_irl.planning import NEG, soft_value_iteration
from offroad_irl.visitation import state_visitation

B = 5


def kernels(lattice: Lattice, push: bool, device) -> torch.Tensor:
    """(M, N, 1, 1, 3, 3) one-hot transition kernels; push kernels are the mirror image."""
    m, n = lattice.next_orientation.shape
    k = torch.zeros(m, n, 1, 1, 3, 3, device=device)
    for j in range(m):
        for i in range(n):
            dr, dc = (int(x) for x in lattice.offsets[j, i])
            if push:
                dr, dc = -dr, -dc
            k[j, i, 0, 0, 1 + dr, 1 + dc] = 1.0
    return k


def literal_rl(reward, goal, lattice, kern, n_iter):
    """Algorithm 3, one conv2d per transition kernel."""
    m, n = lattice.next_orientation.shape
    b, h, w = reward.shape
    bi = torch.arange(b, device=reward.device)
    v = torch.full((b, m, h, w), NEG, device=reward.device)
    r = reward.unsqueeze(1)
    for _ in range(n_iter):
        v[bi, :, goal[:, 0], goal[:, 1]] = 0.0
        vp = F.pad(v, (1, 1, 1, 1), value=NEG)
        new = []
        for j in range(m):
            q = [r + F.conv2d(vp[:, int(lattice.next_orientation[j, i])].unsqueeze(1),
                              kern[j, i]) for i in range(n)]
            new.append(torch.logsumexp(torch.cat(q, 1), 1))
        v = torch.stack(new, 1)
    return v


def literal_svf(policy, start, goal, lattice, kern, n_steps):
    """Algorithm 4, one conv2d per transition kernel (the mirrored ones)."""
    m, n = lattice.next_orientation.shape
    b, _, _, h, w = policy.shape
    bi = torch.arange(b, device=policy.device)
    d = torch.zeros(b, m, h, w, device=policy.device)
    d[bi, start[:, 2], start[:, 0], start[:, 1]] = 1.0
    total = d.clone()
    for _ in range(n_steps):
        d[bi, :, goal[:, 0], goal[:, 1]] = 0.0
        new = torch.zeros_like(d)
        for j in range(m):
            for i in range(n):
                e = (policy[:, j, i] * d[:, j]).unsqueeze(1)
                sigma = F.conv2d(F.pad(e, (1, 1, 1, 1)), kern[j, i])
                new[:, int(lattice.next_orientation[j, i])] += sigma[:, 0]
        d = new
        total += d
    return total.sum(1)


def floor_rl(x: torch.Tensor, y: torch.Tensor, s: torch.Tensor, out: torch.Tensor,
             n_iter: int) -> None:
    """The transcendentals of a logsumexp over the actions of a (B, M, N, H, W) tensor, K
    times, and nothing else: one exp per (state, action), one log per state. (torch's own
    ``logsumexp`` over that axis takes about 1.7 times as long here: it is no floor.)"""
    for _ in range(n_iter):
        torch.exp(x, out=y)
        torch.log(s, out=out)


def floor_svf(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, n_steps: int) -> None:
    x.zero_()
    for _ in range(n_steps):
        x.addcmul_(y, z)


def median_ms(fn, repeat: int, sync) -> float:
    """Median wall time of ``fn`` per sample (ms), after one warm-up run."""
    fn()
    times = []
    for _ in range(repeat):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - t) * 1e3 / B)
    return statistics.median(times)


def bandwidth_gb_s(dev, sync, mb: int) -> float:
    src = torch.ones(mb * 2**20 // 4, device=dev)
    dst = torch.empty_like(src)
    ms = median_ms(lambda: dst.copy_(src), 5, sync) * B
    return 2 * src.numel() * 4 / (ms * 1e-3) / 1e9  # read and write


def scene(h: int, w: int, dev, gen):
    reward = -(0.5 + 2.0 * torch.rand(B, h, w, generator=gen)).to(dev)
    corners = [(0.04, 0.95), (0.1, 0.1), (0.5, 0.5), (0.95, 0.6), (0.03, 0.03)]
    goal = torch.tensor([[int(a * h), int(b * w)] for a, b in corners], device=dev)
    starts = [(0.95, 0.05, 2), (0.9, 0.9, 3), (0.05, 0.5, 6), (0.05, 0.4, 7), (0.96, 0.96, 1)]
    start = [[int(a * h), int(b * w), o] for a, b, o in starts]
    return reward, goal, start


def study_scene(h: int, w: int, dev):
    """Goals and starts as on the study's windows: the start on the near edge (its row the
    last), heading up; the goal on the far edge (row 0), at various columns."""
    goal = torch.tensor([[0, int(f * w)] for f in (0.57, 0.36, 0.75, 0.45, 0.6)], device=dev)
    start = [[h - 1, w // 2 + d, 2] for d in (0, -1, 0, 1, 0)]
    return goal, start


def paired_ms(fn, floor_fn, repeat: int, sync) -> tuple[float, float, float]:
    """``fn`` and its floor timed in turns, after one warm-up run of each: the medians of
    both (ms a sample) and the median of the ``repeat`` ratios, each of a run and the floor
    run right after it. A machine whose speed drifts (this one's moves by a third between
    minutes) moves both runs of a pair alike, so the ratio holds where the milliseconds do
    not."""
    fn()
    floor_fn()
    ours, floor, ratio = [], [], []
    for _ in range(repeat):
        pair = []
        for f in (fn, floor_fn):
            sync()
            t = time.perf_counter()
            f()
            sync()
            pair.append((time.perf_counter() - t) * 1e3 / B)
        ours.append(pair[0])
        floor.append(pair[1])
        ratio.append(pair[0] / pair[1])
    return statistics.median(ours), statistics.median(floor), statistics.median(ratio)


def stage_times(lattice: Lattice, move_reward: str, reward, goal, start, k: int, t: int,
                repeat: int, sync) -> dict[str, float]:
    m, n = lattice.next_orientation.shape
    dev = reward.device
    st = torch.tensor([[r, c, o % m] for r, c, o in start], device=dev)
    with torch.no_grad():
        _, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=k, move_reward=move_reward,
                                        tolerance=None)
        x = torch.rand(B, m, n, *reward.shape[1:], device=dev) - 1.0
        e = torch.empty_like(x)
        s = torch.rand(B, m, *reward.shape[1:], device=dev) + 1.0
        out = torch.empty_like(s)
        rl, fl_rl, x_rl = paired_ms(
            lambda: soft_value_iteration(reward, goal, lattice, n_iter=k,
                                         move_reward=move_reward, tolerance=None),
            lambda: floor_rl(x, e, s, out, k), repeat, sync)
        y, z = torch.full_like(x, 1e-3), torch.full_like(x, 0.5)
        svf, fl_svf, x_svf = paired_ms(
            lambda: state_visitation(lp, st, goal, lattice, n_steps=t),
            lambda: floor_svf(x, y, z, t), repeat, sync)
    return {"rl": rl, "svf": svf, "floor_rl": fl_rl, "floor_svf": fl_svf,
            "rl_x": x_rl, "svf_x": x_svf}


def training_step_ms(lattice: Lattice, h: int, w: int, k: int, t: int, dev, gen, sync,
                     repeat: int) -> float:
    import numpy as np

    from offroad_irl.maxentstep import Batch, train_step
    from offroad_irl.model import CostNet
    from offroad_irl.trainconfig import TrainConfig

    torch.manual_seed(0)
    net = CostNet(7).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    feats = torch.randn(B, 7, h, w, generator=gen).to(dev)
    rows = np.arange(h - 5, 4, -1)
    path = np.stack([rows, np.full(len(rows), w // 2), np.full(len(rows), 2)], 1)
    mu_d = torch.zeros(B, h, w, device=dev)
    mu_d[:, 5:h - 4, w // 2] = 1.0
    mu_d[:, 5, w // 2] = 0.0  # the goal cell holds no visit
    batch = Batch([f"s{j}" for j in range(B)], feats,
                  torch.tensor([[h - 5, w // 2, 2]] * B, device=dev),
                  torch.tensor([[5, w // 2]] * B, device=dev), mu_d, [path] * B, [path] * B)
    cfg = TrainConfig(n_iter=k, n_steps=t, move_reward="length", samples=30)
    return median_ms(lambda: train_step(net, opt, batch, lattice, cfg,
                                        torch.Generator().manual_seed(0)), repeat, sync) * B


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--quick", action="store_true",
                    help="32 x 32 cells, K = T = 60, one repeat, no literal runs: a smoke test")
    args = ap.parse_args()
    dev = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available()
                       else ("cpu" if args.device == "auto" else args.device))
    torch.set_flush_denormal(True)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    h = w = 32 if args.quick else 100
    k, t = (60, 60) if args.quick else (150, 120)  # quick: enough for every start to reach
    repeat = 1 if args.quick else args.repeat
    threads = args.threads if dev.type == "cpu" else [torch.get_num_threads()]
    gen = torch.Generator().manual_seed(0)
    reward, goal, start = scene(h, w, dev, gen)
    lattices = {"kinematic": Lattice.kinematic(), "grid": Lattice.holonomic()}
    print(f"device {dev}, {B} x {h} x {w}, K={k}, T={t}, float32, times per sample (batch / "
          f"{B}), median of {repeat}; copy bandwidth "
          f"{bandwidth_gb_s(dev, sync, 4 if args.quick else 256):.1f} GB/s")
    results = {}
    for nt in threads:
        if dev.type == "cpu":
            torch.set_num_threads(nt)
        for lname, lattice in lattices.items():
            for mr in ("length", "state"):
                r = stage_times(lattice, mr, reward, goal, start, k, t, repeat, sync)
                results[nt, lname, mr] = r
                print(f"threads {nt} {lname:9s} {mr:6s}  RL {r['rl']:7.1f} ms "
                      f"({r['rl_x']:4.2f}x its floor {r['floor_rl']:6.1f})  "
                      f"Svf {r['svf']:7.1f} ms ({r['svf_x']:4.2f}x its floor "
                      f"{r['floor_svf']:6.1f})", flush=True)
    first = threads[0]
    if dev.type == "cpu":
        torch.set_num_threads(first)
    s_goal, s_start = study_scene(h, w, dev)  # where skipping the unreached rows pays
    for lname, lattice in lattices.items():
        r = stage_times(lattice, "length", reward, s_goal, s_start, k, t, repeat, sync)
        print(f"threads {first} {lname:9s} length, the study's windows (start on the near "
              f"edge, goal on the far one)  RL {r['rl']:7.1f} ms ({r['rl_x']:4.2f}x "
              f"its floor)  Svf {r['svf']:7.1f} ms ({r['svf_x']:4.2f}x)",
              flush=True)
    dear = -(2.5 + 2.0 * torch.rand(B, h, w, generator=gen)).to(dev)
    for lname, lattice in lattices.items():
        with torch.no_grad():
            ran: dict = {}
            soft_value_iteration(dear, s_goal, lattice, n_iter=k, move_reward="length",
                                 stats=ran)
            full = median_ms(lambda lat=lattice: soft_value_iteration(
                dear, s_goal, lat, n_iter=k, move_reward="length", tolerance=None),
                repeat, sync)
            stop = median_ms(lambda lat=lattice: soft_value_iteration(
                dear, s_goal, lat, n_iter=k, move_reward="length"), repeat, sync)
        print(f"threads {first} {lname:9s} length, the study's windows, costs 2.5-4.5: the "
              f"early stop ran {ran['iterations']} of {k} iterations, RL {stop:7.1f} ms against "
              f"{full:7.1f} ms for all {k} ({stop / full:4.2f}x)", flush=True)
    if not args.quick:
        lattice = lattices["kinematic"]
        with torch.no_grad():
            st = torch.tensor(start, device=dev)
            v, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=k, tolerance=None)
            pull, push = kernels(lattice, False, dev), kernels(lattice, True, dev)
            v_lit = literal_rl(reward, goal, lattice, pull, k)  # the literal runs agree
            fin = torch.isfinite(v)
            mu = state_visitation(lp, st, goal, lattice, n_steps=t)
            err_v = float((v_lit[fin] - v[fin]).abs().max())
            err_mu = float((literal_svf(torch.exp(lp), st, goal, lattice, push, t) - mu)
                           .abs().max())
            lit_rl = median_ms(lambda: literal_rl(reward, goal, lattice, pull, k), 1, sync)
            lit_svf = median_ms(lambda: literal_svf(torch.exp(lp), st, goal, lattice, push, t),
                                1, sync)
        r = results[first, "kinematic", "state"]
        print(f"literal conv2d (kinematic, state, threads {first}): RL {lit_rl:.1f} ms "
              f"({lit_rl / r['rl']:.1f}x ours), Svf {lit_svf:.1f} ms "
              f"({lit_svf / r['svf']:.1f}x ours); max |dV| {err_v:.1e}, max |d mu| {err_mu:.1e}")
        print("paper (Xeon E5 CPU): RL 750.1 ms, Svf 1067.1 ms; (TitanX GPU): 395.8 ms, 516.1 ms")
    step = training_step_ms(lattices["kinematic"], h, w, k, t, dev, gen, sync, repeat)
    peak = (torch.cuda.max_memory_allocated() / 2**20 if dev.type == "cuda"
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    print(f"one training step (kinematic, length, batch {B}, threads {first}): {step:.0f} ms; "
          f"{'GPU memory allocated' if dev.type == 'cuda' else 'process peak RSS'} "
          f"{peak:.0f} MB")
    r = results[first, "kinematic", "length"]
    print(f"rl_ms={r['rl']:.1f} svf_ms={r['svf']:.1f} rl_x_floor={r['rl_x']:.2f} "
          f"svf_x_floor={r['svf_x']:.2f} step_ms={step:.0f}")


if __name__ == "__main__":
    main()
