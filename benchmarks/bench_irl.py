"""RL and Svf stages per sample at the paper's setting, against a literal conv2d and a floor.

    python benchmarks/bench_irl.py [--device auto|cpu|cuda] [--repeat 3]

Setting: 100 x 100 cells, the 8 x 6 kinematic lattice, K = 150 value iterations, T = 120
visitation steps, batch 5, float32, denormals flushed. In one process it times:

(a) literal: Algorithms 3 and 4 as the paper describes them, one conv2d with a 3 x 3
    one-hot transition kernel per (orientation, action), a pixel-wise add, a softmax
    (logsumexp) over the actions; for Svf a multiply by the policy, one conv2d per
    (orientation, action) and a sum into the next orientation;
(b) this toolkit's ``soft_value_iteration`` and ``state_visitation``;
(c) a floor: an in-place ``exp_`` over a preallocated (B, M, N, H, W) tensor K times (RL),
    an in-place ``addcmul_`` over the same shape T times (Svf), values kept in range.

Times are per sample (batch time / 5), the best of ``--repeat`` runs. Then one training
step of the cost network (forward, both stages, backward, Adam) and the peak memory.
Last line:
``rl_ms=<> svf_ms=<> literal_rl_ms=<> literal_svf_ms=<> floor_rl_ms=<> floor_svf_ms=<> device=<>``
"""

from __future__ import annotations

import argparse
import resource
import time

import torch
import torch.nn.functional as F

from offroad_data.lattice import Lattice
from offroad_irl.planning import NEG, soft_value_iteration
from offroad_irl.visitation import state_visitation

B, H, W, K, T = 5, 100, 100, 150, 120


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


def literal_rl(reward, goal, lattice, kern):
    """Algorithm 3, one conv2d per transition kernel."""
    m, n = lattice.next_orientation.shape
    b = reward.shape[0]
    bi = torch.arange(b, device=reward.device)
    v = torch.full((b, m, H, W), NEG, device=reward.device)
    r = reward.unsqueeze(1)
    for _ in range(K):
        v[bi, :, goal[:, 0], goal[:, 1]] = 0.0
        vp = F.pad(v, (1, 1, 1, 1), value=NEG)
        new = []
        for j in range(m):
            q = [r + F.conv2d(vp[:, int(lattice.next_orientation[j, i])].unsqueeze(1),
                              kern[j, i]) for i in range(n)]
            new.append(torch.logsumexp(torch.cat(q, 1), 1))
        v = torch.stack(new, 1)
    return v


def literal_svf(policy, start, goal, lattice, kern):
    """Algorithm 4, one conv2d per transition kernel (the mirrored ones)."""
    m, n = lattice.next_orientation.shape
    b = policy.shape[0]
    bi = torch.arange(b, device=policy.device)
    d = torch.zeros(b, m, H, W, device=policy.device)
    d[bi, start[:, 2], start[:, 0], start[:, 1]] = 1.0
    total = d.clone()
    for _ in range(T):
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


def floor_rl(x):
    for k in range(K):
        if k % 4 == 0:
            x.fill_(-1.0)  # exp(exp(exp(-1))) stays finite; refill before it grows
        x.exp_()


def floor_svf(x, y, z):
    x.zero_()
    for _ in range(T):
        x.addcmul_(y, z)


