"""offroad-irl costmap: a learned cost function over a whole drive, tiled, georeferenced in
UTM and read back with rasterio; the channels of the whole map against a scene's; the ONNX
engine against torch; a model the drive cannot feed; a KITTI drive."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from cli.irl import main
from conftest import REPO
from offroad_irl.checkpoints import load_checkpoint, net_from_checkpoint
from offroad_irl.costmap import CostModel, check_channels, tiled_cost, utm_epsg
from offroad_irl.errors import OffroadIrlError

rasterio = pytest.importorskip("rasterio")

MODELS = REPO / "docs" / "results" / "models"
AVOID = MODELS / "F_avoid-obs"
SAMPLE = REPO / "sample_data" / "sample.bag"


def _costmap(*args):
    return CliRunner().invoke(main, ["costmap", *map(str, args), "--quiet"])


@pytest.fixture(scope="module")
def sample_map(tmp_path_factory):
    out = tmp_path_factory.mktemp("costmap") / "maps"
    res = _costmap(AVOID, "--bag", SAMPLE, "--out", out)
    assert res.exit_code == 0, res.output
    return out


def _net_model(halo=None):
    state = load_checkpoint(AVOID)
    net = net_from_checkpoint(state, torch.device("cpu"))

    @torch.no_grad()
    def run(x):
        return net(torch.from_numpy(np.ascontiguousarray(x))).numpy()

    return CostModel(list(state["channels"]), run, 7 if halo is None else halo, str(AVOID),
                     "torch")


def test_the_tiled_map_is_the_untiled_one():
    """Tiles with a margin of the network's receptive radius (7 cells) give the cost of one
    pass over the whole map, to float32 rounding: the convolutions sum the same products in
    an order that may depend on the input's size (oneDNN picks its kernels by shape), about
    1e-7 of the cost a layer; 1e-5 of the largest cost leaves a wide margin. A margin one
    cell short must differ (so the test would see a wrong margin)."""
    model = _net_model()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(len(model.channels), 150, 131)).astype(np.float32)
    x[-2:] = rng.random((2, 150, 131)) < 0.3  # the label channels are masks
    whole = model.run(x[None])[0]
    for tile in (16, 37, 100, 512):
        got = tiled_cost(model, x, tile)
        assert np.abs(got - whole).max() <= 1e-5 * np.abs(whole).max(), tile
    short = tiled_cost(_net_model(halo=6), x, 16)
    assert np.abs(short - whole).max() > 1e-3


def test_utm_zones():
    # zone = floor((lon + 180) / 6) + 1; 326zz north of the equator, 327zz south
    assert utm_epsg(39.99, 116.3) == 32650
    assert utm_epsg(49.0, 8.42) == 32632
    assert utm_epsg(-33.9, 18.4) == 32734
    assert utm_epsg(0.0, -180.0) == 32601 and utm_epsg(10.0, 180.0) == 32660


def test_a_model_the_drive_cannot_feed_is_refused_by_name():
    from offroad_data.dataset.drivemap import DriveMap

    m = DriveMap({"max_height": np.zeros((4, 4), np.float32)}, np.eye(3), np.ones((4, 4), bool),
                 np.zeros((2, 3)), np.zeros(2, np.int64), np.zeros((4, 4), int),
                 np.zeros((4, 4)), None, 0.25)
    model = CostModel(["max_height", "label:road_truth"], lambda x: x[:, 0], 7, "m.pt", "torch")
    with pytest.raises(OffroadIrlError, match="label:road_truth") as err:
        check_channels(model, m, "drive.bag")
    assert "drive.bag" in str(err.value)


def test_the_geotiff_is_in_utm_and_reprojected_not_shifted(sample_map):
    """Every seen cell of the ENU map, taken to latitude and longitude (pymap3d) and on to
    UTM (GDAL), lands in a raster cell holding that cell's cost or a neighbour's (nearest
    resampling on two grids turned against each other). At the sample's datum the meridian
    convergence is about 0.45 degrees, so a raster only shifted to the datum would put the
    map's cells 60 m from it about 0.5 m (two cells) off."""
    from rasterio.warp import transform

    from offroad_data.mapping.geodesy import enu_to_geodetic

    z = np.load(sample_map / "cost.npz")
    cost, T = z["cost"], z["T_world_grid"]
    lat0, lon0, alt0 = z["datum"]
    with rasterio.open(sample_map / "cost.tif") as f:
        assert f.crs.to_epsg() == 32650  # lon 116.3: zone 50 north
        assert f.res == (0.25, 0.25)
        assert np.isnan(f.nodata)
        raster = f.read(1)
        affine = f.transform
    rows, cols = np.nonzero(np.isfinite(cost))
    pick = np.random.default_rng(0).choice(len(rows), min(4000, len(rows)), replace=False)
    rows, cols = rows[pick], cols[pick]
    xy = (T @ np.stack([cols + 0.5, rows + 0.5, np.ones(len(rows))]))[:2].T
    lat, lon, _ = enu_to_geodetic(np.column_stack([xy, np.zeros(len(xy))]), lat0, lon0, alt0)
    ex, ny = (np.asarray(v) for v in transform("EPSG:4326", "EPSG:32650", lon.tolist(),
                                                lat.tolist()))
    inv = ~affine
    c, r = inv @ (ex, ny)
    c, r = np.floor(c).astype(int), np.floor(r).astype(int)
    got = raster[r, c]
    padded = np.pad(cost, 1, constant_values=np.nan)
    near = np.stack([padded[rows + 1 + dr, cols + 1 + dc]
                     for dr in (-1, 0, 1) for dc in (-1, 0, 1)])
    same = (near == got[None]) | (np.isnan(near) & np.isnan(got)[None])
    assert np.all(np.any(same, axis=0)), int((~np.any(same, axis=0)).sum())
    assert np.mean(got == cost[rows, cols]) > 0.3
    # the same check with the convergence ignored (a shift to the datum) fails far out
    far = np.hypot(xy[:, 0], xy[:, 1]) > 50
    assert far.sum() > 50
    e0, n0 = (v[0] for v in transform("EPSG:4326", "EPSG:32650", [lon0], [lat0]))
    cs, rs = inv @ (e0 + xy[far, 0], n0 + xy[far, 1])
    shifted = raster[np.floor(rs).astype(int), np.floor(cs).astype(int)]
    assert np.mean(np.any(near[:, far] == shifted[None], axis=0)) < 0.9


