"""The scene channels that show negative obstacles from LiDAR alone, on a designed map:
flat ground with a pit, of which the sensor sees only the upper part of the far wall."""

from __future__ import annotations

import numpy as np

from offroad_data.dataset.scenes import CHANNELS, features_from_map, local_ground
from offroad_data.dataset.windows import WindowConfig, window_transform, world_to_grid
from offroad_data.mapping.heightmap import HeightMap, HeightMapConfig

PIT = (8.0, 9.5, -0.75, 0.75)  # x0, x1, y0, y1 in metres


def _map() -> HeightMap:
    """Returns every 5 cm on flat ground (z = 0) from 3 m to 20 m ahead of a sensor 2 m up,
    none from inside the pit but from the upper part of its far wall (x = 9.45 m), which is
    all a sensor there sees of it: the rest lies in the LiDAR's shadow."""
    x, y = np.meshgrid(np.arange(3.0, 20.0, 0.05), np.arange(-6.0, 6.0, 0.05))
    x, y = x.ravel(), y.ravel()
    in_pit = (x >= PIT[0]) & (x < PIT[1]) & (y >= PIT[2]) & (y < PIT[3])
    ground = np.column_stack([x, y, np.zeros_like(x)])[~in_pit]
    # the wall's visible part: rays to it clear the near rim (x = 8 m)
    zw, yw = np.meshgrid(np.arange(-0.35, 0.0, 0.05), np.arange(PIT[2], PIT[3], 0.05))
    wall = np.column_stack([np.full(zw.size, 9.45), yw.ravel(), zw.ravel()])
    hm = HeightMap(HeightMapConfig(max_range=30.0, free_space_rays=200_000,
                                   free_space_range=30.0))
    hm.add(np.concatenate([ground, wall]), np.array([0.0, 0.0, 2.0]), 0)
    return hm


def test_depth_and_ray_below_ground_show_the_pit_and_nothing_else():
    cfg = WindowConfig(size=100, resolution=0.25)
    T = window_transform(np.array([2.0, 0.0]), 0.0, cfg)  # heading east, entered at x = 2
    f = features_from_map(_map(), T, cfg.size, z_ref=0.0)
    assert f.shape == (len(CHANNELS), 100, 100)
    depth = f[CHANNELS.index("depth_below_ground")]
    ray = f[CHANNELS.index("ray_below_ground")]
    observed = f[CHANNELS.index("observed")] > 0
    # cell centres in the world
    rr, cc = np.mgrid[0:100, 0:100]
    xy = np.column_stack([cc.ravel() + 0.5, rr.ravel() + 0.5]) @ T[:2, :2].T + T[:2, 2]
    x, y = xy[:, 0].reshape(100, 100), xy[:, 1].reshape(100, 100)
    pit = (x >= PIT[0]) & (x < PIT[1]) & (y >= PIT[2]) & (y < PIT[3])
    ground = observed & ~pit & (np.abs(y) < 5.5) & (x > 3.5) & (x < 19.5)
    ground &= (np.abs(x - 8.75) > 1.5) | (np.abs(y) > 1.5)  # clear of the pit's rim
    assert pit.sum() == 6 * 6 and ground.sum() > 1000
    # the wall's cells: their lowest return 0.35 m below the ground; the rest unobserved
    wall = pit & observed
    assert wall.sum() == 6 and np.allclose(depth[wall], 0.35, atol=0.01)
    assert (depth[ground] < 0.01).all() and (depth[pit & ~observed] == 0).all()
    # rays to the wall pass below the ground over the pit's cells; over flat ground, never
    assert (ray[pit & ~observed] > 0.05).mean() > 0.5 and ray[pit].max() > 0.2
    assert (ray[ground] == 0).all()
    # below_ground holds the pit wherever either shows it: the wall's 0.35 m where it is
    # seen, the rays' depth where it is only passed over; flat ground stays under 0.01 m
    below = f[CHANNELS.index("below_ground")]
    assert np.allclose(below[wall], 0.35, atol=0.01)
    assert (below[pit] > 0.05).mean() > max((depth[pit] > 0.05).mean(), (ray[pit] > 0.05).mean())
    assert (below[ground] < 0.01).all()
    assert world_to_grid(T, np.array([[PIT[0], 0.0]]))[0, 1] < 100  # the pit is in the window


def test_local_ground_ignores_a_small_hole_and_fills_unobserved_cells():
    mean = np.zeros((30, 30))
    mean[10:13, 10:13] = -0.5
    observed = np.ones((30, 30), bool)
    observed[20:24, 5:9] = False
    g = local_ground(mean, observed, window=9)
    assert np.allclose(g, 0.0)
    assert np.allclose(local_ground(mean, np.zeros((30, 30), bool), 9), 0.0)
