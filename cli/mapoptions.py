"""The mapping stage's options, shared by ``offroad-data map``, ``build`` and ``inspect BAG
--png``: the same names, checks and help everywhere."""

from __future__ import annotations

import functools
from pathlib import Path

import click


def datum(ctx: click.Context, param: click.Parameter, value: str | None
           ) -> tuple[float, float, float] | None:
    """``--datum LAT,LON,ALT``: degrees and metres, checked."""
    if value is None:
        return None
    try:
        lat, lon, alt = (float(v) for v in value.split(","))
    except ValueError as err:
        raise click.BadParameter(f"expected LAT,LON,ALT in degrees and metres, got {value!r}",
                                 ctx, param) from err
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and abs(alt) < 1e5):
        raise click.BadParameter(f"latitude must be in [-90, 90], longitude in [-180, 180] "
                                 f"degrees and the altitude finite metres, got {value!r}",
                                 ctx, param)
    return lat, lon, alt


def map_options(f):
    """The mapping stage's options, shared by ``map``, ``build`` and ``inspect BAG --png``;
    the command gets them as one ``map_options`` dict of ``MapConfig`` fields (None where
    not given) and ``no_register``."""
    options = [
        click.option("--lidar-topic", default=None,
                     help="PointCloud2 or VelodyneScan topic (default: the only one)."),
        click.option("--gnss-topic", default=None, help="NavSatFix topic."),
        click.option("--imu-topic", default=None, help="Imu topic (orientation)."),
        click.option("--odom-topic", default=None,
                     help="nav_msgs/Odometry topic (another pose source)."),
        click.option("--calib", type=click.Path(path_type=Path), default=None,
                     help="TOML file of extrinsics; overrides /tf_static."),
        click.option("--lidar-calib", type=click.Path(path_type=Path), default=None,
                     help="Per-laser calibration YAML of the Velodyne (for raw packets)."),
        click.option("--datum", default=None, callback=datum,
                     help="LAT,LON,ALT of the world origin (default: first fix)."),
        click.option("--no-register", is_flag=True, help="Keep the GNSS/IMU poses (no ICP)."),
        click.option("--no-deskew", is_flag=True,
                     help="Use the clouds as they are (no motion correction)."),
    ]
    names = ("lidar_topic", "gnss_topic", "imu_topic", "odom_topic", "calib", "lidar_calib",
             "datum", "no_deskew")

    @functools.wraps(f)
    def collect(**kwargs):
        got = {k: kwargs.pop(k) for k in names}
        for key in ("calib", "lidar_calib"):
            got[key] = str(got[key]) if got[key] is not None else None
        got["deskew"] = False if got.pop("no_deskew") else None
        return f(map_options=got, **kwargs)

    for option in reversed(options):
        collect = option(collect)
    return collect


def map_config(map_options: dict, no_register: bool):
    """``MapConfig`` of the defaults and the mapping options given."""
    from dataclasses import replace

    from offroad_data.mapping.chain import MapConfig
    from offroad_data.mapping.register import RegisterConfig

    given = {k: v for k, v in map_options.items() if v is not None}
    return replace(MapConfig(register=RegisterConfig(enabled=not no_register)), **given)
