"""The simulator's hidden true cost and the line its driver chooses by it."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from offroad_data.dataset.labels import decode_cost, encode_cost
from offroad_data.sim.config import SimConfig
from offroad_data.sim.cost import LINE_DD, cheapest_line, driver_line, near_pit, true_cost
from offroad_data.sim.world import World


def _world(seed: int = 4, scenario: str = "flat-road", length: float = 300.0, **driver):
    cfg = SimConfig.from_dict({"seed": seed, "scenario": scenario, "driver": driver})
    return World(cfg, length)


def test_cheapest_line_is_the_brute_force_optimum():
    """Every line of 6 rows over 4 columns with moves of at most one column, enumerated."""
    rng = np.random.default_rng(0)
    for trial in range(20):
        cost = rng.uniform(0, 5, size=(6, 4)).round(1)
        step = np.array([0.7, 0.0, 0.7]) if trial % 2 else np.array([2.0, 0.3, 1.1])
        best = np.inf
        for cols in itertools.product(range(4), repeat=6):
            moves = np.diff(cols)
            if np.abs(moves).max(initial=0) > 1:
                continue
            total = cost[np.arange(6), cols].sum() + step[moves + 1].sum()
            best = min(best, total)
        got = cheapest_line(cost, step)
        assert np.abs(np.diff(got)).max() <= 1
        total = cost[np.arange(6), got].sum() + step[np.diff(got) + 1].sum()
        assert total == pytest.approx(best, abs=1e-9)


def test_true_cost_by_place():
    """Road centre 1, road edge 1 + centre_weight, shoulder and beyond their costs, pit and
    obstacle cells dearer than all of them."""
    w = _world(seed=5, scenario="negative-obstacles", length=400.0)
    dr, road = w.config.driver, w.road
    s = np.arange(20.0, 300.0, 7.0)
    cx, cy, h = road.at(s)
    hw = road.half_width_at(s)
    nx, ny = -np.sin(h), np.cos(h)

    def at(d):
        x, y = cx + nx * d, cy + ny * d
        return true_cost(w, x, y), near_pit(w, x, y)

    for d, want in ((0.0, 1.0), (0.999 * hw, 1.0 + 0.998 * dr.centre_weight),
                    (hw + 0.5 * w.config.road.shoulder, dr.shoulder_cost),
                    (hw + w.config.road.shoulder + 3.0, dr.offroad_cost)):
        c, pit = at(d)
        np.testing.assert_allclose(c[~pit], want, rtol=2e-3)
        np.testing.assert_allclose(c[pit], want + dr.pit_cost, rtol=2e-3)
    for p in w.pits[:5]:
        assert true_cost(w, np.array([p.x]), np.array([p.y]))[0] >= dr.pit_cost + 1.0
    c = true_cost(w, cx, cy, positive=np.ones(len(s), bool))
    assert (c >= dr.obstacle_cost).all()


def test_the_truth_grid_holds_the_true_cost(drive_ros1):
    grids = drive_ros1.grids()
    dr = drive_ros1.config.driver
    cost = grids["true_cost"]
    assert cost.dtype == np.float32 and cost.shape == grids["road"].shape
    neg, pos, road = (grids[k] == 1 for k in ("negative_obstacles", "positive_obstacles", "road"))
    assert (cost[neg] >= dr.pit_cost + 1.0).all()
    assert (cost[pos] >= dr.obstacle_cost).all()
    plain = road & ~neg & (cost < dr.pit_cost)
    assert plain.sum() > 1000
    assert (cost[plain] >= 1.0).all() and (cost[plain] <= 1.0 + dr.centre_weight + 1e-4).all()


def test_cost_label_keeps_the_order_and_the_value():
    c = np.array([1.0, 1.01, 1.5, 2.0, 4.0, 10.0, 101.0, 200.0, 1e5])
    q = encode_cost(c)
    assert q.dtype == np.uint8 and (q >= 1).all() and (np.diff(q.astype(int)) >= 0).all()
    # half a step of 1/40 in ln c: exp(1/80) - 1 = 0.0126
    np.testing.assert_allclose(decode_cost(q)[:-1], c[:-1], rtol=0.013)
    assert q[-1] == 255 and np.isnan(decode_cost(np.array([0])))[0]


def test_the_driver_holds_the_centre_without_a_preference_and_leans_consistently():
    plain = _world(preference_bias=0.0, preference_noise=0.0)
    s, d = driver_line(plain)
    assert np.abs(d).max() < LINE_DD / 2  # a flat road: the centre is cheapest
    leans = []
    for seed in (1, 2, 3):
        w = _world(seed=seed, preference_bias=0.4, preference_noise=0.0)
        s, d = driver_line(w)
        inner = d[20:-20]
        assert np.ptp(inner) <= LINE_DD + 1e-9  # one lean over the whole drive
        assert np.abs(inner).max() <= 0.4 + LINE_DD
        leans.append(float(np.median(inner)))
    assert np.ptp(leans) > 0.1  # drives differ by their lean
    w = _world(seed=1, preference_bias=0.4, preference_noise=0.2)
    s, d = driver_line(w)
    assert np.abs(d[20:-20]).max() <= 0.6 + LINE_DD  # bounded


def test_the_driver_line_clears_pits_where_the_road_lets_it():
    """On a drive with pits the line keeps its centre out of every grown pit except where the
    body (rear overhang to front axle) has to cross a sample of the road that no offset
    within reach of the road and shoulder clears; it costs less than the centreline and
    moves sideways gently."""
    w = _world(seed=203, scenario="negative-obstacles", length=500.0)
    cfg = w.config
    s, d = driver_line(w)
    cx, cy, h = w.road.at(s)
    x, y = cx - np.sin(h) * d, cy + np.cos(h) * d
    inside = near_pit(w, x, y) & (s > 0) & (s < 450)
    assert w.pits and inside.sum() < 0.02 * (s > 0).sum()
    offsets = np.arange(-40, 41) * LINE_DD

    def blocked(k: int) -> bool:
        reach = w.road.half_width_at(s[k]) + cfg.road.shoulder - 0.5 * cfg.vehicle.width
        ok = np.abs(offsets) <= reach
        clear = ~near_pit(w, cx[k] - np.sin(h[k]) * offsets, cy[k] + np.cos(h[k]) * offsets)
        return not (clear & ok).any()

    ahead = int(np.ceil(cfg.vehicle.wheelbase / 0.5))
    for k in np.flatnonzero(inside):
        assert any(blocked(j) for j in range(k - 1, k + ahead + 1)), \
            f"the line enters a pit at s = {s[k]:.1f} m"
    line = true_cost(w, x, y).sum()
    centre = true_cost(w, cx, cy).sum()
    assert line < centre
    assert np.abs(np.diff(d)).max() <= cfg.driver.max_lateral_slope * 0.5 + 1e-9
