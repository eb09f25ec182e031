"""``offroad-data``: simulate drives, map and build bags into scene datasets, synthesize and
split them, inspect and draw bags and datasets, upgrade old datasets (``cli.upgrade``). Each
command parses its options, calls one library function and turns the package's error into
``ERROR: ...`` and exit code 1."""

from __future__ import annotations

import json
from pathlib import Path

import click

from cli.common import config_option, fail, labels_option, overwrite_option, quiet_option
from cli.mapoptions import map_config as _map_config
from cli.mapoptions import map_options as _map_options
from cli.upgrade import upgrade
from offroad_data import OffroadDataError, __version__
from offroad_data.choices import EXECUTORS, MAP_MODES, SYNTH_BEHAVIORS
from offroad_data.sim.config import COMPRESSIONS, FORMATS, LIDAR_FORMATS, SCENARIOS, STORAGES

ALL_COMPRESSIONS = sorted({c for cs in COMPRESSIONS.values() for c in cs})


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="offroad-data")
def main() -> None:
    """Turn off-road driving logs into scene datasets for traversability IRL."""


@main.command()
@click.option("--out", "out", required=True, type=click.Path(path_type=Path),
              help="Bag to write: a .bag file (ros1) or a bag folder (ros2).")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="World and noise seed.")
@click.option("--scenario", type=click.Choice(SCENARIOS),
              default=None, help="Road without pits, with pits, or alternating stretches.")
@click.option("--duration", type=float, default=None, help="Seconds of driving.")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default=None,
              help="ROS1 .bag or ROS2 bag folder (sqlite3).")
@click.option("--scan-rate", type=float, default=None,
              help="Published LiDAR sweeps per second (at most the 10 Hz rotation rate).")
@click.option("--compression", type=click.Choice(ALL_COMPRESSIONS), default=None,
              help="Chunk compression: lz4 or bz2 for ros1, zstd for ros2.")
@click.option("--storage", type=click.Choice(STORAGES), default=None,
              help="ROS2 storage plugin (default sqlite3).")
@click.option("--lidar-format", type=click.Choice(LIDAR_FORMATS), default=None,
              help="LiDAR sweeps as sensor_msgs/PointCloud2 on /velodyne_points (default) or "
                   "as raw HDL-64E packets (velodyne_msgs/VelodyneScan) on /velodyne_packets.")
@config_option("[terrain], [road], [lidar], ... sections")
@overwrite_option("an existing bag and truth folder")
@quiet_option
def simulate(out: Path, seed: int | None, scenario: str | None, duration: float | None,
             fmt: str | None, scan_rate: float | None, compression: str | None,
             storage: str | None, lidar_format: str | None, config_file: Path | None,
             overwrite: bool, quiet: bool) -> None:
    """Simulate an off-road drive: a bag with HDL-64E clouds, GNSS, IMU, and ground truth."""
    from offroad_data.sim.config import load_config, with_options
    from offroad_data.sim.simulate import simulate as run

    try:
        config = with_options(load_config(config_file), seed=seed, scenario=scenario,
                              duration=duration, scan_rate=scan_rate, format=fmt,
                              storage=storage, compression=compression,
                              lidar_format=lidar_format)
        summary = run(config, out, overwrite=overwrite, progress=not quiet)
    except OffroadDataError as err:
        fail(err)
    click.echo(
        f"wrote {summary.bag} ({summary.bag_bytes / 1e6:.1f} MB): {summary.scans} scans, "
        f"{summary.points} points, {summary.gnss} GNSS fixes, {summary.imu} IMU samples, "
        f"{summary.distance_m:.1f} m driven, {summary.pits} pits, in {summary.wall_s:.1f} s"
    )
    click.echo(f"ground truth in {summary.truth}")


@main.command("map")
@click.option("--bag", "bags", multiple=True, type=click.Path(path_type=Path),
              help="A ROS1 .bag (repeat for the parts of a split bag) or a ROS2 bag folder.")
@click.option("--kitti", type=click.Path(path_type=Path), default=None,
              help="A KITTI raw drive folder (YYYY_MM_DD_drive_NNNN_sync or _extract) instead "
                   "of a bag; --calib names its calib_imu_to_velo.txt (default: the date "
                   "folder's).")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Output folder.")
