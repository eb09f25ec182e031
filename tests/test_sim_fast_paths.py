"""The simulator's fast paths give what the plain computations give.

Each reference here is the direct computation the fast path replaces (a tree query of every
point, a hash of every corner, a count over every probe, one scene of every tile), run on
the same inputs.
"""

from __future__ import annotations

import numpy as np
import pytest

from offroad_data.sim.beams import PROBES, beam_model
from offroad_data.sim.config import SimConfig
from offroad_data.sim.lidar import Hdl64e
from offroad_data.sim.mesh import SceneCache
from offroad_data.sim.noise import lattice_hash, value_noise
from offroad_data.sim.road import FAR
from offroad_data.sim.simulate import sweep_starts
from offroad_data.sim.vehicle import _integrate, _RoadWalk, drive, target_offsets
from offroad_data.sim.world import World


@pytest.fixture(scope="module")
def world() -> World:
    return World(SimConfig(scenario="negative-obstacles", seed=7, duration=20.0), 300.0)


def test_grid_lookup_in_blocks_is_every_points_tree_query(world):
    road = world.road
    # a grid from the road out to 3 * FAR beside it: blocks near, across and beyond reach
    x0, y0 = road.xy[200]
    gx, gy = np.meshgrid(x0 + np.arange(-30.0, 3 * FAR, 0.37), y0 + np.arange(-60.0, 60.0, 0.41))
    _, plain = road._tree.query(np.stack([gx.ravel(), gy.ravel()], 1), distance_upper_bound=FAR)
    fast = road.nearest(gx, gy)
    assert (fast == len(road.s)).any() and (fast < len(road.s)).any()
    np.testing.assert_array_equal(fast, plain)


def test_the_drivers_road_walk_is_the_tree_query(world):
    """The driver's nearest-sample walk and the tree give the same drive, to the bit."""
    cfg = world.config
    grid_s = np.arange(world.road.s[0], world.road.s[-1], 0.25)
    offsets, _ = target_offsets(world, grid_s)
    v_target = np.full(len(grid_s), cfg.vehicle.speed_max)
    walk = _RoadWalk(world.road)
    fast = _integrate(world, grid_s, offsets, v_target, 400, 0.01, walk.nearest)
    seen = np.array(walk.seen)
    np.testing.assert_array_equal(world.road.nearest(seen[:, 0], seen[:, 1]), seen[:, 2])
    slow = _integrate(world, grid_s, offsets, v_target, 400, 0.01, walk.tree_nearest)
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(a, b)


def test_noise_from_a_hashed_block_is_the_hash_of_every_corner():
    xs = np.arange(0.0, 16.0, 0.125) - 803.3
    gx, gy = np.meshgrid(xs, xs + 412.9)
    for wavelength in (0.5, 3.0, 40.0):
        u, v = gx / wavelength, gy / wavelength
        iu, iv = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        t = lambda f: f * f * f * (f * (f * 6.0 - 15.0) + 10.0)  # noqa: E731
        fu, fv = t(u - iu), t(v - iv)
        a, b = lattice_hash(iu, iv, 5), lattice_hash(iu + 1, iv, 5)
        c, d = lattice_hash(iu, iv + 1, 5), lattice_hash(iu + 1, iv + 1, 5)
        plain = (a + (b - a) * fu) * (1.0 - fv) + (c + (d - c) * fu) * fv
        np.testing.assert_array_equal(value_noise(gx, gy, wavelength=wavelength, seed=5), plain)


def test_distance_counts_are_those_of_a_search_over_every_probe():
    beams = beam_model(2083)
    rng = np.random.default_rng(3)
    n = 20000
    col, laser = rng.integers(0, 2083, n), rng.integers(0, 64, n)
    # across the whole range, below the first probe and beyond the last one included
    distance = rng.uniform(-1.0, 140.0, n)
    along = beams.along[:, col, laser]  # float32, as the beam model keeps it
    k = np.count_nonzero(along <= distance[None], axis=0) - 1
    inside = (k >= 0) & (k < len(PROBES) - 1)
    kk = np.clip(k, 0, len(PROBES) - 2)
    a0, a1 = along[kk, np.arange(n)], along[kk + 1, np.arange(n)]
    plain = np.where(inside, PROBES[kk] + (distance - a0) / (a1 - a0)
                     * (PROBES[kk + 1] - PROBES[kk]), np.nan)
    fast = beams.counts(distance, col, laser)
    assert np.isnan(fast).any() and np.isfinite(fast).any()
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(plain))
    # the same segment, the same float32 probes and the same formula: the same counts
    np.testing.assert_array_equal(fast[inside], plain[inside])


def test_shared_scenes_meet_the_rays_as_one_scene_of_every_tile(world):
    cfg = world.config
    traj = drive(world, 20.0, 0.01)
    lidar = Hdl64e(cfg.lidar, 0)
    centres = np.array([lidar.scene_centre(float(t), traj.pose_at) for t in sweep_starts(cfg)])
    staged, single = SceneCache(world, cfg.lidar.max_range), SceneCache(world, cfg.lidar.max_range)
    staged.expect(centres)
    rng = np.random.default_rng(0)
    shared_seen = False
    for c in centres[::4]:
        staged.update(c)
        single.update(c)
        shared_seen |= staged._fresh is not None
        # rays straight down over the sensor's surroundings: never grazing, so a hit moves
        # by the float32 rounding of the vertices (about 1e-5 m at these coordinates)
        xy = c + rng.uniform(-60.0, 60.0, (3000, 2))
        origins = np.column_stack([xy, np.full(len(xy), 60.0)])
        down = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
        a, b = staged.cast(origins, down), single.cast(origins, down)
        np.testing.assert_array_equal(np.isfinite(a["t_hit"]), np.isfinite(b["t_hit"]))
        np.testing.assert_allclose(a["t_hit"], b["t_hit"], atol=1e-4)
        assert (a["material"] != b["material"]).mean() <= 1e-3  # (a ray on a part's edge)
    assert shared_seen
    assert staged.built_triangles < 0.8 * single.built_triangles