def test_the_outputs_read_back(sample_map):
    rep = json.loads((sample_map / "costmap.json").read_text())
    z = np.load(sample_map / "cost.npz")
    cost, seen = z["cost"], z["seen"]
    assert cost.dtype == np.float32 and cost.shape == seen.shape
    assert np.all(np.isfinite(cost) == seen) and np.all(cost[seen] > 0)
    assert rep["epsg"] == 32650 and list(z["channels"]) == rep["channels"]
    assert rep["grid"]["height"] == cost.shape[0]
    import cv2

    png = cv2.imread(str(sample_map / "cost.png"))
    assert png is not None and png.shape[0] > 300
    # the sample bag has the simulator's truth beside it: the figures against it are there
    assert rep["truth"]["map"]["pit_cells"] > 0 and 0.0 <= rep["truth"]["map"]["auc"] <= 1.0


@pytest.fixture(scope="module")
def full_shards(tmp_path_factory):
    """The sample bag's scenes cut from the whole drive's map (``--map full``)."""
    from offroad_data.dataset.build import BuildConfig, build_dataset
    from offroad_data.dataset.scenes import SceneConfig

    out = tmp_path_factory.mktemp("full") / "shards"
    build_dataset([SAMPLE], out, BuildConfig(scenes=SceneConfig(map_mode="full")))
    return out


