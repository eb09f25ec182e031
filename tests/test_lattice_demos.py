"""The lattice tables and the projection of trajectories onto the lattice."""

from __future__ import annotations

import heapq

import numpy as np
import pytest

from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice
from offroad_data.latticegraph import graph, has_parallel_moves, moves, shortest_path
from offroad_data.projection import distance_to_polyline, project_to_lattice


def test_kinematic_lattice_follows_the_design_convention():
    lat = Lattice.kinematic()
    assert lat.offsets.shape == (8, 6, 2) and lat.next_orientation.shape == (8, 6)
    straight = lat.action_names.index("forward_straight")
    # Orientation k points k * 45 degrees counter-clockwise from (0, +1) on the picture.
    expected = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]
    assert [tuple(lat.offsets[k, straight]) for k in range(8)] == expected
    left = lat.action_names.index("forward_left")
    right = lat.action_names.index("forward_right")
    back = lat.action_names.index("backward_straight")
    for k in range(8):
        assert lat.next_orientation[k, left] == (k + 1) % 8
        assert lat.next_orientation[k, right] == (k - 1) % 8
        assert tuple(lat.offsets[k, back]) == tuple(-np.array(expected[k]))
        assert lat.next_orientation[k, back] == k
    assert lat.backward.tolist() == [False] * 3 + [True] * 3


def test_holonomic_lattice_is_one_orientation_and_8_moves():
    lat = Lattice.holonomic()
    assert lat.offsets.shape == (1, 8, 2)
    assert {tuple(o) for o in lat.offsets[0]} == {(dr, dc) for dr in (-1, 0, 1)
                                                  for dc in (-1, 0, 1) if (dr, dc) != (0, 0)}
    assert (lat.next_orientation == 0).all()


def test_lattice_round_trips_and_refuses_other_versions():
    lat = Lattice.kinematic()
    again = Lattice.from_dict(lat.to_dict())
    assert again.same_as(lat) and again.action_names == lat.action_names
    bad = lat.to_dict() | {"version": 99}
    with pytest.raises(ValueError, match="lattice version 99"):
        Lattice.from_dict(bad)
    assert not Lattice.holonomic().same_as(lat)


def test_feasibility_check_rejects_a_sideways_step():
    lat = Lattice.kinematic()
    assert lat.is_feasible([[10, 10, 2], [9, 10, 2], [8, 9, 3]])
    assert not lat.is_feasible([[10, 10, 2], [10, 11, 2]])  # sideways while heading up
    assert not lat.is_feasible([[10, 10, 2], [9, 10, 0]])  # a 90 degree turn in one step


def _dijkstra_cost(traj, shape, lat, weight=4.0, backward_penalty=20.0):
    """Reference: Dijkstra over the explicit state graph of the whole grid."""
    h, w = shape
    rr, cc = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    d = distance_to_polyline(np.stack([cc.ravel(), rr.ravel()], 1), traj).reshape(h, w)
    start = (int(traj[0, 1]), int(traj[0, 0]))
    goal = (int(traj[-1, 1]), int(traj[-1, 0]))
    dv = traj[min(len(traj) - 1, 3)] - traj[0]
    j0 = lat.heading_orientation(dv[1], dv[0])
    best = {(start[0], start[1], j0): 0.0}
    heap = [(0.0, start[0], start[1], j0)]
    while heap:
        cost, r, c, j = heapq.heappop(heap)
        if (r, c) == goal:
            return cost
        if cost > best.get((r, c, j), np.inf):
            continue
        for i in range(lat.n_actions):
            nr, nc, g = lat.step((r, c, j), i)
            if not (0 <= nr < h and 0 <= nc < w):
                continue
            step = np.hypot(*lat.offsets[j, i]) + (backward_penalty if lat.backward[i] else 0)
            new = cost + step + weight * d[nr, nc] ** 2
            if new < best.get((nr, nc, g), np.inf):
                best[(nr, nc, g)] = new
                heapq.heappush(heap, (new, nr, nc, g))
    return np.inf


def _path_cost(path, traj, lat, weight=4.0, backward_penalty=20.0):
    cost = 0.0
    for a, b in zip(path[:-1], path[1:], strict=True):
        i = next(i for i in range(lat.n_actions) if lat.step(tuple(a), i) == tuple(b))
        d = distance_to_polyline(np.array([[b[1] + 0.5, b[0] + 0.5]]), traj)[0]
        cost += np.hypot(*lat.offsets[a[2], i]) + (backward_penalty if lat.backward[i] else 0)
        cost += weight * d * d
    return cost


