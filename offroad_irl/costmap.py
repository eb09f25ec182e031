"""A learned cost function over a whole drive: ``offroad-irl costmap MODEL --bag BAG``.

The drive is mapped as ``offroad-data build`` maps it (the same mapping stage, the same
``[build]`` config), the model's input channels are computed over the whole map
(``offroad_data.dataset.drivemap``), and the network runs over the map in tiles. The
network is fully convolutional with a receptive field of 2 x 7 + 1 cells, so each tile is
read with a margin of 7 cells (``HALO``: the sum of its convolutions' paddings) and only its
middle kept: the map equals the untiled one up to the rounding of the convolutions' sums.

Written into ``--out``:

- ``cost.tif``: a GeoTIFF in the UTM zone of the drive's datum (WGS 84 / UTM, EPSG 326zz
  north or 327zz south), float32, 0.25 m cells, NaN (its nodata) where the LiDAR saw
  nothing. The map's grid is east-north at the datum (the local ENU plane); UTM's grid
  north differs from it by the meridian convergence (up to a few degrees), so every UTM
  cell's centre is taken to latitude and longitude (GDAL) and then into the ENU plane
  (pymap3d, as the mapping stage does), and reads the map's cell there (nearest): a
  reprojection, not a shift. Written only where the drive has a datum (a GNSS fix, or
  ``--datum``).
- ``cost.png``: the cost north up with a colour bar and the driven trajectory.
- ``cost.npz``: ``cost`` (H, W) float32 on the map's own ENU grid (NaN where unseen),
  ``seen``, ``T_world_grid``, ``trajectory`` (K, 3) world x, y, z, ``datum`` (lat, lon,
  alt; NaN without one) and ``channels``.
- ``costmap.json``: what was run (model, inputs, engine, channels), the grid, the EPSG code
  and the timings; for a simulated drive with ground truth, the pit-vs-road AUC of the map.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from offroad_data.atomic import atomic_write
from offroad_data.dataset.drivemap import DriveMap, drive_map, truth_on_map
from offroad_data.dataset.labels import DETECTED_LABELS, LABEL_PREFIX
from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.separability import auc
from offroad_irl import __version__
from offroad_irl.checkpoints import CONFIG, chosen_checkpoint, net_from_checkpoint
from offroad_irl.choices import ENGINES
from offroad_irl.errors import OffroadIrlError
from offroad_irl.onnxnet import receptive_halo

TILE = 512  # cells of a tile's middle; with its margins about 30 MB a layer for 32 channels
FILES = ("cost.tif", "cost.png", "cost.npz", "costmap.json")
# a scene's window reaches about half its 25 m side to either side of the trajectory
CORRIDOR_M = 12.5


@dataclass
class CostModel:
    """A cost network ready to run: its input channels and a function from features
    (B, C, H, W) float32 to cost (B, H, W)."""

    channels: list[str]
    run: Callable[[np.ndarray], np.ndarray]
    halo: int  # cells of context each side that a cell's cost depends on
    source: str
    engine: str


def load_model(model: str | Path, engine: str = "torch", device: str = "cpu") -> CostModel:
    """A run folder, checkpoint or exported cost function (torch), or a folder of
    ``offroad-irl export --format onnx`` (cost.onnx with config.json) for onnxruntime; a
    torch model asked to run on onnxruntime is exported first, into a temporary folder."""
    if engine not in ENGINES:
        raise OffroadIrlError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    model = Path(model)
    onnx_file = model / "cost.onnx"
    if onnx_file.exists():
        if engine != "onnxruntime":
            raise OffroadIrlError(f"{model} holds an ONNX cost function: pass "
                                  "--engine onnxruntime")
        meta = json.loads((model / CONFIG).read_text())
        return _onnx_model(onnx_file, list(meta["channels"]), meta, str(model))
    if not model.exists():
        raise OffroadIrlError(f"{model}: no such run, checkpoint or cost function")
    src, state = chosen_checkpoint(model)
    channels = list(state["channels"])
    if engine == "onnxruntime":
        import tempfile

        from offroad_irl.onnxnet import export_onnx

        # exported on the fly; onnxruntime holds the graph once its session is made
        with tempfile.TemporaryDirectory(prefix="offroad-irl-onnx-") as tmp:
            meta = export_onnx(model, tmp)
            return _onnx_model(Path(tmp) / "cost.onnx", channels, meta, str(src))
    from offroad_irl.trainconfig import resolve_device

    dev = resolve_device(device)
    net = net_from_checkpoint(state, dev)
    halo = receptive_halo(net)

    @torch.no_grad()
    def run(features: np.ndarray) -> np.ndarray:
        return net(torch.from_numpy(np.ascontiguousarray(features)).to(dev)).cpu().numpy()

    return CostModel(channels, run, halo, str(src), "torch")


def _onnx_model(path: Path, channels: list[str], meta: dict[str, Any], source: str
                ) -> CostModel:
    from offroad_irl.onnxnet import _deps

    _, ort = _deps()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def run(features: np.ndarray) -> np.ndarray:
        return session.run(["cost"], {"features": np.ascontiguousarray(features, np.float32)})[0]

    if "halo" not in meta:
        raise OffroadIrlError(f"{path.parent}: config.json has no 'halo' (an export of an "
                              "older toolkit): export the model again")
    halo = int(meta["halo"])
    return CostModel(channels, run, halo, source, "onnxruntime")


def tiled_cost(model: CostModel, features: np.ndarray, tile: int = TILE) -> np.ndarray:
    """The cost (H, W) of features (C, H, W), computed ``tile`` x ``tile`` cells at a time,
    each read with ``model.halo`` cells of margin (clipped at the map's edge, where the
    network pads as it does untiled) and its middle kept."""
    if tile < 1:
        raise OffroadIrlError(f"tile must be at least 1 cell, got {tile}")
    c, h, w = features.shape
    out = np.empty((h, w), np.float32)
    m = model.halo
    for r0 in range(0, h, tile):
        r1 = min(h, r0 + tile)
        a0, a1 = max(0, r0 - m), min(h, r1 + m)
        for c0 in range(0, w, tile):
            c1 = min(w, c0 + tile)
            b0, b1 = max(0, c0 - m), min(w, c1 + m)
            got = model.run(features[None, :, a0:a1, b0:b1])[0]
            out[r0:r1, c0:c1] = got[r0 - a0:r1 - a0, c0 - b0:c1 - b0]
    return out


def check_channels(model: CostModel, map_: DriveMap, where: str) -> None:
    """A model whose channels the drive cannot provide is an error naming them."""
    missing = map_.missing(model.channels)
    if missing:
        known = [*CHANNELS, *(LABEL_PREFIX + n for n in DETECTED_LABELS)]
        raise OffroadIrlError(
            f"{where}: the model ({model.source}) needs the channel"
            f"{'s' if len(missing) > 1 else ''} {', '.join(missing)}, which a drive's LiDAR "
            f"map cannot provide (it provides {', '.join(known)}); the simulator's truth "
            "labels are no input a vehicle has")


def utm_epsg(lat: float, lon: float) -> int:
    """The EPSG code of WGS 84 / UTM in the zone of a point: 32600 + zone north of the
    equator, 32700 + zone south (the regular 6-degree zones; the Norway and Svalbard
    exceptions are not applied)."""
    zone = min(60, int(np.floor((lon + 180.0) / 6.0)) + 1)
    return (32600 if lat >= 0 else 32700) + zone


def to_utm(cost: np.ndarray, map_: DriveMap) -> tuple[np.ndarray, Any, int]:
    """The map's cost resampled onto a north-up UTM grid of the map's resolution (nearest
    cell; NaN where unseen or off the map): (rows, cols) float32, its affine transform and
    the EPSG code."""
    from rasterio.crs import CRS
    from rasterio.transform import from_origin
    from rasterio.warp import transform as warp

    from offroad_data.mapping.geodesy import enu_to_geodetic, geodetic_to_enu

    d = map_.datum
    epsg = utm_epsg(d.lat, d.lon)
    utm, wgs = CRS.from_epsg(epsg), CRS.from_epsg(4326)
    h, w = map_.shape
    res = map_.resolution
    # the map's outline in UTM: its edges, every 8 cells (the convergence bends nothing at
    # this scale, but the outline is then exact whatever the map's size)
    rr = np.r_[np.arange(0, h, 8), h]
    cc = np.r_[np.arange(0, w, 8), w]
    edge = np.concatenate([np.column_stack([cc, np.zeros_like(cc)]),
                           np.column_stack([cc, np.full_like(cc, h)]),
                           np.column_stack([np.zeros_like(rr), rr]),
                           np.column_stack([np.full_like(rr, w), rr])]).astype(float)
    xy = (map_.T_world_grid @ np.column_stack([edge, np.ones(len(edge))]).T)[:2].T
    lat, lon, _ = enu_to_geodetic(np.column_stack([xy, np.zeros(len(xy))]), d.lat, d.lon,
                                  d.alt)
    ex, ny = (np.asarray(v) for v in warp(wgs, utm, lon, lat))
    west, east = np.floor(ex.min() / res) * res, np.ceil(ex.max() / res) * res
    south, north = np.floor(ny.min() / res) * res, np.ceil(ny.max() / res) * res
    cols, rows = int(round((east - west) / res)), int(round((north - south) / res))
    affine = from_origin(west, north, res, res)
    # every UTM cell's centre, to latitude and longitude, to ENU, to a cell of the map
    ux = west + (np.arange(cols) + 0.5) * res
    uy = north - (np.arange(rows) + 0.5) * res
    gx, gy = np.meshgrid(ux, uy)
    lon_c, lat_c = (np.asarray(v) for v in warp(utm, wgs, gx.ravel(), gy.ravel()))
    enu = geodetic_to_enu(lat_c, lon_c, np.full(lat_c.shape, d.alt), d.lat, d.lon, d.alt)
    inv = np.linalg.inv(map_.T_world_grid)
    g = inv @ np.column_stack([enu[:, :2], np.ones(len(enu))]).T
    col, row = np.floor(g[0]).astype(int), np.floor(g[1]).astype(int)
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.full(rows * cols, np.nan, np.float32)
    out[ok] = cost[row[ok], col[ok]]
    return out.reshape(rows, cols), affine, epsg


def write_geotiff(path: Path, cost: np.ndarray, map_: DriveMap) -> int:
    """``cost.tif`` (see the module's doc); returns its EPSG code."""
    try:
        import rasterio
    except ImportError as err:
        raise OffroadIrlError("cost.tif needs rasterio: pip install -e '.[deploy]'") from err
    grid, affine, epsg = to_utm(cost, map_)
    tmp = path.with_name(f".{path.name}.tmp")
    with rasterio.open(tmp, "w", driver="GTiff", height=grid.shape[0], width=grid.shape[1],
                       count=1, dtype="float32", crs=rasterio.crs.CRS.from_epsg(epsg),
                       transform=affine, nodata=np.nan, compress="deflate", tiled=True) as f:
        f.write(grid, 1)
        f.set_band_description(1, "traversability cost (learned, > 0)")
        f.update_tags(units="cost per cell", tool=f"offroad-irl {__version__}")
    tmp.replace(path)
    return epsg


def write_png(path: Path, cost: np.ndarray, map_: DriveMap, title: str) -> None:
    """``cost.png``: the cost north up (the map's grid is east-north), unseen cells grey,
    a colour bar, the driven trajectory; axes in metres east and north of the datum."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = map_.shape
    T = map_.T_world_grid
    x0, y1 = T[0, 2], T[1, 2]  # the north-west corner
    extent = (x0, x0 + w * T[0, 0], y1 + h * T[1, 1], y1)
    aspect = h / max(w, 1)
    fig, ax = plt.subplots(figsize=(9, max(3.0, min(12.0, 9 * aspect)) + 0.6), dpi=110)
    ax.set_facecolor("0.82")
    finite = cost[np.isfinite(cost)]
    vmax = float(np.percentile(finite, 99)) if finite.size else 1.0
    im = ax.imshow(np.ma.masked_invalid(cost), extent=extent, cmap="magma", vmin=0.0,
                   vmax=vmax, interpolation="nearest")
    tr = map_.trajectory
    ax.plot(tr[:, 0], tr[:, 1], color="cyan", lw=0.8, label="driven trajectory")
    ax.plot(tr[0, 0], tr[0, 1], "o", color="cyan", ms=4)
    ax.set_xlabel("east of the datum (m)")
    ax.set_ylabel("north of the datum (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    fig.colorbar(im, ax=ax, shrink=0.8, label="learned cost (grey: unseen)")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def truth_figures(cost: np.ndarray, truth: dict[str, np.ndarray], m: DriveMap
                  ) -> dict[str, Any]:
    """How well the map tells the true pits from the true flat road (seen cells only), as
    ``offroad-irl eval``'s cost figures define them on scenes: the AUC (the probability that
    a pit cell costs more than a road cell) and the mean costs, over the whole map and over
    the cells within ``CORRIDOR_M`` of the driven trajectory (what the scenes' windows
    cover; farther road is seen only at long range, more thinly)."""
    pit_all = truth["negative"] & m.seen
    road_all = truth["road"] & ~truth["negative"] & ~truth["positive"] & m.seen
    out: dict[str, Any] = {}
    for key, near in (("map", np.ones(m.shape, bool)), ("corridor", m.distance <= CORRIDOR_M)):
        pit, road = pit_all & near, road_all & near
        fig: dict[str, Any] = {"pit_cells": int(pit.sum()), "road_cells": int(road.sum())}
        if pit.any() and road.any():
            fig.update(pit_cost=float(cost[pit].mean()), road_cost=float(cost[road].mean()),
                       auc=auc(cost[pit], cost[road]))
        out[key] = fig
    out["corridor_m"] = CORRIDOR_M
    return out


def costmap(model: str | Path, inputs: Any, out: str | Path, build_cfg: Any, *,
            engine: str = "torch", device: str = "cpu", tile: int = TILE,
            overwrite: bool = False, progress: bool = False) -> dict[str, Any]:
    """Map the drive (a list of bag files, or a KITTI drive), run the model over the whole
    map and write ``FILES`` into ``out``; returns costmap.json's content."""
    from offroad_data.dataset.build import map_drive
    from offroad_data.ingest.kitti import KittiDrive

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OffroadIrlError(f"--out {out} is a file, not a folder")
    if (out / "cost.npz").exists() and not overwrite:
        raise OffroadIrlError(f"{out} already holds a cost map; pass --overwrite to replace "
                              "it, or choose another folder")
    where = inputs.folder if isinstance(inputs, KittiDrive) else ", ".join(map(str, inputs))
    net = load_model(model, engine, device)
    times: dict[str, float] = {}
    t = time.perf_counter()
    result = map_drive(inputs, build_cfg.map, progress)
    times["map_s"] = time.perf_counter() - t
    t = time.perf_counter()
    m = drive_map(result, build_cfg)
    check_channels(net, m, str(where))
    features = m.stack(net.channels)
    times["channels_s"] = time.perf_counter() - t
    t = time.perf_counter()
    cost = tiled_cost(net, features, tile)
    times["network_s"] = time.perf_counter() - t
    cost = np.where(m.seen, cost, np.nan).astype(np.float32)
    out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    epsg = None
    if m.datum is not None:
        epsg = write_geotiff(out / "cost.tif", cost, m)
    d = m.datum
    datum = [d.lat, d.lon, d.alt] if d is not None else [np.nan] * 3
    tmp = out / ".cost.npz.tmp.npz"
    np.savez_compressed(tmp, cost=cost, seen=m.seen, T_world_grid=m.T_world_grid,
                        trajectory=m.trajectory, datum=np.asarray(datum, np.float64),
                        channels=np.asarray(net.channels))
    tmp.replace(out / "cost.npz")
    src = Path(net.source)
    label = src.parent.name if src.is_file() else src.name
    write_png(out / "cost.png", cost, m, f"{Path(where).name}: learned cost ({label}), north up")
    times["write_s"] = time.perf_counter() - t
    report: dict[str, Any] = {
        "model": net.source, "engine": net.engine, "inputs": [str(where)],
        "channels": net.channels, "grid": {**_grid(m), "T_world_grid": m.T_world_grid.tolist()},
        "datum": None if d is None else {"lat": d.lat, "lon": d.lon, "alt": d.alt},
        "epsg": epsg, "files": [f for f in FILES if (out / f).exists() or f == "costmap.json"],
        "cost": _percentiles(cost), "timings_s": times, "tool": f"offroad-irl {__version__}"}
    if not isinstance(inputs, KittiDrive):
        from offroad_data.groundtruth import Truth

        truth = Truth.of_bag(Path(inputs[0]))
        if truth is not None:
            report["truth"] = truth_figures(cost, truth_on_map(truth, result, m), m)
    if epsg is None:
        report["note"] = ("no cost.tif: the drive has no datum (no GNSS fix); give --datum "
                          "LAT,LON,ALT to georeference it")
    atomic_write(out / "costmap.json", json.dumps(report, indent=2) + "\n")
    return report


def _grid(m: DriveMap) -> dict[str, Any]:
    h, w = m.shape
    return {"height": h, "width": w, "resolution_m": m.resolution,
            "seen_share": float(m.seen.mean())}


def _percentiles(cost: np.ndarray) -> dict[str, float]:
    finite = cost[np.isfinite(cost)]
    if not finite.size:
        return {}
    p = np.percentile(finite, [1, 50, 99])
    return {"p1": float(p[0]), "median": float(p[1]), "p99": float(p[2])}