@_map_options
@overwrite_option("an existing output folder")
@quiet_option
def map_command(bags: tuple[Path, ...], kitti: Path | None, out: Path, map_options: dict,
                no_register: bool, overwrite: bool, quiet: bool) -> None:
    """Registered poses (TUM) and a height map from a bag or a KITTI raw drive."""
    from offroad_data.mapping.chain import map_bags

    if bool(bags) == (kitti is not None):
        fail(OffroadDataError("give the bag (--bag) or a KITTI raw drive (--kitti), one of "
                              "them"))
    try:
        config = _map_config(map_options, no_register)
        if kitti is not None:
            from offroad_data.ingest.kitti import open_drive

            inputs = open_drive(kitti, config.calib)
        else:
            inputs = list(bags)
        result = map_bags(inputs, out, config, overwrite=overwrite, progress=not quiet)
    except OffroadDataError as err:
        fail(err)
    recs = result.records
    used = sum(r.used_icp for r in recs)
    what = "KITTI drive" if kitti is not None else "bag"
    click.echo(f"mapped {len(recs)} scans ({used} refined by ICP) of {result.bag_seconds:.1f} s "
               f"of {what} into {out}: {result.heightmap.chunks} map chunks")
    for line in result.report.lines():
        click.echo(f"  skipped or fixed: {line}")


@main.command()
@click.option("--bag", "bags", multiple=True, type=click.Path(path_type=Path),
              help="A ROS1 .bag or a ROS2 bag folder; repeat for several drives.")
@click.option("--kitti", "drives", multiple=True, type=click.Path(path_type=Path),
              help="A KITTI raw drive folder (YYYY_MM_DD_drive_NNNN_sync or _extract); repeat "
                   "for several drives.")
@click.option("--out", required=True,
              help="Dataset folder, or a pyarrow.fs URI (s3://bucket/prefix, gs://..., "
                   "hdfs://..., file://...).")
@click.option("--map", "map_mode", type=click.Choice(MAP_MODES), default=None,
              help="Window content as seen on entering (online, the default) or from the whole "
                   "drive.")
@click.option("--spacing", type=click.FloatRange(min=0.5), default=None,
              help="Metres of travel between windows (default 5).")
@config_option("[build], [build.map], [build.detector], [build.scenes.windows] ... sections "
               "(see docs/dataset.md); the options override it")
@_map_options
@click.option("--jobs", type=click.IntRange(min=1), default=None,
              help="Bags mapped at once, in separate processes (default 1); with --executor ray "
                   "and no --ray-address, the CPUs of the local Ray (default: all cores).")
@click.option("--executor", type=click.Choice(EXECUTORS), default="local",
              help="Where the bags are built: on this machine (local), or each bag a Ray task "
                   "(ray; needs pip install -e \".[ray]\").")
@click.option("--ray-address", default=None,
              help="The Ray cluster to run on (auto: the one `ray start` joined this machine "
                   "to); default: start a local Ray. The bags and a folder --out must be seen at "
                   "the same path by every worker.")
@overwrite_option("an existing dataset")
@quiet_option
def build(bags: tuple[Path, ...], drives: tuple[Path, ...], out: str, map_mode: str | None,
          spacing: float | None, config_file: Path | None, map_options: dict,
          no_register: bool, jobs: int | None, executor: str, ray_address: str | None,
          overwrite: bool, quiet: bool) -> None:
    """Scene windows with the expert's demonstrations, as Parquet shards."""
    from offroad_data.dataset.build import build_dataset
    from offroad_data.dataset.buildconfig import load_build_config
    from offroad_data.ingest.bags import expand_bags

    if not bags and not drives:
        fail(OffroadDataError("give at least one bag (--bag) or KITTI raw drive (--kitti)"))
    try:
        cfg = load_build_config(config_file, map_mode=map_mode, spacing=spacing,
                                register=False if no_register else None,
                                map_options=map_options)
        summary = build_dataset(expand_bags(bags), out, cfg, overwrite=overwrite,
                                progress=not quiet, jobs=jobs,
                                kitti=expand_bags(drives, "--kitti"), executor=executor,
                                ray_address=ray_address)
    except OffroadDataError as err:
        fail(err)
    tags = ", ".join(f"{k} {v}" for k, v in sorted(summary.by_tag.items())) or "none"
    inputs = " and ".join(f"{n} {what}" for n, what in
                          ((len(summary.bags), "bag(s)"), (len(summary.drives), "KITTI drive(s)"))
                          if n) or "0 bag(s)"
    click.echo(f"wrote {summary.scenes} scenes from {inputs} to {out} (tags: {tags})")
    for why, n in sorted(summary.skipped.items()):
        click.echo(f"  windows skipped, {why}: {n}")
    for bag, counts in summary.ingest.items():
        for what, n in sorted(counts.items()):
            if n:
                click.echo(f"  {bag}: skipped or fixed: {what}: {n}")