def test_the_map_holds_what_the_scenes_hold(sample_map, full_shards):
    """Read at a full-map scene's cell centres, the whole-drive map's cost is the scene's cost to
    within what differs by construction (heights relative to the nearest trajectory point
    instead of the window's entry, the ground filter seeing past the window's edge, a
    north-up grid read at a turned window's cells: 2 % of the cost on average, measured here;
    10 % bounds it)."""
    import pyarrow.parquet as pq

    from offroad_data.dataset.labels import read_grid
    from offroad_data.dataset.windows import cell_centers_world
    from offroad_irl.data import load_scenes

    state = load_checkpoint(AVOID)
    net = net_from_checkpoint(state, torch.device("cpu"))
    scenes = load_scenes([full_shards]).with_label_channels(state["config"]["label_channels"])
    T = {}
    for f in sorted((full_shards / "data").glob("*.parquet")):
        for row in pq.read_table(f, columns=["scene_id", "T_world_grid"]).to_pylist():
            T[row["scene_id"]] = np.asarray(row["T_world_grid"]).reshape(3, 3)
    with torch.no_grad():
        want = net(torch.from_numpy(np.asarray(scenes.features))).numpy()
    z = np.load(sample_map / "cost.npz")
    rel = []
    for k, sid in enumerate(scenes.ids):
        got = read_grid(np.nan_to_num(z["cost"], nan=0.0), z["T_world_grid"],
                        cell_centers_world(T[sid], 100)).reshape(100, 100)
        ok = got > 0
        assert ok.mean() > 0.5
        rel.append(np.abs(got[ok] - want[k][ok]).mean() / want[k][ok].mean())
    assert np.mean(rel) < 0.1, rel


def test_onnxruntime_gives_torchs_map(sample_map, tmp_path):
    pytest.importorskip("onnxruntime")
    out = tmp_path / "ort"
    res = _costmap(AVOID, "--bag", SAMPLE, "--out", out, "--engine", "onnxruntime")
    assert res.exit_code == 0, res.output
    a, b = np.load(sample_map / "cost.npz")["cost"], np.load(out / "cost.npz")["cost"]
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = np.isfinite(a)
    # onnxruntime and torch sum each convolution's float32 products in their own order
    # (offroad_irl.onnxnet.TOLERANCE)
    assert np.abs(a[ok] - b[ok]).max() <= 1e-5 * np.abs(a[ok]).max()
    assert json.loads((out / "costmap.json").read_text())["engine"] == "onnxruntime"


def test_an_existing_map_is_kept_without_overwrite(sample_map):
    before = (sample_map / "cost.npz").read_bytes()
    res = _costmap(AVOID, "--bag", SAMPLE, "--out", sample_map)
    assert res.exit_code == 1 and "--overwrite" in res.output
    assert (sample_map / "cost.npz").read_bytes() == before


def test_bad_inputs_name_what_is_wrong(tmp_path):
    res = _costmap(tmp_path / "nothing", "--bag", SAMPLE, "--out", tmp_path / "o")
    assert res.exit_code == 1 and "nothing" in res.output
    res = _costmap(AVOID, "--out", tmp_path / "o")
    assert res.exit_code == 1 and "--bag" in res.output
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"not a bag at all")
    res = _costmap(AVOID, "--bag", bad, "--out", tmp_path / "o")
    assert res.exit_code == 1 and "bad.bag" in res.output
    assert not (tmp_path / "o" / "cost.npz").exists()


def test_a_kitti_drive(kitti_drive, tmp_path):
    from test_kitti import DATUM

    out = tmp_path / "maps"
    res = _costmap(AVOID, "--kitti", kitti_drive, "--out", out)
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "costmap.json").read_text())
    assert rep["epsg"] == utm_epsg(DATUM[0], DATUM[1]) == 32632
    assert "truth" not in rep
    with rasterio.open(out / "cost.tif") as f:
        assert f.crs.to_epsg() == 32632 and np.isfinite(f.read(1)).any()
