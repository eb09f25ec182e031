"""RL ConvNet and Svf ConvNet against a dense brute force over an explicit transition table."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from offroad_data.lattice import Lattice
from offroad_irl.errors import PlanningError
from offroad_irl.latticepaths import best_path, sample_paths
from offroad_irl.planning import check_reachable, soft_value_iteration
from offroad_irl.visitation import state_visitation


def odd_lattice() -> Lattice:
    """A lattice with no structure to exploit: 3 orientations, 4 random moves each."""
    rng = np.random.default_rng(0)
    offsets = rng.integers(-2, 3, (3, 4, 2))
    offsets[offsets.sum(-1) == 0] = (1, 1)
    return Lattice("odd", offsets, rng.integers(0, 3, (3, 4)), tuple("abcd"))


LATTICES = {"kinematic": Lattice.kinematic(), "holonomic": Lattice.holonomic(),
            "odd": odd_lattice(), "turning": Lattice.turning(2.0)}


# ---- the brute force: states (orientation, row, col) numbered, successors in a table ----

def transition_table(lattice: Lattice, h: int, w: int) -> np.ndarray:
    """succ[state, action] = next state's number, or -1 where the move leaves the grid (its
    end or a cell it sweeps)."""
    m, n = lattice.next_orientation.shape
    succ = np.full((m * h * w, n), -1, np.int64)
    for j in range(m):
        for r in range(h):
            for c in range(w):
                for i in range(n):
                    r2, c2, j2 = lattice.step((r, c, j), i)
                    inside = all(0 <= r + dr < h and 0 <= c + dc < w
                                 for dr, dc in lattice.swept[j][i])
                    if 0 <= r2 < h and 0 <= c2 < w and inside:
                        succ[(j * h + r) * w + c, i] = (j2 * h + r2) * w + c2
    return succ


def swept_table(reward: np.ndarray, lattice: Lattice) -> np.ndarray:
    """swr[state, action]: the summed reward of the cells the move sweeps (0 where none or
    where it leaves the grid)."""
    h, w = reward.shape
    m, n = lattice.next_orientation.shape
    out = np.zeros((m * h * w, n))
    for j in range(m):
        for r in range(h):
            for c in range(w):
                for i in range(n):
                    cells = [(r + dr, c + dc) for dr, dc in lattice.swept[j][i]]
                    if all(0 <= a < h and 0 <= b < w for a, b in cells):
                        out[(j * h + r) * w + c, i] = sum(reward[a, b] for a, b in cells)
    return out


def _lse(x: np.ndarray, axis: int) -> np.ndarray:
    mx = x.max(axis, keepdims=True)
    safe = np.where(np.isfinite(mx), mx, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.exp(x - safe).sum(axis, keepdims=True)) + safe
    return np.squeeze(out, axis)


def brute_value_iteration(reward, goal, lattice, n_iter, discount):
    h, w = reward.shape
    m, n = lattice.next_orientation.shape
    succ = transition_table(lattice, h, w)
    r_state = np.tile(reward.ravel(), m)
    swr = swept_table(reward, lattice)
    goal_states = [(j * h + goal[0]) * w + goal[1] for j in range(m)]
    v = np.full(m * h * w, -np.inf)
    for _ in range(n_iter):
        v[goal_states] = 0.0
        v_ext = np.append(v, -np.inf)
        q = r_state[:, None] + swr + discount * v_ext[succ]
        v = _lse(q, 1)
    with np.errstate(invalid="ignore"):
        lp = np.where(np.isfinite(q) & np.isfinite(v)[:, None], q - v[:, None], -np.inf)
    shape = (m, h, w)
    return (v.reshape(shape), q.reshape(m, h, w, n).transpose(0, 3, 1, 2),
            lp.reshape(m, h, w, n).transpose(0, 3, 1, 2))


def brute_visitation(log_policy, start, goal, lattice, n_steps):
    """Visits of each state, and of the cells that moves sweep (under the orientation the
    move starts from), one explicit step at a time."""
    m, n, h, w = log_policy.shape
    succ = transition_table(lattice, h, w)
    pi = np.exp(log_policy.transpose(0, 2, 3, 1).reshape(m * h * w, n))
    d = np.zeros(m * h * w)
    d[(start[2] * h + start[0]) * w + start[1]] = 1.0
    goal_states = [(j * h + goal[0]) * w + goal[1] for j in range(m)]
    total = d.copy()
    swept = np.zeros((m, h, w))
    for _ in range(n_steps):
        d[goal_states] = 0.0
        new = np.zeros_like(d)
        for a in range(n):
            ok = succ[:, a] >= 0
            np.add.at(new, succ[ok, a], d[ok] * pi[ok, a])
            for state in np.flatnonzero(ok & (d > 0)):
                j, r, c = state // (h * w), state // w % h, state % w
                for dr, dc in lattice.swept[j][a]:
                    swept[j, r + dr, c + dc] += d[state] * pi[state, a]
        d = new
        total += d
    return total.reshape(m, h, w) + swept


def brute_best_cost(lattice: Lattice, rew: np.ndarray, start: tuple, goal: tuple) -> float:
    """Dijkstra by hand over (row, col, orientation): a move costs -R of the cell it leaves
    and of every cell it sweeps; none leaves the grid. The cost of the cheapest path."""
    import heapq

    h, w = rew.shape
    dist = {start: 0.0}
    heap = [(0.0, start)]
    while heap:
        d, s = heapq.heappop(heap)
        if d > dist[s]:
            continue
        if s[:2] == goal:
            return d
        for i in range(lattice.n_actions):
            r2, c2, o2 = lattice.step(s, i)
            cells = [(s[0] + dr, s[1] + dc) for dr, dc in lattice.swept[s[2]][i]]
            if not (0 <= r2 < h and 0 <= c2 < w
                    and all(0 <= a < h and 0 <= b < w for a, b in cells)):
                continue
            nd = d - rew[s[0], s[1]] - sum(rew[a, b] for a, b in cells)
            if nd < dist.get((r2, c2, o2), np.inf):
                dist[(r2, c2, o2)] = nd
                heapq.heappush(heap, (nd, (r2, c2, o2)))
    raise AssertionError(f"no path from {start} to {goal}")


def random_case(rng, h, w, lattice):
    reward = rng.uniform(-2.0, -0.2, (h, w))
    goal = (int(rng.integers(h)), int(rng.integers(w)))
    while True:
        start = (int(rng.integers(h)), int(rng.integers(w)), int(rng.integers(lattice.n_orientations)))
        if start[:2] != goal:
            return reward, goal, start


@pytest.mark.parametrize("name", sorted(LATTICES))
@pytest.mark.parametrize("n_iter,n_steps,discount", [(3, 2, 1.0), (12, 9, 1.0), (25, 30, 0.9)])
def test_value_iteration_and_visitation_match_brute_force(name, n_iter, n_steps, discount):
    lattice = LATTICES[name]
    rng = np.random.default_rng(n_iter * 7 + len(name))
    cases = [random_case(rng, 6, 7, lattice) for _ in range(3)]
    reward = torch.tensor(np.stack([c[0] for c in cases]))
    goal = torch.tensor([c[1] for c in cases])
    start = torch.tensor([c[2] for c in cases])
    v, q, lp = soft_value_iteration(reward, goal, lattice, n_iter=n_iter, discount=discount)
    assert v.dtype == torch.float64 and not torch.isnan(lp).any()
    for k, (rew, g, _) in enumerate(cases):
        bv, bq, blp = brute_value_iteration(rew, g, lattice, n_iter, discount)
        np.testing.assert_array_equal(np.isfinite(v[k].numpy()), np.isfinite(bv))
        np.testing.assert_allclose(v[k].numpy(), bv, atol=1e-6, rtol=0)
        np.testing.assert_allclose(q[k].numpy(), bq, atol=1e-6, rtol=0)
        np.testing.assert_allclose(lp[k].numpy(), blp, atol=1e-6, rtol=0)
    reachable = torch.isfinite(v[torch.arange(3), start[:, 2], start[:, 0], start[:, 1]])
    keep = torch.nonzero(reachable)[:, 0]
    if len(keep) == 0:
        return
    mu = state_visitation(lp[keep], start[keep], goal[keep], lattice, n_steps=n_steps,
                          per_orientation=True)
    for row, k in enumerate(keep.tolist()):
        ref = brute_visitation(lp[k].numpy(), cases[k][2], cases[k][1], lattice, n_steps)
        np.testing.assert_allclose(mu[row].numpy(), ref, atol=1e-6, rtol=0)
        most = 1 + max(len(cells) for r in lattice.swept for cells in r)  # cells per step
        assert mu[row].sum() <= (n_steps + 1) * most + 1e-9


def test_every_code_path_agrees():
    """The in-place and autograd value iterations; the structured and general visitation."""
    from offroad_irl import latticeindex as tables
    from offroad_irl import visitation

    assert tables.lattice_tables(LATTICES["kinematic"]).push_src is not None
    assert tables.lattice_tables(LATTICES["odd"]).push_src is None
    lattice = LATTICES["kinematic"]
    rng = np.random.default_rng(3)
    reward = torch.tensor(rng.uniform(-2.0, -0.5, (2, 9, 10)))
    goal = torch.tensor([[1, 8], [7, 0]])
    start = torch.tensor([[8, 1, 3], [0, 9, 5]])
    for discount in (1.0, 0.95):
        v, q, lp = soft_value_iteration(reward, goal, lattice, n_iter=40, discount=discount)
        va, qa, lpa = soft_value_iteration(reward.clone().requires_grad_(), goal, lattice,
                                           n_iter=40, discount=discount)
        torch.testing.assert_close(va.detach(), v, atol=1e-9, rtol=0)
        torch.testing.assert_close(lpa.detach(), lp, atol=1e-9, rtol=0)
    tab = tables.lattice_tables(lattice)
    mu = visitation._visitation_structured(lp, start, goal, tab, 30)
    mu_general = visitation._visitation_general(lp, start, goal, tab, 30)[0]
    torch.testing.assert_close(mu, mu_general, atol=1e-12, rtol=0)


def test_structured_lattice_whose_sources_do_not_wrap_round():
    """Each orientation turns into a fixed other one (not k + c mod M): visitation takes the
    general push and still matches the brute force."""
    from offroad_irl import latticeindex as tables

    offsets = np.array([[[1, 0], [0, 1]], [[-1, 0], [1, 1]], [[0, -1], [-1, -1]]])
    lattice = Lattice("swap", offsets, np.array([[1, 1], [0, 0], [2, 2]]), ("a", "b"))
    tab = tables.lattice_tables(lattice)
    assert tab.push_src is not None and tables.circulant(tab.push_src, 3) is None
    rng = np.random.default_rng(6)
    reward = torch.tensor(rng.uniform(-2.0, -0.5, (1, 7, 7)))
    goal = torch.tensor([[3, 3]])
    v, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=40)
    o, r, c = (int(x) for x in torch.nonzero(torch.isfinite(v[0]))[0])
    start = torch.tensor([[r, c, o]])
    mu = state_visitation(lp, start, goal, lattice, n_steps=20, per_orientation=True)
    ref = brute_visitation(lp[0].numpy(), (r, c, o), (3, 3), lattice, 20)
    np.testing.assert_allclose(mu[0].numpy(), ref, atol=1e-9, rtol=0)
    assert mu.sum() > 1.0


@pytest.mark.parametrize("name", sorted(LATTICES))
def test_policy_sums_to_one_wherever_the_goal_is_reachable(name):
    lattice = LATTICES[name]
    rng = np.random.default_rng(5)
    h, w = (9, 8) if not lattice.sweeps else (16, 16)  # turns need room
    reward = torch.tensor(rng.uniform(-1.5, 0.5, (2, h, w)), dtype=torch.float32)
    goal = torch.tensor([[4, 4], [0, 7]])
    v, q, lp = soft_value_iteration(reward, goal, lattice, n_iter=30)
    total = torch.exp(lp).sum(2)
    ok = torch.isfinite(v)
    assert ok.float().mean() > (0.5 if not lattice.sweeps else 0.1)
    # float32 log_policy = Q - V: V's last iteration (N - 1 logaddexps, + R, + the swept
    # reward) and Q (+ R, + the swept reward) round N + 3 times at magnitude |Q| (each <= eps
    # |Q| / 2), and the N exponentials and their sum add about 2N eps relative to 1
    eps, n = torch.finfo(lp.dtype).eps, lattice.n_actions
    q_max = float(q[torch.isfinite(q)].abs().max())
    tol = eps * ((n + 3) / 2 * q_max + 2 * n)
    torch.testing.assert_close(total[ok], torch.ones_like(total[ok]), atol=tol, rtol=0)
    assert (total[~ok] == 0).all() and (lp.permute(0, 1, 3, 4, 2)[~ok] == float("-inf")).all()
    assert not torch.isnan(lp).any() and not torch.isnan(v).any()


def test_float32_agrees_with_float64():
    lattice = LATTICES["kinematic"]
    rng = np.random.default_rng(2)
    r64 = torch.tensor(rng.uniform(-1.0, -0.1, (2, 20, 20)))
    goal = torch.tensor([[3, 15], [18, 2]])
    start = torch.tensor([[15, 4, 2], [1, 1, 6]])
    v64, _, lp64 = soft_value_iteration(r64, goal, lattice, n_iter=60)
    v32, _, lp32 = soft_value_iteration(r64.float(), goal, lattice, n_iter=60)
    fin = torch.isfinite(v64)
    # an iteration rounds V N times at magnitude |V| (N - 1 logaddexps and + R, each <= eps
    # |V| / 2) and does not amplify earlier errors (soft value iteration is non-expansive):
    # at most 60 (N + 1) / 2 eps max|V|, and the rewards' own rounding to float32 adds eps
    # max|V| / 2 along a path
    eps, n = torch.finfo(torch.float32).eps, lattice.n_actions
    v_max = float(v64[fin].abs().max())
    tol_v = eps * v_max * (60 * (n + 1) / 2 + 1)
    torch.testing.assert_close(v32[fin].double(), v64[fin], atol=tol_v, rtol=0)
    mu64 = state_visitation(lp64, start, goal, lattice, n_steps=50)
    mu32 = state_visitation(lp32, start, goal, lattice, n_steps=50)
    torch.testing.assert_close(mu32.double(), mu64, atol=_visits_tol(lp32, lp64, mu64, 50, n, 1),
                               rtol=0)


def _visits_tol(lp_a: torch.Tensor, lp_b: torch.Tensor, mu: torch.Tensor, n_steps: int,
                n: int, sides: int) -> float:
    """How far two visitations of the policies lp_a and lp_b (the same up to rounding) may lie
    apart: every policy entry is exp(lp), so its relative error is rho = |lp_a - lp_b|, and as
    visitation only adds and multiplies non-negative terms, t steps compound it to at most
    t rho of each visit (and each float32 step's products and sums of about N pushes, and the
    sum of the steps, add (N + 2) eps for each of the ``sides`` computed in float32)."""
    both = torch.isfinite(lp_a) & torch.isfinite(lp_b)
    rho = float((lp_a.double() - lp_b.double())[both].abs().max())
    rho += sides * (n + 2) * torch.finfo(torch.float32).eps
    return n_steps * rho * float(mu.max())


@pytest.mark.parametrize("name", sorted(LATTICES))
def test_visitation_is_the_gradient_of_the_soft_value(name):
    """MaxEnt identity: with V converged, E[visits of s] = dV(start)/dR(s) for s != goal."""
    lattice = LATTICES[name]
    rng = np.random.default_rng(11)
    h, w = (5, 6) if not lattice.sweeps else (12, 12)
    reward = torch.tensor(rng.uniform(-4.0, -3.0, (1, h, w)), requires_grad=True)
    goal = torch.tensor([[1, 4]])
    start = torch.tensor([[3, 1, 0]] if not lattice.sweeps else [[10, 3, 4]])
    v, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=80)
    v_more, _, _ = soft_value_iteration(reward.detach(), goal, lattice, n_iter=81)
    fin = torch.isfinite(v)
    assert (v_more[fin] - v[fin].detach()).abs().max() < 1e-12  # converged
    v[0, start[0, 2], start[0, 0], start[0, 1]].backward()
    mu = state_visitation(lp.detach(), start, goal, lattice, n_steps=120)
    assert abs(float(mu[0, 1, 4]) - 1.0) < 1e-9  # all mass arrives at the goal
    grad = reward.grad[0].numpy().copy()
    visits = mu[0].numpy().copy()
    grad[1, 4] = visits[1, 4] = 0.0
    np.testing.assert_allclose(visits, grad, atol=1e-9, rtol=0)
    assert visits[start[0, 0], start[0, 1]] >= 1.0


def test_push_and_pull_offsets_are_not_confused():
    """A one-row corridor heading east: values pull from the east, visitation pushes there."""
    lattice = LATTICES["kinematic"]
    reward = torch.full((1, 1, 8), -6.0, dtype=torch.float64)
    goal = torch.tensor([[0, 7]])
    start = torch.tensor([[0, 0, 0]])  # orientation 0 points along +col
    v, q, lp = soft_value_iteration(reward, goal, lattice, n_iter=40)
    fwd = lattice.action_names.index("forward_straight")
    # Q of driving straight from (1, 6) facing east reads V at the goal (1, 7): R + 0.
    assert float(q[0, 0, fwd, 0, 6]) == pytest.approx(-6.0, abs=1e-12)
    # one step east of the start is worth more than the start
    assert float(v[0, 0, 0, 1]) > float(v[0, 0, 0, 0])
    mu = state_visitation(lp, start, goal, lattice, n_steps=30)[0]
    np.testing.assert_allclose(mu[0].numpy(), np.ones(8), atol=1e-3)
    assert float(mu.sum()) == pytest.approx(8.0, abs=1e-2)


@pytest.mark.parametrize("grad", [False, True])
def test_walled_off_goal_gives_no_nan_and_a_clear_error(grad):
    """A ring of impassable cells (reward -inf) around the goal of the second scene."""
    lattice = LATTICES["kinematic"]
    reward = torch.full((2, 12, 12), -1.0, dtype=torch.float64)
    reward[1, 3:8, 3:8] = float("-inf")
    reward[1, 4:7, 4:7] = -1.0
    goal = torch.tensor([[5, 5], [5, 5]])
    v, q, lp = soft_value_iteration(reward.requires_grad_(grad), goal, lattice, n_iter=60)
    for x in (v, q, lp):
        assert not torch.isnan(x).any()
    assert torch.isinf(v[1, :, 0, 0]).all() and torch.isfinite(v[0, :, 0, 0]).all()
    assert (lp[1, :, :, 0, 0] == float("-inf")).all()
    start = torch.tensor([[0, 0, 0], [0, 0, 0]])
    with pytest.raises(PlanningError, match="scene 'far'.*cannot reach the goal"):
        check_reachable(v, start, scene_ids=["near", "far"])
    with pytest.raises(PlanningError, match="scene 'far'.*cannot reach the goal"):
        state_visitation(lp.detach(), start, goal, lattice, n_steps=10,
                         scene_ids=["near", "far"])
    # within the ring the goal is reachable and visitation stays inside it
    inside = torch.tensor([[0, 0, 0], [4, 4, 0]])
    check_reachable(v[:1], inside[:1])
    mu = state_visitation(lp.detach()[1:], inside[1:], goal[1:], lattice, n_steps=40)[0]
    assert float(mu[4:7, 4:7].sum()) == pytest.approx(float(mu.sum()))
    with pytest.raises(PlanningError, match="outside"):
        soft_value_iteration(reward.detach(), torch.tensor([[2, 2], [12, 0]]), lattice)


def test_too_few_iterations_is_a_clear_error():
    lattice = LATTICES["kinematic"]
    reward = torch.full((1, 10, 10), -1.0)
    v, _, _ = soft_value_iteration(reward, torch.tensor([[0, 0]]), lattice, n_iter=4)
    assert not torch.isnan(v).any()
    with pytest.raises(PlanningError, match="scene 0 of the batch.*raise the iterations"):
        check_reachable(v, torch.tensor([[9, 9, 0]]))


def test_sampled_paths_are_feasible_and_follow_the_policy():
    lattice = LATTICES["kinematic"]
    rng = np.random.default_rng(4)
    # cheaper than log(6) per step and long paths would outweigh short ones (MaxEnt)
    reward = torch.tensor(rng.uniform(-3.0, -2.0, (2, 12, 12)))
    goal = torch.tensor([[1, 10], [10, 1]])
    start = torch.tensor([[10, 1, 2], [1, 10, 4]])
    _, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=60)
    gen = torch.Generator().manual_seed(0)
    paths = sample_paths(lp, start, goal, lattice, n=400, max_steps=200, generator=gen)
    again = sample_paths(lp, start, goal, lattice, n=400, max_steps=200,
                         generator=torch.Generator().manual_seed(0))
    assert all(np.array_equal(a, b) for pa, pb in zip(paths, again, strict=True)
               for a, b in zip(pa, pb, strict=True))
    mu = state_visitation(lp, start, goal, lattice, n_steps=200)
    for k in range(2):
        assert all(lattice.is_feasible(p) for p in paths[k])
        assert all(tuple(p[0]) == tuple(start[k].tolist()) for p in paths[k])
        reached = np.mean([tuple(p[-1, :2]) == tuple(goal[k].tolist()) for p in paths[k]])
        assert reached > 0.95
        # Monte Carlo visitation agrees with the expected visitation
        counts = np.zeros((12, 12))
        for p in paths[k]:
            np.add.at(counts, (p[:, 0], p[:, 1]), 1.0)
        counts /= len(paths[k])
        assert np.abs(counts - mu[k].numpy()).max() < 0.2
        assert abs(counts.sum() - float(mu[k].sum())) < 0.1 * float(mu[k].sum())


def test_best_path_is_the_path_of_highest_reward():
    """best_path, which plans on the reward directly, matches a brute-force Dijkstra."""
    lattice = LATTICES["kinematic"]
    rng = np.random.default_rng(9)
    h, w = 9, 9
    rew = rng.uniform(-5.0, -2.5, (h, w))
    goal, start = (1, 7), (7, 1, 2)
    plan = best_path(torch.tensor(rew[None]), torch.tensor([start]), torch.tensor([goal]),
                     lattice)[0]
    assert lattice.is_feasible(plan) and tuple(plan[-1, :2]) == goal
    best = brute_best_cost(lattice, rew, start, goal)
    assert -sum(rew[r, c] for r, c, _ in plan[:-1]) == pytest.approx(best, abs=1e-9)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    lattice = LATTICES["kinematic"]
    rng = np.random.default_rng(1)
    reward = torch.tensor(rng.uniform(-1.0, -0.1, (3, 30, 30)), dtype=torch.float32)
    goal = torch.tensor([[2, 27], [27, 2], [15, 15]])
    start = torch.tensor([[27, 2, 1], [2, 27, 5], [1, 1, 7]])
    v, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=80)
    vc, _, lpc = soft_value_iteration(reward.cuda(), goal.cuda(), lattice, n_iter=80)
    fin = torch.isfinite(v)
    # each side within 80 (N + 1) / 2 eps max|V| of the exact values (test_float32_agrees_with_
    # float64): twice that apart
    eps, n = torch.finfo(torch.float32).eps, lattice.n_actions
    tol_v = 2 * 80 * (n + 1) / 2 * eps * float(v[fin].abs().max())
    torch.testing.assert_close(vc.cpu()[fin], v[fin], atol=tol_v, rtol=0)
    mu = state_visitation(lp, start, goal, lattice, n_steps=100)
    muc = state_visitation(lpc, start.cuda(), goal.cuda(), lattice, n_steps=100)
    torch.testing.assert_close(muc.cpu(), mu, atol=_visits_tol(lpc.cpu(), lp, mu, 100, n, 2),
                               rtol=0)


def test_a_discount_at_which_the_sentinel_would_look_reachable_is_refused():
    """At discount 0.5 or less the discounted sentinel of unreachable states rises above
    the threshold that marks them: refused instead of planning through them."""
    reward = torch.full((1, 6, 6), -1.0)
    with pytest.raises(PlanningError, match=r"discount must be in \(0.5, 1\]"):
        soft_value_iteration(reward, torch.tensor([[0, 0]]), LATTICES["kinematic"], discount=0.5)
    v, _, _ = soft_value_iteration(reward, torch.tensor([[0, 0]]), LATTICES["kinematic"],
                                   n_iter=3, discount=0.51)
    assert 0 < torch.isfinite(v).float().mean() < 1  # far states stay unreachable


# ---- move_reward "length": a move earns R(s) times its length in cells ----

def _lengths(lattice: Lattice) -> np.ndarray:
    """(M, N) each move's length in cells, from the lattice's offsets by hand."""
    m, n = lattice.next_orientation.shape
    return np.array([[float(np.hypot(*lattice.offsets[j, i])) for i in range(n)]
                     for j in range(m)])


def brute_value_iteration_by_length(reward, goal, lattice, n_iter):
    h, w = reward.shape
    m, n = lattice.next_orientation.shape
    succ = transition_table(lattice, h, w)
    ell = np.repeat(_lengths(lattice), h * w, axis=0)  # state numbers are j-major
    r_move = np.tile(reward.ravel(), m)[:, None] * ell
    goal_states = [(j * h + goal[0]) * w + goal[1] for j in range(m)]
    v = np.full(m * h * w, -np.inf)
    for _ in range(n_iter):
        v[goal_states] = 0.0
        q = r_move + np.append(v, -np.inf)[succ]
        v = _lse(q, 1)
    return v.reshape(m, h, w)


@pytest.mark.parametrize("name", ["kinematic", "holonomic", "odd"])
def test_length_weighted_value_iteration_matches_brute_force(name):
    lattice = LATTICES[name]
    rng = np.random.default_rng(5)
    cases = [random_case(rng, 6, 7, lattice) for _ in range(3)]
    reward = torch.tensor(np.stack([c[0] for c in cases]))
    goal = torch.tensor([c[1] for c in cases])
    v, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=14, move_reward="length")
    # with autograd the unfactored per-move code path runs: it must agree too
    v_grad, _, lp_grad = soft_value_iteration(reward.clone().requires_grad_(True), goal,
                                              lattice, n_iter=14, move_reward="length")
    plain, _, _ = soft_value_iteration(reward, goal, lattice, n_iter=14)
    for k, (rew, g, _) in enumerate(cases):
        ref = brute_value_iteration_by_length(rew, g, lattice, 14)
        for got in (v[k], v_grad[k].detach()):
            np.testing.assert_array_equal(np.isfinite(got.numpy()), np.isfinite(ref))
            np.testing.assert_allclose(got.numpy(), ref, atol=1e-6, rtol=0)
    np.testing.assert_allclose(lp.numpy(), lp_grad.detach().numpy(), atol=1e-9, rtol=0)
    fin = torch.isfinite(plain) & (plain != 0)
    assert (v[fin] < plain[fin]).any()  # diagonal moves pay more: values differ
    with pytest.raises(PlanningError, match="move_reward must be one of"):
        soft_value_iteration(reward, goal, lattice, n_iter=3, move_reward="metre")
    with pytest.raises(PlanningError, match="sweep"):
        soft_value_iteration(reward, goal, LATTICES["turning"], n_iter=3, move_reward="length")


@pytest.mark.parametrize("name", ["kinematic", "holonomic"])
def test_length_weighted_visitation_is_the_gradient_of_the_soft_value(name):
    """The MaxEnt identity with rewards per cell of length: dV(start)/dR(s) is the expected
    number of visits of s times the expected length of the move made from it, which is what
    training's policy_visitation returns."""
    from offroad_irl.maxentstep import Batch, policy_visitation
    from offroad_irl.trainconfig import TrainConfig

    lattice = LATTICES[name]
    rng = np.random.default_rng(12)
    h, w = 5, 6
    reward = torch.tensor(rng.uniform(-4.0, -3.0, (1, h, w)), requires_grad=True)
    goal = torch.tensor([[1, 4]])
    start = torch.tensor([[3, 1, 0]])
    v, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=80, move_reward="length")
    v[0, 0, 3, 1].backward()
    batch = Batch(["s"], None, start, goal, None, None, None)
    cfg = TrainConfig(move_reward="length", n_steps=120)
    mu = policy_visitation(lp.detach(), batch, lattice, cfg)
    grad = reward.grad[0].numpy().copy()
    visits = mu[0].numpy().copy()
    grad[1, 4] = visits[1, 4] = 0.0
    np.testing.assert_allclose(visits, grad, atol=1e-9, rtol=0)
    assert visits[3, 1] >= 1.0  # the start's move is at least one cell long