def best_ms(fn, repeat: int, sync) -> float:
    times = []
    for _ in range(repeat):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - t) * 1e3 / B)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    dev = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available()
                       else ("cpu" if args.device == "auto" else args.device))
    torch.set_flush_denormal(True)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    lattice = Lattice.kinematic()
    gen = torch.Generator().manual_seed(0)
    reward = -(0.5 + 2.0 * torch.rand(B, H, W, generator=gen)).to(dev)
    goal = torch.tensor([[4, 95], [10, 10], [50, 50], [95, 60], [3, 3]], device=dev)
    start = torch.tensor([[95, 5, 2], [90, 90, 3], [5, 50, 6], [5, 40, 7], [96, 96, 1]],
                         device=dev)
    m, n = lattice.next_orientation.shape
    print(f"device {dev}, threads {torch.get_num_threads()}, {B} x {H} x {W}, lattice "
          f"{m} x {n}, K={K}, T={T}, float32, times per sample (batch / {B}), best of "
          f"{args.repeat}")

    with torch.no_grad():
        v, _, log_policy = soft_value_iteration(reward, goal, lattice, n_iter=K)
        policy = torch.exp(log_policy)
        pull, push = kernels(lattice, False, dev), kernels(lattice, True, dev)
        # the literal runs agree with ours: the benchmark compares like with like
        v_lit = literal_rl(reward, goal, lattice, pull)
        fin = torch.isfinite(v)
        err_v = float((v_lit[fin] - v[fin]).abs().max())
        mu = state_visitation(log_policy, start, goal, lattice, n_steps=T)
        err_mu = float((literal_svf(policy, start, goal, lattice, push) - mu).abs().max())
        print(f"literal vs ours: max |dV| {err_v:.2e}, max |d mu| {err_mu:.2e}")

        rl = best_ms(lambda: soft_value_iteration(reward, goal, lattice, n_iter=K),
                     args.repeat, sync)
        svf = best_ms(lambda: state_visitation(log_policy, start, goal, lattice, n_steps=T),
                      args.repeat, sync)
        lit_rl = best_ms(lambda: literal_rl(reward, goal, lattice, pull), max(1, args.repeat - 1),
                         sync)
        lit_svf = best_ms(lambda: literal_svf(policy, start, goal, lattice, push),
                          max(1, args.repeat - 1), sync)
        x = torch.empty(B, m, n, H, W, device=dev)
        y = torch.full_like(x, 1e-3)
        z = torch.full_like(x, 0.5)
        fl_rl = best_ms(lambda: floor_rl(x), args.repeat, sync)
        fl_svf = best_ms(lambda: floor_svf(x, y, z), args.repeat, sync)
        fl_buffers = (x, y, z)  # kept to the end: freeing them is not part of the figure

    del fl_buffers
    print(f"RL : ours {rl:7.1f} ms  literal {lit_rl:7.1f} ms ({lit_rl / rl:4.1f}x faster)  "
          f"floor {fl_rl:6.1f} ms (ours at {rl / fl_rl:4.2f}x the floor)")
    print(f"Svf: ours {svf:7.1f} ms  literal {lit_svf:7.1f} ms ({lit_svf / svf:4.1f}x faster)  "
          f"floor {fl_svf:6.1f} ms (ours at {svf / fl_svf:4.2f}x the floor)")
    print("paper (Xeon E5 CPU): RL 750.1 ms, Svf 1067.1 ms; (TitanX GPU): 395.8 ms, 516.1 ms")

    # one training step of the cost network at the same setting
    from offroad_irl.model import CostNet
    from offroad_irl.steps import Batch, train_step
    from offroad_irl.trainconfig import TrainConfig

    torch.manual_seed(0)
    net = CostNet(7).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    feats = torch.randn(B, 7, H, W, generator=gen).to(dev)
    paths = [torch.stack([torch.arange(95, 4, -1), torch.full((91,), 50),
                          torch.full((91,), 2)], 1).numpy() for _ in range(B)]
    mu_d = torch.zeros(B, H, W, device=dev)
    mu_d[:, 5:96, 50] = 1.0
    batch = Batch([f"s{k}" for k in range(B)], feats,
                  torch.tensor([[95, 50, 2]] * B, device=dev), torch.tensor([[5, 50]] * B,
                                                                            device=dev),
                  mu_d, paths)
    cfg = TrainConfig()
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    step_ms = best_ms(lambda: train_step(net, opt, batch, lattice, cfg,
                                         torch.Generator().manual_seed(0)), 2, sync) * B
    peak = (torch.cuda.max_memory_allocated() / 2**20 if dev.type == "cuda"
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    kind = "GPU memory allocated" if dev.type == "cuda" else "process peak RSS"
    print(f"one training step (batch {B}, K={K}, T={T}, 30 sampled paths): {step_ms:.0f} ms; "
          f"{kind} {peak:.0f} MB")
    print(f"rl_ms={rl:.1f} svf_ms={svf:.1f} literal_rl_ms={lit_rl:.1f} "
          f"literal_svf_ms={lit_svf:.1f} floor_rl_ms={fl_rl:.1f} floor_svf_ms={fl_svf:.1f} "
          f"device={dev.type}")


if __name__ == "__main__":
    main()
