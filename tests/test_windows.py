"""Scene windows: geometry, heading-up alignment, entry and exit on the border."""

from __future__ import annotations

import numpy as np

from offroad_data.dataset.windows import WindowConfig, cut_windows, grid_to_world, window_transform


def _arc(radius=40.0, length=80.0, step=0.01):
    s = np.arange(0, length, step)
    a = s / radius
    xy = np.stack([radius * np.sin(a) + 100.0, radius * (1 - np.cos(a)) - 50.0], 1)
    return (np.round(s / 3.0 * 1e9)).astype(np.int64), xy  # 3 m/s


def test_transform_is_heading_up_with_the_entry_at_the_bottom_middle():
    cfg = WindowConfig()
    T = window_transform(np.array([10.0, 20.0]), np.pi / 6, cfg)
    entry = grid_to_world(T, np.array([[50.0, 100 - 1.0 / 0.25]]))[0]
    assert np.allclose(entry, [10.0, 20.0])
    ahead = grid_to_world(T, np.array([[50.0, 0.0]]))[0]  # top middle: 24 m ahead
    assert np.allclose(ahead - entry, 24.0 * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)]))
    right = grid_to_world(T, np.array([[100.0, 96.0]]))[0] - entry  # right edge
    assert np.allclose(right, 12.5 * np.array([np.sin(np.pi / 6), -np.cos(np.pi / 6)]))
    assert np.isclose(abs(np.linalg.det(T[:2, :2])), 0.25**2)


def _crossings(T, xy, n=100):
    """Reference: where the finely sampled path crosses the grid border (brute force)."""
    inv = np.linalg.inv(T)
    g = xy @ inv[:2, :2].T + inv[:2, 2]
    inside = (g[:, 0] >= 0) & (g[:, 0] < n) & (g[:, 1] >= 0) & (g[:, 1] < n)
    flips = np.flatnonzero(np.diff(inside.astype(int)) != 0)
    return g, inside, flips


def test_start_and_goal_lie_within_a_cell_of_the_border_crossings():
    t, xy = _arc()
    windows = cut_windows(t, xy)
    assert len(windows) >= 10
    for w in windows:
        start, goal = w.trajectory[0], w.trajectory[-1]
        g, inside, flips = _crossings(w.T_world_grid, xy)
        enter = [f + 1 for f in flips if inside[f + 1]]
        leave = [f for f in flips if inside[f]]
        entries = g[enter]
        assert np.min(np.hypot(*(entries - start).T)) <= 1.0
        if leave and leave[-1] > enter[0]:
            assert np.min(np.hypot(*(g[leave] - goal).T)) <= 1.0
        assert start[1] > 95  # entered through the bottom edge
        assert np.all((w.trajectory >= 0) & (w.trajectory < 100))


def test_windows_come_every_spacing_metres_and_map_back_to_the_path():
    t, xy = _arc(radius=1e6, length=60.0)  # straight east
    cfg = WindowConfig(spacing=5.0)
    windows = cut_windows(t, xy, cfg)
    starts = np.array([grid_to_world(w.T_world_grid, w.trajectory[:1])[0] for w in windows])
    gaps = np.hypot(*np.diff(starts, axis=0).T)
    assert np.allclose(gaps, 5.0, atol=0.02)
    for w in windows:
        back = grid_to_world(w.T_world_grid, w.trajectory)
        k0 = int(np.argmin(np.hypot(*(xy - back[0]).T)))
        assert np.allclose(back, xy[k0:k0 + len(back)], atol=1e-6)
        assert abs(w.heading) < 1e-3
        # Heading up: travelling east runs up the picture at a constant column.
        assert np.allclose(w.trajectory[:, 0], 50.0, atol=0.01)  # the arc of 1e6 m bends a little
        assert np.all(np.diff(w.trajectory[:, 1]) < 0)