def test_length_weighted_expert_visits_and_best_path():
    from offroad_irl.metrics import expert_visitation

    path = np.array([[4, 1, 2], [3, 1, 2], [2, 2, 1], [1, 3, 1]])
    mu = expert_visitation(path, (5, 5), weighted=True)
    assert mu[4, 1] == 1.0 and mu[3, 1] == pytest.approx(2 ** 0.5)
    assert mu[2, 2] == pytest.approx(2 ** 0.5) and mu[1, 3] == 0.0
    # best_path by length against a brute-force Dijkstra whose moves cost -R x length
    import heapq

    lattice = LATTICES["kinematic"]
    rng = np.random.default_rng(3)
    rew = rng.uniform(-5.0, -2.5, (9, 9))
    start, goal = (7, 1, 2), (1, 7)
    ell = _lengths(lattice)
    dist, heap, best = {start: 0.0}, [(0.0, start)], None
    while heap:
        d, s = heapq.heappop(heap)
        if d > dist[s]:
            continue
        if s[:2] == goal:
            best = d
            break
        for i in range(lattice.n_actions):
            r2, c2, o2 = lattice.step(s, i)
            if 0 <= r2 < 9 and 0 <= c2 < 9:
                nd = d - rew[s[0], s[1]] * ell[s[2], i]
                if nd < dist.get((r2, c2, o2), np.inf):
                    dist[(r2, c2, o2)] = nd
                    heapq.heappush(heap, (nd, (r2, c2, o2)))
    plan = best_path(torch.tensor(rew[None]), torch.tensor([start]), torch.tensor([goal]),
                     lattice, "length")[0]
    assert lattice.is_feasible(plan) and tuple(plan[-1, :2]) == goal
    got = -sum(rew[a[0], a[1]] * np.hypot(*(b[:2] - a[:2]))
               for a, b in zip(plan[:-1], plan[1:], strict=True))
    assert got == pytest.approx(best, abs=1e-9)


