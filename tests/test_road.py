"""The road detector and the one definition of a pit (a negative obstacle on the road)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from offroad_data.dataset.separability import separability
from offroad_data.dataset.shards import read_info, read_scenes, tensor_numpy
from offroad_data.errors import OffroadDataError
from offroad_data.mapping.road import (
    RoadDetectorConfig,
    detect_road,
    pits_on_road,
    plane_roughness,
)

RES = 0.25


def _world(seed: int = 0, half_width: float = 2.0):
    """A curved road (6 cm crown, 1.5 mm noise on a cell's mean height) through rolling,
    rough ground (3 cm bumps 0.8 m across), blended over a 1 m shoulder: the simulator's
    cross-section. Returns grids, T, the driven path and the true road mask."""
    rng = np.random.default_rng(seed)
    h, w = 200, 120
    rr, cc = np.mgrid[0:h, 0:w]
    x, y = (cc + 0.5) * RES, (h - rr - 0.5) * RES
    centre = 15.0 + 3.0 * np.sin(y / 12.0)
    d = x - centre
    ground = 0.02 * x + 0.01 * y
    bumps = sum(0.03 / 3 * np.sin(2 * np.pi * (x * np.cos(a) + y * np.sin(a)) / 0.8 + p)
                for a, p in zip(rng.uniform(0, np.pi, 9), rng.uniform(0, 2 * np.pi, 9),
                                strict=True))
    crown = 0.06 * (1 - np.clip(np.abs(d) / half_width, 0, 1) ** 2)
    blend = np.clip((np.abs(d) - half_width) / 1.0, 0, 1)  # 0 on the road, 1 past the shoulder
    mean = ground + (1 - blend) * crown + blend * (bumps + 0.06) + rng.normal(0, 0.0015, (h, w))
    grids = {"mean": mean, "count": np.full((h, w), 30), "observed": np.ones((h, w), np.uint8)}
    T = np.array([[RES, 0.0, 0.0], [0.0, -RES, h * RES], [0.0, 0.0, 1.0]])
    ys = np.linspace(1.0, h * RES - 1.0, 400)
    path = np.column_stack([15.0 + 3.0 * np.sin(ys / 12.0) + 0.4, ys])  # off the centre
    return grids, T, path, np.abs(d) <= half_width


def test_the_road_is_found_and_the_verge_left_out():
    grids, T, path, truth = _world()
    road = detect_road(grids, T, path)
    iou = (road & truth).sum() / (road | truth).sum()
    assert iou >= 0.85, iou
    edge = ndimage.distance_transform_edt(~truth) * RES
    assert not (road & (edge > 1.0)).any()  # nothing past the shoulder
    core = ndimage.distance_transform_edt(truth) * RES > 0.5
    assert road[core].mean() > 0.99  # the road surface itself, to half a metre of its edges


def test_the_threshold_follows_the_driven_line():
    """Twice the sensor noise everywhere: the road is still found, since smooth is relative
    to the roughness along the driven line."""
    grids, T, path, truth = _world(seed=1)
    grids["mean"] = grids["mean"] + np.random.default_rng(5).normal(0, 0.0015, truth.shape)
    road = detect_road(grids, T, path)
    assert (road & truth).sum() / (road | truth).sum() >= 0.8


def test_plane_roughness_is_zero_on_a_plane_and_the_rms_residual_otherwise():
    rr, cc = np.mgrid[0:9, 0:9].astype(float)
    plane = 0.3 + 0.05 * cc - 0.02 * rr
    w = np.ones_like(plane)
    assert np.allclose(plane_roughness(plane, w, 5)[2:-2, 2:-2], 0.0, atol=1e-6)
    bumpy = plane.copy()
    bumpy[4, 4] += 0.1
    r = plane_roughness(bumpy, w, 5)[4, 4]
    # brute force: least squares over the 5 x 5 window round (4, 4)
    a = np.column_stack([np.ones(25), cc[2:7, 2:7].ravel(), rr[2:7, 2:7].ravel()])
    z = bumpy[2:7, 2:7].ravel()
    res = z - a @ np.linalg.lstsq(a, z, rcond=None)[0]
    assert r == pytest.approx(np.sqrt((res ** 2).mean()), rel=1e-6)
    sparse = np.zeros_like(w)
    sparse[4, 4] = 1
    assert np.isinf(plane_roughness(plane, sparse, 5)[4, 4])  # one cell: no plane


def test_a_pit_is_a_negative_obstacle_on_the_road():
    road = np.zeros((40, 40), bool)
    road[:, 10:20] = True
    negative = np.zeros_like(road)
    negative[5:8, 19:23] = True  # on the road's edge
    negative[20:23, 13:16] = True  # inside
    negative[30:33, 30:33] = True  # 2.5 m off the road: a dip beside a tree, say
    negative[12:15, 21:24] = True  # one cell past the edge: its rough rim between
    pits, with_pits = pits_on_road(negative, road, RES)
    assert pits[5:8, 19:23].all() and pits[20:23, 13:16].all() and pits[12:15, 21:24].all()
    assert with_pits[12:15, 20].all()  # the rim closed
    assert not with_pits[25:29, 20:23].any()  # the road's edge elsewhere as it was
    assert not pits[30:33, 30:33].any()
    assert with_pits[5:8, 19:23].all() and not with_pits[30:33, 30:33].any()
    none, same = pits_on_road(np.zeros_like(road), road, RES)
    assert not none.any() and (same == road).all()


def test_bad_settings_are_refused():
    with pytest.raises(OffroadDataError, match="window_m"):
        RoadDetectorConfig(window_m=0)
    with pytest.raises(OffroadDataError, match="grow_m"):
        RoadDetectorConfig(grow_m=-1)
    with pytest.raises(OffroadDataError, match="min_points"):
        RoadDetectorConfig(min_points=0)
    with pytest.raises(OffroadDataError, match="continuity_reach_m"):
        RoadDetectorConfig(continuity_reach_m=-1)
    with pytest.raises(OffroadDataError, match="continuity_tolerance_m"):
        RoadDetectorConfig(continuity_tolerance_m=0)


def _seen_from_afar():
    """``_world`` driven only between y = 20 and 30 m; the road more than 6 m past either end
    seen as from afar: every 4 rows (a ring's strip) at a height step of their own (4 mm,
    the lasers' biases), 3 mm more noise a cell, 3 returns a cell. Returns grids, T, the
    driven path, the true road and the far rows."""
    grids, T, path, truth = _world()
    h, w = truth.shape
    y = (h - np.arange(h) - 0.5) * RES
    path = path[(path[:, 1] > 20.0) & (path[:, 1] < 30.0)]
    far = (y < 14.0) | (y > 36.0)
    rng = np.random.default_rng(3)
    mean, count = grids["mean"].copy(), grids["count"].copy()
    for r0 in np.nonzero(far)[0][::4]:
        mean[r0:r0 + 4] += rng.normal(0, 0.004)
    mean[far] += rng.normal(0, 0.003, (int(far.sum()), w))
    count[far] = 3
    return {**grids, "mean": mean, "count": count}, T, path, truth, far[:, None]


def test_growth_by_height_reaches_the_far_road_and_not_the_verge():
    """Where the far road is as rough as the verge to the plane fit (the strips' steps), the
    smooth area stops near the driven part; growing the road by height continuity reaches
    most of the far road (0.71 of it here; 0.6 asked) and adds no cell past the shoulder,
    since the verge's rise leaves the road's plane. Without it (the default) nothing
    changes."""
    grids, T, path, truth, far = _seen_from_afar()
    plain = detect_road(grids, T, path)
    assert np.array_equal(plain, detect_road(grids, T, path,
                                             RoadDetectorConfig(continuity_reach_m=0.0)))
    grown = detect_road(grids, T, path, RoadDetectorConfig(continuity_reach_m=25.0))
    assert plain[truth & far].mean() < 0.2  # the case has content: the detector misses it
    assert grown[truth & far].mean() >= 0.6
    assert (grown >= plain).all()  # it only grows
    edge = ndimage.distance_transform_edt(~truth) * RES
    assert not (grown & (edge > 1.0)).any()
    near = ~far & np.ones_like(truth)
    iou = (grown & truth & near).sum() / ((grown | truth) & near).sum()
    assert iou >= 0.85, iou


def test_the_sample_bags_road_label_matches_the_truth(sample_shards):
    """On the bundled drive (simulated, so with road_truth) the detected road label covers
    the true road: the IoU the issue asks of the study's drives, and pits only on it."""
    info = read_info(sample_shards)
    assert info["labels"][:2] == ["negative_obstacle", "road"]
    assert info["provenance"]["label_source"]["road"] == "detected"
    s = separability(sample_shards)
    assert s["road_iou"] >= 0.8, s["road_iou"]
    labels = tensor_numpy(read_scenes(sample_shards), "labels").astype(bool)
    pits, road = labels[:, 0], labels[:, 1]
    assert not (pits & ~road).any()  # every pit lies in the road label


def test_a_flat_road_drive_has_no_pit(tmp_path):
    """The drive of the issue that found the detector over-firing (15 s, flat road, seed 3:
    every scene had been tagged negative-obstacles, from dips beside the trees and rocks)."""
    from offroad_data.dataset.build import build_dataset
    from offroad_data.sim.config import SimConfig
    from offroad_data.sim.simulate import simulate

    cfg = SimConfig.from_dict({"seed": 3, "scenario": "flat-road", "duration": 15.0,
                               "scan_rate": 2.0})
    bag = simulate(cfg, tmp_path / "flat.bag", progress=False).bag
    out = tmp_path / "shards"
    build_dataset([bag], out)
    table = read_scenes(out)
    tags = table.column("tags").to_pylist()
    assert len(tags) >= 3 and all(t == ["flat-road"] for t in tags), tags
    labels = tensor_numpy(table, "labels")
    names = read_info(out)["labels"]
    assert labels[:, names.index("negative_obstacle")].sum() == 0
    assert labels[:, names.index("negative_obstacle_truth")].sum() == 0