@main.command()
@click.argument("folder", type=click.Path(path_type=Path))
def validate(folder: Path) -> None:
    """Check a dataset whole: info.json, every shard's schema, lattice and checksums."""
    from offroad_data.dataset.inspect import validate_dataset

    try:
        report = validate_dataset(folder)
    except OffroadDataError as err:
        fail(err)
    click.echo(report)


@main.command()
@click.argument("src", type=click.Path(path_type=Path))
@click.option("--behavior", required=True, type=click.Choice(SYNTH_BEHAVIORS),
              help="The demonstration to synthesize (see docs/dataset.md).")
@click.option("--out", "dst", required=True, type=click.Path(path_type=Path),
              help="Dataset folder to write (SRC is never modified).")
@labels_option("of the behaviour")
@config_option("a [synth] section")
@overwrite_option("a dataset already in --out")
@quiet_option
def synth(src: Path, behavior: str, dst: Path, labels: str, config_file: Path | None,
          overwrite: bool, quiet: bool) -> None:
    """Re-demonstrate SRC's negative-obstacle scenes with another behaviour."""
    from offroad_data.demos.synthio import format_synth_summary, load_synth_config, synth_dataset

    try:
        summary = synth_dataset(src, dst, behavior, labels=labels,
                                cfg=load_synth_config(config_file), overwrite=overwrite,
                                progress=not quiet)
    except OffroadDataError as err:
        fail(err)
    click.echo(format_synth_summary(summary, dst))


@main.command()
@click.argument("data", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", required=True, type=click.Path(path_type=Path),
              help="Folder for E1, E2, E3, E4 and split.json.")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="Which stretches test.")
@click.option("--test-fraction", type=click.FloatRange(0.01, 0.9), default=None,
              help="Share of negative-obstacle scenes held out (default 0.3).")
@click.option("--val-fraction", type=click.FloatRange(0.0, 0.5), default=None,
              help="Share of scenes held out for validation, where stretches allow (default "
                   "0.15).")
@click.option("--stretch-m", type=click.FloatRange(min=1.0), default=None,
              help="Metres of drive in one stretch (default 60).")
@labels_option("for E3 and E4")
@config_option("[split] and [synth] sections")
@overwrite_option("E1-E4 already in --out")
@quiet_option
def split(data: tuple[Path, ...], out: Path, seed: int | None, test_fraction: float | None,
          val_fraction: float | None, stretch_m: float | None, labels: str,
          config_file: Path | None, overwrite: bool, quiet: bool) -> None:
    """Build the experiment datasets E1-E4 of the paper's Table I from built datasets."""
    from offroad_data.demos.split import format_split_report, load_split_config, split_experiments
    from offroad_data.demos.synthio import load_synth_config

    try:
        cfg = load_split_config(config_file, seed=seed, test_fraction=test_fraction,
                                val_fraction=val_fraction, stretch_m=stretch_m)
        report = split_experiments(list(data), out, split=cfg,
                                   synth=load_synth_config(config_file), labels=labels,
                                   overwrite=overwrite, progress=not quiet)
    except OffroadDataError as err:
        fail(err)
    click.echo(format_split_report(report, out))


