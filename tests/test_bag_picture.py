"""inspect BAG --png: the LiDAR height map from the bag's own poses on any bag, the truth
panel beside it only where the bag has simulator ground truth (issue #14)."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cli.data import main
from offroad_data.dataset.bagpicture import crop_observed, height_image, render_bag
from offroad_data.groundtruth import Truth
from offroad_data.mapping.chain import MapConfig
from offroad_data.mapping.heightmap import HeightMap, HeightMapConfig


def _yellow(img: np.ndarray) -> np.ndarray:
    """Pixels at the top of the colour scale (what stands above the ground); BGR."""
    return (img[..., 2] > 150) & (img[..., 1] > 150) & (img[..., 0] < 100)


def test_the_height_map_is_drawn_north_up_and_black_where_unseen():
    """Flat ground over 20 x 20 m except an unseen south-west quarter, and a 3 m post in the
    north-east: the post is yellow at the top right, the hole black at the bottom left."""
    hm = HeightMap(HeightMapConfig(min_range=0.0, max_range=100.0, free_space=False))
    x, y = np.meshgrid(np.arange(0.05, 20, 0.1), np.arange(0.05, 20, 0.1))
    x, y = x.ravel(), y.ravel()
    keep = ~((x < 10) & (y < 10))
    ground = np.column_stack([x[keep], y[keep], 0.02 * x[keep]])  # rising to the east
    post = np.column_stack([np.full(50, 18.1), np.full(50, 18.1), np.linspace(0, 3, 50)])
    hm.add(np.vstack([ground, post]), np.array([10.0, 10.0, 2.0]), 0)
    grids, T = crop_observed(*hm.to_grid(), margin=0)
    assert grids["max"].shape == (80, 80) and np.isnan(grids["max"]).any()
    img, lo, hi = height_image(grids, (160, 160))  # two pixels a cell
    assert lo == pytest.approx(0.0, abs=0.02) and hi == pytest.approx(0.9, abs=0.1)
    yellow = np.argwhere(_yellow(img))
    assert len(yellow) > 0
    # the post's cell: row (20 - 18.1) / 0.25 = 7 from the north edge, col 18.1 / 0.25 = 72
    assert set(yellow[:, 0]) == {14, 15} and set(yellow[:, 1]) == {144, 145}
    assert (img[85:, :75] == 0).all()  # the unseen quarter: black, not a colour
    assert (img[:75].sum(-1) > 0).all() and (img[:, 85:].sum(-1) > 0).all()
    # the ground rises to the east: brighter on the right of the top half
    assert img[20:60, 110:130].mean() > img[20:60, 10:30].mean()


@pytest.fixture(scope="module")
def bag_without_truth(drive_ros1, tmp_path_factory):
    """The simulated drive's bag alone: its truth folder is not copied."""
    folder = tmp_path_factory.mktemp("no_truth")
    shutil.copy(drive_ros1.bag, folder / drive_ros1.bag.name)
    return folder / drive_ros1.bag.name


def test_inspect_draws_a_bag_without_ground_truth(bag_without_truth, tmp_path):
    png = tmp_path / "drive.png"
    r = CliRunner().invoke(main, ["inspect", str(bag_without_truth), "--png", str(png),
                                  "--quiet"])
    assert r.exit_code == 0, r.output
    assert f"picture: {png}" in r.output and "no ground truth" not in r.output
    img = cv2.imread(str(png))
    assert img is not None and min(img.shape[:2]) >= 600
    black = (img.sum(-1) == 0).mean()
    assert 0.2 < black < 0.9  # unseen cells between the rings are black
    colours, counts = np.unique(img.reshape(-1, 3)[img.reshape(-1, 3).sum(1) > 0], axis=0,
                                return_counts=True)
    assert counts.max() < 0.05 * img.shape[0] * img.shape[1]  # no field of one colour (NaN)


def test_the_map_of_a_bag_without_truth_lies_where_the_world_is(bag_without_truth, drive_ros1,
                                                                 tmp_path):
    """In the truth's frame (its datum given), the map's high cells lie on the true trees,
    bushes and rocks; flipped or mirrored, they do not."""
    pic = render_bag(bag_without_truth, tmp_path / "d.png",
                     MapConfig(datum=Truth.of_bag(drive_ros1.bag).datum))
    assert len(pic.panels) == 1 and pic.panels[0].startswith("LiDAR max height")
    img = cv2.imread(str(pic.png))
    assert img.shape[:2] == pic.size[::-1]
    assert pic.T_world_px[0, 0] > 0 and pic.T_world_px[1, 1] < 0  # east right, north up
    obstacles = drive_ros1.table("obstacles")
    reach = np.maximum(obstacles["radius"], obstacles["crown_radius"]).to_numpy() + 0.75

    def on_obstacles(picture: np.ndarray) -> float:
        rows, cols = np.nonzero(_yellow(picture))
        assert len(rows) > 500
        xy = (pic.T_world_px @ np.stack([cols + 0.5, rows + 0.5, np.ones(len(rows))]))[:2].T
        d = np.hypot(xy[:, None, 0] - obstacles["x"].to_numpy(),
                     xy[:, None, 1] - obstacles["y"].to_numpy())
        return float((d < reach).any(1).mean())

    assert on_obstacles(img) > 0.65
    assert on_obstacles(img[::-1]) < 0.45 and on_obstacles(img[:, ::-1]) < 0.45


def test_with_truth_the_truth_panel_is_beside_the_map(drive_ros1, tmp_path):
    """Both panels, the truth second; its red pits lie where the truth's pits are."""
    pic = render_bag(drive_ros1.bag, tmp_path / "t.png")
    assert len(pic.panels) == 2 and pic.panels[1].startswith("ground truth")
    img = cv2.imread(str(pic.png))
    w, h = pic.size
    side_by_side = img.shape[1] == 2 * w
    assert img.shape[:2] == ((h, 2 * w) if side_by_side else (2 * h, w))
    truth = img[:, w:] if side_by_side else img[h:]
    rows, cols = np.nonzero((truth[..., 2] > 200) & (truth[..., 1] < 60) & (truth[..., 0] < 60))
    assert len(rows) > 10
    xy = (pic.T_world_px @ np.stack([cols + 0.5, rows + 0.5, np.ones(len(rows))]))[:2].T
    pits: pd.DataFrame = drive_ros1.table("pits")
    reach = np.hypot(pits["half_length"], pits["half_width"]).to_numpy() + 0.2
    d = np.hypot(xy[:, None, 0] - pits["x"].to_numpy(), xy[:, None, 1] - pits["y"].to_numpy())
    assert (d < reach).any(1).all()


def test_mapping_options_on_inspect_need_a_bag_and_png(drive_ros1, tmp_path):
    r = CliRunner().invoke(main, ["inspect", str(drive_ros1.bag), "--no-deskew"])
    assert r.exit_code == 1 and "apply to inspect BAG --png only" in r.output
    r = CliRunner().invoke(main, ["inspect", str(drive_ros1.bag), "--png", str(tmp_path / "x.png"),
                                  "--lidar-topic", "/nope", "--quiet"])
    assert r.exit_code == 1 and "no topic '/nope' (given by --lidar-topic)" in r.output