# ---- the kernels against those they replaced (tests/planning_reference.py) ----

@pytest.mark.parametrize("name", ["kinematic", "holonomic", "odd"])
@pytest.mark.parametrize("move_reward", ["state", "length"])
@pytest.mark.parametrize("discount", [1.0, 0.97])
def test_the_kernels_agree_with_the_previous_ones(name, move_reward, discount):
    """float32 at the study's size (100 x 100, K = 150) with walls of -inf reward: the
    in-place kernels give the V of the kernels of 02421cb to 1e-5 relative. Both sum the same
    terms in another order: each of the 150 iterations rounds a logsumexp of at most 8 terms
    (a few eps32 = 1.2e-7 each), so the two drift apart by well under 150 x 8 x eps32 = 1.4e-4
    in the worst case and by a random walk of about sqrt(150) x 8 eps32 = 1.2e-5 in practice,
    relative to |V|; 1e-5 is the issue's bar, checked here, and |V| >= 1 (V sums rewards of
    magnitude >= 0.5 over at least two cells away from the goal)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from planning_reference import reference_value_iteration

    lattice = LATTICES[name]
    gen = torch.Generator().manual_seed(5)
    reward = -(0.5 + 2.0 * torch.rand(3, 100, 100, generator=gen))
    reward[1, 40:60, 30] = float("-inf")  # a wall with a gap
    reward[2, :, 50] = -30.0  # a dear band
    goal = torch.tensor([[4, 95], [50, 50], [95, 3]])
    v, _, _ = soft_value_iteration(reward, goal, lattice, n_iter=150, discount=discount,
                                   move_reward=move_reward)
    v_ref, _ = reference_value_iteration(reward, goal, lattice, 150, discount, move_reward)
    v_ref = torch.where(v_ref < -1e29, float("-inf"), v_ref)
    assert torch.equal(torch.isfinite(v), torch.isfinite(v_ref))
    fin = torch.isfinite(v)
    assert fin.float().mean() > 0.5  # most states reach their goal: the check has content
    rel = ((v[fin] - v_ref[fin]).abs() / v_ref[fin].abs().clamp(min=1.0)).max()
    assert rel < 1e-5, float(rel)


@pytest.mark.parametrize("name", ["kinematic", "holonomic", "odd"])
def test_length_rewards_with_impassable_cells_give_no_nan(name):
    """A wall of -inf reward: a straight move's extra length reward is 0, not 0 x -inf."""
    reward = -torch.ones(2, 20, 20, dtype=torch.float64)
    reward[:, 5:15, 10] = float("-inf")
    goal = torch.tensor([[2, 2], [18, 17]])
    for r in (reward, reward.clone().requires_grad_()):
        v, q, lp = soft_value_iteration(r, goal, LATTICES[name], n_iter=60, move_reward="length")
        assert not (torch.isnan(v).any() or torch.isnan(q).any() or torch.isnan(lp).any())
        assert torch.isinf(v[:, :, 5:15, 10]).all()  # the wall's cells reach nothing
        assert torch.isfinite(v[:, :, 0, 0]).all()