@main.command()
@click.argument("folders", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", required=True, type=click.Path(path_type=Path), help="PNG to write.")
@click.option("--scene", "scene_id", default=None,
              help="One scene by id; with several datasets, every behaviour of it on one map.")
@click.option("--grid", default="4x4", help="Contact sheet of ROWSxCOLS scenes.")
def render(folders: tuple[Path, ...], out: Path, scene_id: str | None, grid: str) -> None:
    """Draw a scene (or a contact sheet): height map, trajectory, lattice path, obstacles.

    With --scene and more than one dataset (say shards/ and its synth outputs), the scene's
    demonstrations of every behaviour are drawn on its one height map.
    """
    from offroad_data.dataset.pictures import render_behaviors, render_dataset

    try:
        rows, cols = (int(v) for v in grid.lower().split("x"))
    except ValueError:
        fail(OffroadDataError(f"--grid must look like 4x4, got {grid!r}"))
    try:
        if len(folders) > 1:
            if scene_id is None:
                raise OffroadDataError("several datasets need --scene (the one to compare)")
            render_behaviors(list(folders), out, scene_id)
        else:
            render_dataset(folders[0], out, scene_id=scene_id, grid=(rows, cols))
    except OffroadDataError as err:
        fail(err)
    click.echo(f"picture: {out}")


def _summary(make, fmt, as_json: bool) -> None:
    """Print what ``make()`` returns, as JSON or through ``fmt``; its error as ERROR."""
    try:
        got = make()
    except OffroadDataError as err:
        fail(err)
    click.echo(json.dumps(got, indent=2) if as_json else fmt(got))


@main.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option("--png", type=click.Path(path_type=Path), default=None,
              help="With a bag: also map it and draw its LiDAR height map (beside the ground "
                   "truth where the bag has it) to this PNG; the mapping options below apply.")
@click.option("--scene", "scene_id", default=None,
              help="With datasets: one scene's demonstrations of every behaviour in them.")
@click.option("--separability", is_flag=True,
              help="With a dataset with truth labels: each channel's AUC of pit against road "
                   "cells (and positive obstacles against road).")
@_map_options
@quiet_option
def inspect(paths: tuple[Path, ...], as_json: bool, png: Path | None,
            scene_id: str | None, separability: bool, map_options: dict, no_register: bool,
            quiet: bool) -> None:
    """Summarise a dataset folder, a bag (topics, rates, point-cloud layout, ground truth), or
    a KITTI raw drive (scans, OXTS records, rates, duration, calibration).

    With --scene (and one or more datasets, say shards/ and its synth outputs): that scene's
    demonstrations side by side, one line per behaviour. With a bag and --png: the LiDAR
    height map the mapping stage makes from the bag's own poses, and the ground truth beside
    it where the bag has one.
    """
    from offroad_data.ingest.baginfo import bag_info, format_bag_info

    if png is None and (no_register or any(v is not None for v in map_options.values())):
        fail(OffroadDataError("the mapping options (--lidar-topic, --calib, ...) apply to "
                              "inspect BAG --png only"))
    if scene_id is not None:
        from offroad_data.dataset.inspect import behaviour_summary, format_behaviour_summary

        _summary(lambda: behaviour_summary(list(paths), scene_id), format_behaviour_summary,
                 as_json)
        return
    if len(paths) > 1:
        fail(OffroadDataError("several paths need --scene (the scene to compare)"))
    path = paths[0]

    from offroad_data.dataset.shards import is_dataset, refuse_uri

    try:
        refuse_uri(path)
    except OffroadDataError as err:
        fail(err)
    if separability:
        from offroad_data.dataset.separability import format_separability
        from offroad_data.dataset.separability import separability as measure

        _summary(lambda: measure(path), format_separability, as_json)
        return
    if is_dataset(path):
        from offroad_data.dataset.inspect import dataset_summary, format_dataset_summary

        _summary(lambda: dataset_summary(path), format_dataset_summary, as_json)
        return
    from offroad_data.ingest.kitti import drive_info, format_drive_info, is_kitti_drive

    if is_kitti_drive(path):
        if png is not None:
            fail(OffroadDataError(f"{path}: --png draws bags only; map the KITTI drive with "
                                  "offroad-data map --kitti"))
        _summary(lambda: drive_info(path), format_drive_info, as_json)
        return
    try:
        info = bag_info(path)
        if png is not None:
            from offroad_data.dataset.bagpicture import render_bag

            render_bag(path, png, _map_config(map_options, no_register), progress=not quiet)
    except OffroadDataError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps(info.to_dict(), indent=2))
    else:
        click.echo(format_bag_info(info))
        if png is not None:
            click.echo(f"\npicture: {png}")


main.add_command(upgrade)

if __name__ == "__main__":
    main()
