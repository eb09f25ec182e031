"""The procedural world: determinism, seamless tiles, road and pit geometry, config."""

from __future__ import annotations

import numpy as np
import pytest

from offroad_data.errors import OffroadDataError
from offroad_data.sim.config import SimConfig
from offroad_data.sim.mesh import TILE, SceneCache, terrain_tile
from offroad_data.sim.noise import value_noise
from offroad_data.sim.world import World


def test_value_noise_is_deterministic_bounded_and_continuous():
    x = np.linspace(-50, 50, 20001)
    a = value_noise(x, np.full_like(x, 3.3), wavelength=2.0, seed=4)
    b = value_noise(x, np.full_like(x, 3.3), wavelength=2.0, seed=4)
    assert np.array_equal(a, b)
    assert np.abs(a).max() <= 1.0
    # Continuous: a step of 5 mm never jumps by more than the slope allows.
    assert np.abs(np.diff(a)).max() < 0.02
    assert not np.array_equal(a, value_noise(x, np.full_like(x, 3.3), wavelength=2.0, seed=5))


def test_road_curvature_and_width_within_the_config():
    cfg = SimConfig(seed=11)
    world = World(cfg, 400)
    road = world.road
    kappa = np.diff(np.unwrap(road.heading)) / np.diff(road.s)
    assert np.abs(kappa).max() <= 1.0 / cfg.road.min_curve_radius
    assert road.half_width.min() >= cfg.road.width_min / 2 - 1e-9
    assert road.half_width.max() <= cfg.road.width_max / 2 + 1e-9
    s, d, _ = road.locate(road.xy[:, 0], road.xy[:, 1])
    assert np.allclose(s, road.s, atol=1e-6) and np.allclose(d, 0, atol=1e-6)


