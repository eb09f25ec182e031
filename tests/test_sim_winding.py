"""The winding world (``[road] shape = "winding"``, experiments/winding-world.toml): the trail's
bends, the driver's curvature-bounded line (against a brute force), and the expert on it
(on the road, out of the pits, within its steering limit)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from conftest import REPO
from offroad_data.config import read_toml
from offroad_data.errors import OffroadDataError
from offroad_data.sim.config import SimConfig
from offroad_data.sim.cost import LINE_DS, bounded_line, driver_line, line_curvature
from offroad_data.sim.road import make_road
from offroad_data.sim.vehicle import drive, wheel_tracks
from offroad_data.sim.world import World

WORLD = read_toml(REPO / "experiments" / "winding-world.toml")


def _config(seed: int, scenario: str = "negative-obstacles", **top) -> SimConfig:
    doc = json.loads(json.dumps(WORLD))
    doc.update(seed=seed, scenario=scenario, **top)
    return SimConfig.from_dict(doc)


def test_the_trail_bends_as_configured():
    """Curvature within 1 / bend_radius_min, bends of 8-20 m radius in both directions
    (S-bends), the heading within max_heading_swing_deg of its start, and nothing of that
    in the gentle road."""
    for seed in (1, 2, 3):
        cfg = _config(seed)
        road = make_road(cfg, 600.0)
        kappa = np.gradient(np.unwrap(road.heading), road.s)
        # the heading is integrated by the midpoint rule and differentiated back by central
        # differences: exact on the straights and holds, within one step's change of
        # curvature (1/8 m over the 3 m transition, 0.5 m steps: 0.02 / m) on the ramps
        assert np.abs(kappa).max() <= 1 / cfg.road.bend_radius_min + 0.021
        held = np.abs(kappa) > 1 / cfg.road.bend_radius_max - 1e-6
        assert held.mean() > 0.2  # much of the trail is in bends
        assert (kappa > 0.04).any() and (kappa < -0.04).any()
        swing = np.unwrap(road.heading) - np.unwrap(road.heading)[0]
        assert np.abs(swing).max() <= np.radians(cfg.road.max_heading_swing_deg) + 1e-9
        gentle = make_road(SimConfig(seed=seed), 600.0)
        assert np.abs(np.gradient(np.unwrap(gentle.heading), gentle.s)).max() < 1 / 30


def _rows_of(knots: np.ndarray, every: int) -> np.ndarray:
    """The offset index of every row of a line through knots (indices) ``every`` rows apart."""
    frac = np.arange(every) / every
    return np.concatenate([np.rint(knots[k] + (knots[k + 1] - knots[k]) * frac)
                           for k in range(len(knots) - 1)] + [[knots[-1]]]).astype(int)


def _line_total(cost: np.ndarray, d: np.ndarray, rows: np.ndarray, every: int,
                smooth: float) -> float:
    h = every * LINE_DS
    knots = d[rows[::every]]
    return float(cost[np.arange(len(rows)), rows].sum()
                 + (smooth * (np.diff(knots) / h) ** 2 * h).sum())


def test_the_bounded_line_is_the_brute_force_optimum():
    """Every line of 4 knots over 7 offsets, enumerated: the one bounded_line returns is the
    cheapest of those that keep the slope and curvature bounds, and keeps them."""
    rng = np.random.default_rng(0)
    d = np.arange(-3, 4) * 0.1
    for trial in range(24):
        every = 2 if trial % 2 else 3
        n_k = 4
        n_s = (n_k - 1) * every + 1
        cost = rng.uniform(0, 5, size=(n_s, len(d))).round(1)
        kappa = rng.uniform(-0.1, 0.1, n_s)
        bound, max_slope, smooth = 0.15 + 0.1 * (trial % 3), 0.3, 2.0
        h = every * LINE_DS
        best = np.inf
        for ks in itertools.product(range(len(d)), repeat=n_k):
            ks = np.array(ks)
            if np.abs(np.diff(d[ks]) / h).max() > max_slope + 1e-9:
                continue
            rows = _rows_of(ks, every)
            if np.abs(line_curvature(d[rows], every, kappa)).max() > bound:
                continue
            best = min(best, _line_total(cost, d, rows, every, smooth))
        got = bounded_line(cost, d, every, kappa, bound, max_slope, smooth)
        rows = np.rint((got - d[0]) / 0.1).astype(int)
        assert np.abs(line_curvature(got, every, kappa)).max() <= bound + 1e-9
        assert np.abs(np.diff(got[::every]) / h).max() <= max_slope + 1e-9
        # both totals are float64 sums of some twenty terms below 50 (rounding about 1e-14);
        # 1e-9 only lets two lines of equal cost summed in another order count as equal
        assert _line_total(cost, d, rows, every, smooth) == pytest.approx(best, abs=1e-9)


def test_the_expert_on_the_winding_trail():
    """On a 60 s pitted drive: the body never in a pit (every pit leaves a way round), the
    centre never beyond the shoulder, the steering within its limit, and the line's
    curvature bound binding somewhere (the turning radius shapes the line)."""
    cfg = _config(7, duration=60.0)
    w = World(cfg, 400.0)
    tr = drive(w, 60.0, 0.01)
    wheels = wheel_tracks(tr, cfg).reshape(-1, 2)
    assert w.pits
    assert not w.negative_mask(wheels[:, 0], wheels[:, 1]).any()
    _, d, hw = w.road.locate(tr.position[:, 0], tr.position[:, 1])
    assert (np.abs(d) - hw).max() <= cfg.road.shoulder
    assert np.abs(tr.steer).max() <= np.radians(cfg.vehicle.max_steer_deg) + 1e-12
    s, line = driver_line(w)
    every = int(round(cfg.driver.line_knot_spacing / LINE_DS))
    kappa = w.road.curvature_at(s)
    bound = (cfg.driver.line_curvature_share * np.tan(np.radians(cfg.vehicle.max_steer_deg))
             / cfg.vehicle.wheelbase)
    curv = np.abs(line_curvature(line, every, kappa))
    assert curv.max() <= bound + 1e-9
    assert (curv > bound - 0.025).any()  # within one step of the knots' offsets (0.1 m / 4 m2)


def test_bad_winding_keys():
    with pytest.raises(OffroadDataError, match="road.shape"):
        SimConfig.from_dict({"road": {"shape": "twisty"}})
    with pytest.raises(OffroadDataError, match="bend_radius_max"):
        SimConfig.from_dict({"road": {"bend_radius_min": 20.0, "bend_radius_max": 10.0}})
    with pytest.raises(OffroadDataError, match="line_knot_spacing"):
        SimConfig.from_dict({"driver": {"line_knot_spacing": 0.7}})


def test_the_kinematics_study_runs_on_the_winding_world():
    """experiments/kinematics.toml's [simulate] is experiments/winding-world.toml."""
    from offroad_irl.study import load_study

    doc = load_study(REPO / "experiments" / "kinematics.toml", quick=False)
    assert doc["simulate"] == WORLD