def _parallel_lattice() -> Lattice:
    """The kinematic lattice plus a seventh action that joins the same states as driving
    straight on, but counts as backward (so it costs the backward penalty more)."""
    k = Lattice.kinematic()
    straight = k.action_names.index("forward_straight")
    return Lattice("parallel", np.concatenate([k.offsets, k.offsets[:, [straight]]], 1),
                   np.concatenate([k.next_orientation, k.next_orientation[:, [straight]]], 1),
                   (*k.action_names, "straight_again"),
                   backward=np.append(k.backward, True))


def test_parallel_edges_count_at_their_cheapest():
    assert has_parallel_moves(_parallel_lattice())
    assert not has_parallel_moves(Lattice.kinematic())
    assert not has_parallel_moves(Lattice.holonomic())
    # 0 -> 1 by two parallel edges (5 and 1), 1 -> 2 by one (2): a summing graph says 8
    src, dst, w = np.array([0, 0, 1]), np.array([1, 1, 2]), np.array([5.0, 1.0, 2.0])
    states, cost = shortest_path(3, src, dst, w, 0, np.array([2]))
    assert states == [0, 1, 2] and cost == pytest.approx(3.0)


@pytest.mark.parametrize("kind", ["kinematic", "holonomic"])
def test_the_scene_graph_finds_what_shortest_path_finds(kind):
    """SceneGraph lays the moves out once; each search must give shortest_path's states and
    cost exactly, ties included (integer costs make many), with blocked moves and goals."""
    lat = getattr(Lattice, kind)()
    h, w, m = 24, 20, lat.n_orientations
    _, src, dst = moves(lat, h, w)
    rng = np.random.default_rng(7)
    found = 0
    for trial in range(12):
        cells = (rng.integers(1, 4, h * w) if trial % 2 else rng.uniform(0.5, 5, h * w))
        cells = cells.astype(float)
        cells[rng.random(h * w) < 0.08] = np.inf
        start = int((rng.integers(m) * h + h - 2) * w + rng.integers(w))
        cells[start % (h * w)] = 1.0
        goals = (np.arange(m) * h + 1) * w + int(rng.integers(w))
        cost = np.where(np.isfinite(cells[dst % (h * w)]), cells[src % (h * w)], np.inf) + 1e-12
        ok = np.isfinite(cost)
        want = shortest_path(m * h * w, src[ok], dst[ok], cost[ok], start, goals,
                             parallel=False)
        got = graph(lat, h, w).search(cost, start, goals)
        assert got == want
        found += want is not None
    assert found >= 6  # most searches reach their goal (the comparison is not all None)
    with pytest.raises(ValueError, match="parallel"):
        graph(_parallel_lattice(), h, w)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind", ["kinematic", "holonomic", "parallel"])
def test_projection_is_the_optimal_lattice_path(seed, kind):
    rng = np.random.default_rng(seed)
    lat = _parallel_lattice() if kind == "parallel" else getattr(Lattice, kind)()
    rows = np.linspace(17.5, 0.5, 40)
    cols = 9 + rng.uniform(1, 4) * np.sin(rows / rng.uniform(3, 6) + rng.uniform(0, 3))
    traj = np.stack([cols, rows], 1)
    path = project_to_lattice(traj, (18, 18), lat)
    assert lat.is_feasible(path)
    assert tuple(path[0, :2]) == (17, int(cols[0]))
    assert tuple(path[-1, :2]) == (0, int(cols[-1]))
    assert _path_cost(path, traj, lat) == pytest.approx(_dijkstra_cost(traj, (18, 18), lat))


def test_projection_follows_a_curve_within_a_cell():
    lat = Lattice.kinematic()
    rows = np.linspace(99.5, 0.5, 300)
    traj = np.stack([50 + 15 * np.sin(rows / 20), rows], 1)
    path = project_to_lattice(traj, (100, 100), lat)
    d = distance_to_polyline(path[:, [1, 0]] + 0.5, traj)
    assert d.mean() < 1.0 and d.max() < 1.5
    assert not lat.backward[[next(i for i in range(6) if lat.step(tuple(a), i) == tuple(b))
                             for a, b in zip(path[:-1], path[1:], strict=True)]].any()


def test_projection_refuses_a_trajectory_outside_the_grid():
    with pytest.raises(OffroadDataError, match="start .* is outside the 10 x 10 grid"):
        project_to_lattice(np.array([[5.0, 12.0], [5.0, 1.0]]), (10, 10), Lattice.kinematic())