def test_scenarios_place_pits_where_they_say():
    flat = World(SimConfig(scenario="flat-road"), 300)
    assert flat.pits == []
    neg = World(SimConfig(scenario="negative-obstacles"), 300)
    mixed = World(SimConfig(scenario="mixed"), 300)
    assert len(neg.pits) >= 10
    L = mixed.config.pits.stretch_length
    for pit in mixed.pits:
        assert int(pit.s // L) % 2 == 1  # odd stretches carry pits, even ones are flat
    for pit in neg.pits:
        p = neg.config.pits
        assert p.depth_min <= pit.depth <= p.depth_max
        assert p.size_min / 2 - 1e-9 <= min(pit.half_length, pit.half_width)
        assert max(pit.half_length, pit.half_width) <= p.size_max / 2 + 1e-9
        # On the road: the pit centre lies within the road.
        assert abs(pit.d) < neg.road.half_width_at(np.array(pit.s))
        # Its floor is `depth` below the undisturbed surface.
        drop = neg.height(pit.x, pit.y, pits=False) - neg.height(pit.x, pit.y)
        assert drop == pytest.approx(pit.depth)


def test_neighbouring_tiles_meet_without_a_step():
    """Shared edge vertices of adjacent tiles have the same height, at any two levels."""
    world = World(SimConfig(scenario="negative-obstacles"), 200)
    for la, lb in ((0, 0), (0, 1), (0, 2), (1, 2)):
        a = terrain_tile(world, 0, 0, la).vertices
        b = terrain_tile(world, 1, 0, lb).vertices
        ea = a[np.isclose(a[:, 0], TILE) & (a[:, 2] > -1e3)]
        eb = b[np.isclose(b[:, 0], TILE)]
        za = {round(y, 6): z for _, y, z in ea}
        zb = {round(y, 6): z for _, y, z in eb}
        common = set(za) & set(zb)
        assert len(common) >= TILE / 0.5
        # Skirt vertices hang SKIRT below the surface; compare the surface ones (the max).
        top_a = {y: max(z for _, yy, z in ea if round(yy, 6) == y) for y in common}
        top_b = {y: max(z for _, yy, z in eb if round(yy, 6) == y) for y in common}
        assert all(abs(top_a[y] - top_b[y]) < 1e-9 for y in common)


def test_a_vertical_ray_hits_the_terrain_height():
    world = World(SimConfig(scenario="negative-obstacles"), 200)
    scenes = SceneCache(world, 120.0)
    scenes.update(np.array([0.0, 0.0]))
    rng = np.random.default_rng(1)
    xy = rng.uniform(-15, 15, (200, 2))
    origins = np.column_stack([xy, np.full(200, 50.0)])
    hit = scenes.cast(origins, np.tile([0.0, 0.0, -1.0], (200, 1)))
    z_hit = 50.0 - hit["t_hit"]
    ok = np.ones(len(xy), bool)
    for ob in world.obstacles_in_box(-20, -20, 20, 20, TILE):
        reach = max(ob.radius, ob.crown_radius) * 1.3 + 0.2  # crowns are lumpy ellipsoids
        ok &= np.hypot(xy[:, 0] - ob.x, xy[:, 1] - ob.y) > reach
    assert ok.sum() > 100
    # The 0.1 m mesh follows the height function to within its interpolation error.
    assert np.abs(z_hit[ok] - world.height(xy[ok, 0], xy[ok, 1])).max() < 0.02


def test_config_rejects_inconsistent_values():
    with pytest.raises(OffroadDataError, match="road.width_max must be >= road.width_min"):
        SimConfig.from_dict({"road": {"width_min": 5.0, "width_max": 4.0}})
    with pytest.raises(OffroadDataError, match="vehicle.speed_max"):
        SimConfig.from_dict({"vehicle": {"speed_min": 5.0, "speed_max": 3.0}})
    with pytest.raises(OffroadDataError, match="must be a list of 3 numbers"):
        SimConfig.from_dict({"lidar": {"mount_xyz": [1, 2]}})
    c = SimConfig.from_dict({"seed": 2, "lidar": {"max_range": 80}})
    assert SimConfig.from_dict(c.to_dict()) == c


def _pit_world(key: str, share: float) -> World:
    """The world of seed 4's negative-obstacle drive with one [pits] share set."""
    cfg = SimConfig.from_dict({"seed": 4, "scenario": "negative-obstacles",
                               "pits": {key: share}})
    return World(cfg, 5.0 * 40 + 150.0)


def test_blocking_ditches_span_the_road_and_the_driver_crosses_them():
    """With pits.blocking_share, that share of the negative obstacles are ditches across the
    whole passable road: no pass offset clears one, the true path goes through each, slower;
    the other pits are the ones the seed gives without the option."""
    from offroad_data.sim.hazards import pass_offsets
    from offroad_data.sim.vehicle import drive

    plain, half, full = (_pit_world("blocking_share", x) for x in (0.0, 0.5, 1.0))
    assert all(p.kind == "ditch" for p in full.pits) and len(full.pits) >= 5
    blocking = [p for p in half.pits if p.d == 0.0 and p.kind == "ditch"
                and abs(np.cos(p.yaw - float(half.road.at(np.array(p.s))[2]))) < 1e-9]
    assert 0 < len(blocking) < len(half.pits)
    others = [p for p in half.pits if p not in blocking]
    assert all(p in plain.pits for p in others)  # the rest as without the option
    traj = drive(full, 40.0, 0.01)
    for pit in full.pits:
        heading = float(full.road.at(np.array(pit.s))[2])
        half_road = float(full.road.half_width_at(np.array(pit.s)))
        assert pass_offsets(full.config, half_road, pit.d, pit.extent_across(heading)) == []
        if pit.s > traj.s[-1] - 5.0:
            continue  # beyond the drive's end
        inside = pit.rho(traj.position[:, 0], traj.position[:, 1]) < 1.0
        assert inside.any()  # the expert drives through it
        assert traj.speed[inside].max() <= full.config.vehicle.speed_near_pits + 0.05
    with pytest.raises(OffroadDataError, match="blocking_share must be in"):
        SimConfig.from_dict({"pits": {"blocking_share": 1.5}})


def test_narrowing_ditches_leave_one_gap_at_a_road_edge_and_the_driver_takes_it():
    """With pits.narrowing_share, that share of the negative obstacles are ditches across the
    road that leave exactly one pass offset, at the edge of what the vehicle reaches; the
    expert swerves through the gap without a wheel entering the ditch; the other pits are
    the ones the seed gives without the option."""
    from offroad_data.sim.hazards import pass_offsets
    from offroad_data.sim.vehicle import drive

    plain, half, full = (_pit_world("narrowing_share", x) for x in (0.0, 0.5, 1.0))
    assert all(p.kind == "ditch" for p in full.pits) and len(full.pits) >= 5
    narrowing = [p for p in half.pits if p not in plain.pits]
    assert 0 < len(narrowing) < len(half.pits)
    assert all(p in plain.pits for p in half.pits if p not in narrowing)
    cfg = full.config
    traj = drive(full, 40.0, 0.01)
    lateral = full.road.locate(traj.position[:, 0], traj.position[:, 1])[1]
    sides = set()
    for pit in full.pits:
        heading = float(full.road.at(np.array(pit.s))[2])
        half_road = float(full.road.half_width_at(np.array(pit.s)))
        reach = half_road + cfg.road.shoulder - 0.5 * cfg.vehicle.width
        across = pit.extent_across(heading)
        offsets = pass_offsets(cfg, half_road, pit.d, across)
        assert len(offsets) == 1 and reach - 0.3 - 1e-9 <= abs(offsets[0]) <= reach - 0.1
        side = np.sign(offsets[0])
        sides.add(side)
        # from past the far shoulder's outer edge
        assert -side * (pit.d - side * across) >= half_road + cfg.road.shoulder
        if pit.s > traj.s[-1] - 5.0:
            continue  # beyond the drive's end
        near = np.abs(traj.s - pit.s) < 0.5
        assert near.any()
        # through the gap: on the open side, past the ditch's rim by half the vehicle
        assert np.all(np.sign(lateral[near]) == np.sign(offsets[0]))
        rim = pit.d + side * across  # the ditch's edge on the open side
        assert np.all(side * (lateral[near] - rim) >= 0.5 * cfg.vehicle.width)
    assert sides == {-1.0, 1.0}  # gaps on either side
    with pytest.raises(OffroadDataError, match="narrowing_share must be in"):
        SimConfig.from_dict({"pits": {"narrowing_share": -0.1}})