@pytest.mark.parametrize("name", ["kinematic", "holonomic", "odd"])
def test_visitation_agrees_with_the_previous_kernels(name):
    """float32, 100 x 100, T = 120, from a policy of the study's size: the visits per
    orientation of the new pushes equal those of the kernels of 02421cb to 1e-5 of the
    largest visit count. Both add the same products in another order; a visit count is a
    sum of at most T + 1 = 121 layers, each a sum of at most 8 products, so the rounding
    differs by under 121 x 8 x eps32 = 1.2e-4 of it in the worst case, and about
    sqrt(121 x 8) x eps32 = 4e-6 typically (relative to the largest count, which bounds
    every term)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from planning_reference import reference_visitation

    lattice = LATTICES[name]
    m = lattice.n_orientations
    gen = torch.Generator().manual_seed(6)
    reward = -(0.5 + 2.0 * torch.rand(3, 100, 100, generator=gen))
    reward[1, 40:60, 30] = float("-inf")
    goal = torch.tensor([[4, 95], [50, 50], [95, 3]])
    start = torch.tensor([[95, 5, 2 % m], [50, 10, 0], [97, 3, 1 % m]])  # the last at the goal's side
    _, _, lp = soft_value_iteration(reward, goal, lattice, n_iter=150)
    mu = state_visitation(lp, start, goal, lattice, n_steps=120, per_orientation=True)
    ref = reference_visitation(lp, start, goal, lattice, 120)
    assert mu.shape == ref.shape
    scale = ref.abs().amax(dim=(1, 2, 3), keepdim=True)
    assert float(((mu - ref).abs() / scale).max()) < 1e-5
    # the goal's visits: what arrives there, the same in both
    bi = torch.arange(3)
    assert torch.allclose(mu.sum(1)[bi, goal[:, 0], goal[:, 1]],
                          ref.sum(1)[bi, goal[:, 0], goal[:, 1]], rtol=1e-5)


# ---- stopping once V stops changing (tolerance) ----

EARLY_CASES = [("kinematic", "state", 1.0), ("kinematic", "length", 1.0),
               ("kinematic", "state", 0.9), ("holonomic", "state", 1.0),
               ("holonomic", "length", 0.95), ("odd", "state", 1.0), ("turning", "state", 1.0),
               ("turning", "state", 0.9)]


def _early_case(dtype=torch.float32):
    """Costs above log 8 (the most moves a state has on these lattices): the soft value
    converges (with cheaper cells the sum over ever longer paths grows without bound)."""
    gen = torch.Generator().manual_seed(11)
    reward = -(2.5 + 2.0 * torch.rand(3, 24, 26, generator=gen)).to(dtype)
    reward[1, 5:20, 12] = float("-inf")  # a wall: some states never reach the goal
    return reward, torch.tensor([[2, 23], [12, 20], [21, 1]])


@pytest.mark.parametrize("name,move_reward,discount", EARLY_CASES)
def test_stopping_at_a_fixed_point_changes_nothing(name, move_reward, discount):
    """At tolerance 0 value iteration stops once an iteration leaves V unchanged bit for bit,
    and V, Q and the log-policy are those of all n_iter iterations bit for bit (every path:
    the grid's, the factored lattice's, the general and the swept one)."""
    reward, goal = _early_case()
    lattice = LATTICES[name]
    stats: dict = {}
    early = soft_value_iteration(reward, goal, lattice, n_iter=400, discount=discount,
                                 move_reward=move_reward, stats=stats)
    full = soft_value_iteration(reward, goal, lattice, n_iter=400, discount=discount,
                                move_reward=move_reward, tolerance=None)
    # on a 24 x 26 window every path that still counts is a few dozen moves long
    assert stats["iterations"] < 400
    for a, b in zip(early, full, strict=True):
        assert torch.equal(a, b)
    fin = torch.isfinite(full[0])
    assert 0.3 < fin.float().mean() < 1.0  # reached and unreached states both present


@pytest.mark.parametrize("name", ["kinematic", "holonomic"])
def test_a_tolerance_stops_where_an_iteration_moves_v_that_little(name):
    """tolerance t > 0: the iterations reported are the first checked k at which iteration k
    changed no value by more than t (so V after k - 1 and after k differ by at most t), and
    a negative tolerance always runs n_iter."""
    reward, goal = _early_case(torch.float64)
    lattice = LATTICES[name]
    exact: dict = {}
    soft_value_iteration(reward, goal, lattice, n_iter=400, stats=exact)
    for tol in (1e-3, 1e-6):
        stats: dict = {}
        v, _, _ = soft_value_iteration(reward, goal, lattice, n_iter=400, tolerance=tol,
                                       stats=stats)
        k = stats["iterations"]
        assert k <= exact["iterations"]
        before, _, _ = soft_value_iteration(reward, goal, lattice, n_iter=k - 1, tolerance=None)
        fin = torch.isfinite(v)
        assert torch.equal(fin, torch.isfinite(before))
        assert float((v[fin] - before[fin]).abs().max()) <= tol
        earlier, _, _ = soft_value_iteration(reward, goal, lattice, n_iter=k - 4, tolerance=None)
        prior, _, _ = soft_value_iteration(reward, goal, lattice, n_iter=k - 5, tolerance=None)
        moved = (earlier - prior)[torch.isfinite(earlier) & torch.isfinite(prior)].abs().max()
        assert not torch.equal(torch.isfinite(earlier), torch.isfinite(prior)) or moved > tol
    stats = {}
    soft_value_iteration(reward, goal, lattice, n_iter=400, tolerance=-1.0, stats=stats)
    assert stats["iterations"] == 400
    with pytest.raises(PlanningError, match="tolerance"):
        soft_value_iteration(reward, goal, lattice, n_iter=5, tolerance=float("nan"))
