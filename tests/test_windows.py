"""Scene windows as build cuts them (WindowCutter during mapping, then assemble_scenes):
geometry, heading-up alignment, entry and exit on the border, spacing."""

from __future__ import annotations

import numpy as np

from offroad_data.dataset.scenes import SceneConfig, WindowCutter, assemble_scenes
from offroad_data.dataset.windows import WindowConfig, grid_to_world, window_transform
from offroad_data.ingest.bags import IngestReport
from offroad_data.lattice import Lattice
from offroad_data.mapping.chain import MapResult, ScanRecord
from offroad_data.mapping.heightmap import HeightMap


def _arc(radius=40.0, length=120.0, step=0.01):
    """A drive along a circular arc (or, with a huge radius, a straight line east) at 3 m/s:
    times (ns), positions (K, 2) and headings."""
    s = np.arange(0, length, step)
    a = s / radius
    xy = np.stack([radius * np.sin(a) + 100.0, radius * (1 - np.cos(a)) - 50.0], 1)
    return (np.round(s / 3.0 * 1e9)).astype(np.int64), xy, a


def _scenes(t, xy, yaw, cfg: WindowConfig):
    """Feed one scan record per path point to the live cutter, then assemble the scenes
    (no pose stream: the dense trajectory is the records' positions)."""
    cutter = WindowCutter(SceneConfig(windows=cfg, map_mode="full"))
    hm = HeightMap()
    records = []
    for k in range(len(t)):
        pose = np.eye(4)
        c, s = np.cos(yaw[k]), np.sin(yaw[k])
        pose[:2, :2] = [[c, -s], [s, c]]
        pose[:2, 3] = xy[k]
        rec = ScanRecord(k, int(t[k]), 0, 0, 1.0, 0.0, False, pose, pose)
        records.append(rec)
        cutter(rec, hm)
    result = MapResult(records, hm, None, {}, IngestReport(), {}, float(t[-1] - t[0]) * 1e-9)
    return cutter, assemble_scenes(result, cutter, Lattice.kinematic())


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
    t, xy, yaw = _arc()
    _, scenes = _scenes(t, xy, yaw, WindowConfig())
    assert len(scenes) >= 10
    for sc in scenes:
        start, goal = sc.trajectory[0, :2], sc.trajectory[-1, :2]
        g, inside, flips = _crossings(sc.T_world_grid, xy)
        enter = [f + 1 for f in flips if inside[f + 1]]
        leave = [f for f in flips if inside[f]]
        entries = g[enter]
        assert np.min(np.hypot(*(entries - start).T)) <= 1.0
        if leave and leave[-1] > enter[0]:
            assert np.min(np.hypot(*(g[leave] - goal).T)) <= 1.0
        assert start[1] > 95  # entered through the bottom edge
        assert np.all((sc.trajectory[:, :2] >= 0) & (sc.trajectory[:, :2] < 100))


def test_windows_come_every_spacing_metres_and_map_back_to_the_path():
    t, xy, yaw = _arc(radius=1e6, length=60.0)  # straight east
    cutter, scenes = _scenes(t, xy, yaw, WindowConfig(spacing=5.0))
    anchors = np.array([T[:2, 2] for _, T, _, _ in cutter.anchors])
    assert np.allclose(np.hypot(*np.diff(anchors, axis=0).T), 5.0, atol=0.02)
    assert len(scenes) >= 3
    starts = np.array([grid_to_world(sc.T_world_grid, sc.trajectory[:1, :2])[0]
                       for sc in scenes])
    assert np.allclose(np.hypot(*np.diff(starts, axis=0).T), 5.0, atol=0.02)
    for sc in scenes:
        back = grid_to_world(sc.T_world_grid, sc.trajectory[:, :2])
        k0 = int(np.argmin(np.hypot(*(xy - back[0]).T)))
        assert np.allclose(back, xy[k0:k0 + len(back)], atol=1e-6)
        # Heading up: travelling east runs up the picture at a constant column.
        assert np.allclose(sc.trajectory[:, 0], 50.0, atol=0.01)  # the arc of 1e6 m bends a little
        assert np.all(np.diff(sc.trajectory[:, 1]) < 0)
        assert tuple(sc.lattice_path[0, :2]) == sc.start[:2] and sc.start[2] == 2  # facing up
