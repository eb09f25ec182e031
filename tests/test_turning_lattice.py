"""The turning-radius lattice: its motion primitives, the cells they sweep, and the planners
on it against brute force (value iteration, visitation and its gradient identity are in
test_planning.py, which runs every lattice)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_planning import brute_best_cost

from offroad_data.lattice import Lattice, hermite
from offroad_data.latticegraph import state_moves
from offroad_irl.latticepaths import best_path, sample_paths
from offroad_irl.planning import soft_value_iteration
from offroad_irl.visitation import state_visitation

R = 18.0  # 4.5 m at 0.25 m cells


def _chebyshev(a, b) -> int:
    return int(max(abs(a[0] - b[0]), abs(a[1] - b[1])))


@pytest.mark.parametrize("radius", [2.0, 8.0, R])
def test_primitives_respect_the_turning_radius(radius):
    lat = Lattice.turning(radius)
    assert lat.n_orientations == 16 and lat.n_actions == 3 and not lat.backward.any()
    for j in range(16):
        dx, dy = lat.offsets[j, 1, 1], -lat.offsets[j, 1, 0]
        assert np.arctan2(dy, dx) == pytest.approx(lat.headings[j])  # straight: its heading
        assert lat.next_orientation[j].tolist() == [(j - 1) % 16, j, (j + 1) % 16]
        for i, sign in ((0, -1), (2, 1)):
            h0, h1 = lat.headings[j], lat.headings[lat.next_orientation[j, i]]
            end = np.array([lat.offsets[j, i, 1], -lat.offsets[j, i, 0]], float)
            t0, t1 = (np.array([np.cos(a), np.sin(a)]) for a in (h0, h1))
            pts, kappa = hermite(end, t0, t1, n=2000)
            assert np.abs(kappa).max() <= 1.0 / radius + 1e-9  # never tighter than radius
            assert (sign * kappa >= -1e-9).all()  # one way round
            turn = abs(np.angle(np.exp(1j * (h1 - h0))))
            length = np.hypot(*np.diff(pts, axis=0).T).sum()
            assert length >= radius * turn - 1e-6  # a curve of curvature <= 1/R this long
    assert lat.sweeps


def test_swept_cells_chain_each_move_eight_connected():
    lat = Lattice.turning(R)
    for j in range(16):
        for i in range(3):
            chain = [(0, 0), *lat.swept[j][i], tuple(int(x) for x in lat.offsets[j, i])]
            assert len(set(chain)) == len(chain)
            assert all(_chebyshev(a, b) == 1 for a, b in zip(chain[:-1], chain[1:], strict=True))


def test_expand_and_the_dict_form():
    lat = Lattice.turning(R)
    state = (50, 10, 0)
    path = [state]
    for a in (2, 1, 1, 2, 0):
        state = lat.step(state, a)
        path.append(state)
    cells = lat.expand(np.array(path))
    assert all(_chebyshev(a, b) == 1 for a, b in zip(cells[:-1, :2], cells[1:, :2], strict=True))
    assert [tuple(c) for c in cells[[0, -1]]] == [path[0], path[-1]]
    with pytest.raises(ValueError, match="no move of the turning"):
        lat.expand(np.array([[0, 0, 0], [5, 5, 3]]))
    back = Lattice.from_dict(lat.to_dict())
    assert back.same_as(lat) and np.allclose(back.headings, lat.headings)
    assert not back.same_as(Lattice.kinematic())
    # the paper's lattice keeps its older dict form (datasets written before read the same)
    assert set(Lattice.kinematic().to_dict()) == {"name", "version", "offsets",
                                                  "next_orientation", "action_names", "backward"}
    assert lat.heading_orientation(-1.0, 2.0) == 1 and lat.heading_orientation(0, -1) == 8


def test_no_move_sweeps_off_the_grid():
    lat = Lattice.turning(8.0)
    h, w = 12, 12
    act, src, _ = state_moves(lat, h, w)
    n = lat.n_actions
    for a, s in zip(act, src, strict=True):
        r, c = s // w % h, s % w
        for dr, dc in lat.swept[a // n][a % n]:
            assert 0 <= r + dr < h and 0 <= c + dc < w


def test_best_path_on_the_turning_lattice_is_the_brute_force_optimum():
    """Dijkstra by hand over (row, col, orientation), a move costing -R of the cell it
    leaves and of every cell it sweeps."""
    lat = Lattice.turning(4.0)
    rng = np.random.default_rng(3)
    h, w = 24, 24
    rew = rng.uniform(-5.0, -2.5, (h, w))
    goal, start = (2, 18), (21, 4, 4)
    plan = best_path(torch.tensor(rew[None]), torch.tensor([start]), torch.tensor([goal]),
                     lat)[0]
    assert tuple(plan[-1, :2]) == goal and tuple(plan[0]) == start
    assert all(_chebyshev(a, b) == 1 for a, b in zip(plan[:-1, :2], plan[1:, :2], strict=True))
    best = brute_best_cost(lat, rew, start, goal)
    assert -sum(rew[r, c] for r, c, _ in plan[:-1]) == pytest.approx(best, abs=1e-9)


def test_sampled_paths_cover_the_cells_visitation_expects():
    """Paths drawn from the policy, expanded to every cell they cover: their mean visits
    match the visitation (states and swept cells) within sampling noise."""
    lat = Lattice.turning(4.0)
    rng = np.random.default_rng(4)
    reward = torch.tensor(rng.uniform(-3.0, -2.0, (1, 20, 20)))
    goal = torch.tensor([[1, 15]])
    start = torch.tensor([[18, 4, 4]])
    _, _, lp = soft_value_iteration(reward, goal, lat, n_iter=60)
    mu = state_visitation(lp, start, goal, lat, n_steps=60)[0].numpy()
    paths = sample_paths(lp, start, goal, lat, n=3000, max_steps=60,
                         generator=torch.Generator().manual_seed(0))[0]
    counts = np.zeros((20, 20))
    for p in paths:
        assert all(_chebyshev(a, b) == 1 for a, b in zip(p[:-1, :2], p[1:, :2], strict=True))
        np.add.at(counts, (p[:, 0], p[:, 1]), 1.0)
    counts /= len(paths)
    assert np.abs(counts - mu).max() < 0.06
    assert abs(counts.sum() - mu.sum()) < 0.02 * mu.sum()


def test_a_swept_table_of_the_wrong_shape_is_refused():
    k = Lattice.kinematic()
    for bad in ([[()] * 6] * 7, [[()] * 5] * 8, [[()] * 7] * 8):
        with pytest.raises(ValueError, match="swept must be 8 x 6"):
            Lattice("bad", k.offsets, k.next_orientation, k.action_names, swept=bad)


def test_demonstrations_are_projected_onto_the_turning_lattice(tmp_path):
    """A stored demonstration (one-cell moves) is no path of the turning lattice, so its
    likelihood under the turning planner can exceed 1 (NLL < 0: training diverges). Its
    projection is a path of that lattice: it starts in the scene's start state, ends at the
    goal, covers an 8-connected chain of cells, stays near the stored path, and its NLL
    -R(path) + V(start) is never negative (V is the log-sum over every path)."""
    from irl_scenes import write_block_dataset

    from offroad_irl.data import load_scenes
    from offroad_irl.maxentstep import planning_demos, start_states
    from offroad_irl.metrics import path_reward

    scenes = load_scenes([write_block_dataset(tmp_path / "b", n_train=8, n_test=0, seed=2)])
    lat = Lattice.turning(4.0)
    demos = planning_demos(scenes, lat)
    starts = start_states(scenes, lat)
    # any reward gives the projection NLL >= 0: a random one, and the one the learner drifts
    # to on the stored paths (cheap on their cells, dear elsewhere), for which theirs is < 0
    rng = np.random.default_rng(5)
    noise = torch.tensor(rng.uniform(-1.5, -0.5, (len(scenes), 32, 32)))
    onto = torch.full((len(scenes), 32, 32), -20.0, dtype=torch.float64)
    for k, p in enumerate(scenes.paths):
        onto[k, p[:, 0], p[:, 1]] = -0.1
    stored_nll = []
    for reward in (noise, onto):
        v, _, _ = soft_value_iteration(reward, torch.tensor(scenes.goal), lat, n_iter=150)
        for k, demo in enumerate(demos):
            assert demo is not None
            assert tuple(demo[0]) == tuple(starts[k])
            assert tuple(demo[-1, :2]) == tuple(scenes.goal[k])
            assert all(_chebyshev(a, b) == 1 for a, b in zip(demo[:-1, :2], demo[1:, :2],
                                                              strict=True))
            stored = scenes.paths[k][:, :2]
            gap = np.abs(demo[:, None, :2] - stored[None]).max(-1).min(1)  # Chebyshev, cells
            assert gap.max() <= 3
            v0 = float(v[k, starts[k, 2], starts[k, 0], starts[k, 1]])
            rew = reward[k].numpy()
            assert -path_reward(rew, demo[:-1]) + v0 >= -1e-6
            stored_nll.append(-path_reward(rew, scenes.paths[k][:-1]) + v0)
    assert min(stored_nll) < 0  # the failure the projection removes


def test_a_diverging_training_says_so(tmp_path):
    """NaN costs stop training with the step and the learning rate, not with 'cannot reach
    the goal'."""
    from irl_scenes import write_block_dataset

    from offroad_irl.errors import DivergedError
    from offroad_irl.train import train
    from offroad_irl.trainconfig import TrainConfig

    data = write_block_dataset(tmp_path / "b", n_train=5, n_test=0, seed=3)
    cfg = TrainConfig(batch_size=5, n_iter=60, n_steps=60, hidden=8, samples=2,
                      eval_every=1000, checkpoint_every=1000, iterations=5, lr=1e30)
    with pytest.raises(DivergedError, match=r"training diverged at step \d: .*lower train.lr"):
        train([data], tmp_path / "run", cfg, progress=False)
