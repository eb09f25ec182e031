"""``offroad-irl``: train, evaluate and plan with deep MaxEnt IRL cost functions, and run the
paper's study. Each command parses its options, calls one library function and turns the
packages' errors into ``ERROR: ...`` and exit code 1."""

from __future__ import annotations

import json
from pathlib import Path

import click

from cli.common import config_option, fail, overwrite_option, quiet_option
from cli.mapoptions import map_options as _map_options
from offroad_data.errors import OffroadDataError
from offroad_irl import __version__
from offroad_irl.choices import DEVICES, ENGINES, MODELS
from offroad_irl.errors import OffroadIrlError

# The two packages' exception roots: a bad dataset is the data package's error, a bad run or
# an unplannable scene the learning package's (PlanningError is one of those).
ERRORS = (OffroadIrlError, OffroadDataError)
device_option = click.option("--device", type=click.Choice(DEVICES), default=DEVICES[0],
                             show_default=True, help="Where to plan: auto is cuda if there is one.")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="offroad-irl")
def main() -> None:
    """Deep maximum-entropy IRL with vehicle kinematics (RL ConvNet and Svf ConvNet)."""


@main.command()
@click.argument("data", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "out", required=True, type=click.Path(path_type=Path),
              help="Run folder: checkpoint.pt, metrics.jsonl, config.json.")
@config_option("a [train] section (see docs/irl.md)")
@click.option("--model", type=click.Choice(MODELS), default=None,
              help="Planner on the kinematic lattice (default) or position-only (baseline).")
@click.option("--iterations", type=click.IntRange(min=1), default=None,
              help="Gradient steps in all (default 300).")
@device_option
@click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint.")
@overwrite_option("a run already in --out")
@click.option("--distributed", is_flag=True,
              help="One rank of a torchrun job (DDP: gloo on CPU, nccl on cuda:LOCAL_RANK); "
                   "each step's batch is split over the ranks (docs/irl.md).")
@click.option("--dist-timeout", type=click.FloatRange(min=1), default=1800.0, show_default=True,
              help="With --distributed: seconds a rank waits for the others before failing.")
@quiet_option
def train(data: tuple[Path, ...], out: Path, config_file: Path | None, model: str | None,
          iterations: int | None, device: str, resume: bool, overwrite: bool,
          distributed: bool, dist_timeout: float, quiet: bool) -> None:
    """Train a cost function on the 'train' scenes of DATA (one or more datasets)."""
    from offroad_irl.checkpoints import resume_config
    from offroad_irl.train import train as run
    from offroad_irl.train import train_distributed
    from offroad_irl.trainconfig import load_train_config

    if resume and overwrite:
        raise click.UsageError("--resume and --overwrite exclude each other")

    def config():  # read on rank 0 alone in a distributed run
        if resume and config_file is None and model is None:
            return resume_config(out, iterations)
        return load_train_config(config_file, model=model, iterations=iterations)

    try:
        if distributed:
            last = train_distributed(list(data), out, config, device=device, resume=resume,
                                     overwrite=overwrite, progress=not quiet,
                                     timeout_s=dist_timeout)
        else:
            last = run(list(data), out, config(), device=device, resume=resume,
                       overwrite=overwrite, progress=not quiet)
    except ERRORS as err:
        fail(err)
    if last is None:  # a rank other than 0: rank 0 reports
        return
    fig = ", ".join(f"{k} {last[k]:.3f}" for k in ("loss", "expert_reward", "policy_reward",
                                                  "val_hd_cells") if k in last)
    click.echo(f"{out}: step {last.get('step', '?')}: {fig}")


@main.command(name="eval")
@click.argument("run", type=click.Path(path_type=Path))
@click.argument("data", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--split", default="test", show_default=True,
              help="Scenes to evaluate: test, val, train or all.")
@click.option("--samples", type=click.IntRange(min=1), default=None,
              help="Sampled paths per scene (default: the run's, 30).")
@device_option
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def eval_(run: Path, data: tuple[Path, ...], split: str, samples: int | None, device: str,
          as_json: bool) -> None:
    """Hausdorff distance of sampled paths to the expert's, reach rate, obstacle crossings."""
    from offroad_irl.evaluate import evaluate, format_evaluation

    try:
        result = evaluate(run, list(data), split=split, device=device, samples=samples)
    except ERRORS as err:
        fail(err)
    click.echo(json.dumps(result, indent=2) if as_json else format_evaluation(result))


@main.command()
@click.argument("run", type=click.Path(path_type=Path))
@click.argument("data", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--scene", "scene_id", default=None,
              help="Scene id (see offroad-data inspect); default: the first scene.")
@click.option("--out", "png", required=True, type=click.Path(path_type=Path),
              help="PNG to write.")
@click.option("--samples", type=click.IntRange(min=1), default=30, show_default=True)
@device_option
def plan(run: Path, data: tuple[Path, ...], scene_id: str | None, png: Path, samples: int,
         device: str) -> None:
    """Features, cost map, visitation and planned paths of one scene, side by side."""
    from offroad_irl.figures import plan_figure

    try:
        path = plan_figure(run, list(data), scene_id, png, device=device, samples=samples)
    except ERRORS as err:
        fail(err)
    click.echo(f"wrote {path} ({scene_id or 'the first scene'})")


@main.command()
@click.argument("run", type=click.Path(path_type=Path, file_okay=False))
@click.option("--out", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="Folder for the cost function: checkpoint.pt (or cost.onnx) and "
                   "config.json.")
@click.option("--format", "fmt", type=click.Choice(["torch", "onnx"]), default="torch",
              show_default=True,
              help="torch: a checkpoint plan and eval read; onnx: the network as cost.onnx "
                   "(any window size) for an ONNX runtime (the deploy extra).")
@overwrite_option("a cost function already in --out")
def export(run: Path, out: Path, fmt: str, overwrite: bool) -> None:
    """Ship a trained cost function: RUN's best.pt (else its last checkpoint) without the
    optimizer state, a few hundred KB, which plan and eval read like a run; or, with
    --format onnx, its network as an ONNX file checked against torch with onnxruntime."""
    from offroad_irl.checkpoints import export_model

    try:
        if fmt == "onnx":
            from offroad_irl.onnxnet import export_onnx

            meta = export_onnx(run, out, overwrite=overwrite)
        else:
            meta = export_model(run, out, overwrite=overwrite)
    except ERRORS as err:
        fail(err)
    extra = (f"; onnxruntime within {meta['check']['max_abs_difference']:.1e} of torch"
             if fmt == "onnx" else "")
    click.echo(f"wrote {out} (step {meta['step']} of {run}, {meta['lattice']} lattice, "
               f"{len(meta['channels'])} channels{extra})")


@main.command()
@click.argument("model", type=click.Path(path_type=Path))
@click.option("--bag", "bags", multiple=True, type=click.Path(path_type=Path),
              help="A ROS1 .bag (repeat for the parts of a split bag) or a ROS2 bag folder.")
@click.option("--kitti", type=click.Path(path_type=Path), default=None,
              help="A KITTI raw drive folder instead of a bag.")
@click.option("--out", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="Folder for cost.tif, cost.png, cost.npz and costmap.json.")
@config_option("a [build] section: the mapping and detectors, as offroad-data build reads it")
@_map_options
@click.option("--engine", type=click.Choice(ENGINES), default=ENGINES[0], show_default=True,
              help="Run the network with torch, or with onnxruntime (MODEL an ONNX export, or "
                   "exported on the fly; the deploy extra).")
@device_option
@click.option("--tile", type=click.IntRange(min=16), default=None,
              help="Cells of a tile's side (default 512): the network runs a tile at a time.")
@click.option("--online", is_flag=True,
              help="Replay the bag as the vehicle saw it: per sweep the online map, the window "
                   "ahead, its cost map and a path, written as a bag (replay.bag or replay/).")
@click.option("--goal-ahead", type=click.FloatRange(min=0.5), default=20.0, show_default=True,
              help="With --online: metres along the driven trajectory to each path's goal.")
@click.option("--video", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="With --online: an MP4 of one frame per sweep (height, cost, path).")
@click.option("--cost-max", type=click.FloatRange(min=0, min_open=True), default=None,
              help="With --online: the cost shown as 100 in the occupancy grid (default 20).")
@overwrite_option("a cost map already in --out")
@quiet_option
def costmap(model: Path, bags: tuple[Path, ...], kitti: Path | None, out: Path,
            config_file: Path | None, map_options: dict, no_register: bool, engine: str,
            device: str, tile: int | None, online: bool, goal_ahead: float, video: Path | None,
            cost_max: float | None, overwrite: bool, quiet: bool) -> None:
    """The traversability map of a whole drive by a learned cost function (MODEL: a run, an
    exported cost function or an ONNX export): a GeoTIFF in the datum's UTM zone, a PNG and
    an npz; with --online, the drive replayed sweep by sweep into a bag (docs/irl.md)."""
    from offroad_data.dataset.buildconfig import load_build_config
    from offroad_irl.costmap import TILE
    from offroad_irl.costmap import costmap as run

    if bool(bags) == (kitti is not None):
        fail(OffroadIrlError("give the bag (--bag) or a KITTI raw drive (--kitti), one of them"))
    if not online and (video is not None or cost_max is not None):
        fail(OffroadIrlError("--video and --cost-max go with --online"))
    if online and tile is not None:
        fail(OffroadIrlError("--tile is for the whole-drive map; --online runs the network "
                             "on one window a sweep"))
    try:
        cfg = load_build_config(config_file, register=False if no_register else None,
                                map_options=map_options)
        if kitti is not None:
            from offroad_data.ingest.kitti import open_drive

            inputs = open_drive(kitti, cfg.map.calib)
        else:
            inputs = list(bags)
        if online:
            from offroad_irl.replay import COST_MAX, replay

            rep = replay(model, inputs, out, cfg, goal_ahead=goal_ahead, video=video,
                         engine=engine, device=device, cost_max=cost_max or COST_MAX,
                         overwrite=overwrite, progress=not quiet)
            _say_replay(rep)
            return
        rep = run(model, inputs, out, cfg, engine=engine, device=device, tile=tile or TILE,
                  overwrite=overwrite, progress=not quiet)
    except ERRORS as err:
        fail(err)
    g = rep["grid"]
    click.echo(f"wrote {', '.join(rep['files'])} to {out}: {g['width']} x {g['height']} cells "
               f"of {g['resolution_m']:g} m, {g['seen_share']:.0%} seen"
               + (f", EPSG:{rep['epsg']}" if rep["epsg"] else "")
               + f"; {sum(rep['timings_s'].values()):.1f} s ({rep['engine']})")
    for key, what in (("map", "whole map"), ("corridor", "within "
                                              f"{rep.get('truth', {}).get('corridor_m')} m")):
        tr = rep.get("truth", {}).get(key, {})
        if "auc" in tr:
            click.echo(f"  against the simulator's truth, {what}: pit-vs-road AUC "
                       f"{tr['auc']:.3f} ({tr['pit_cells']} pit cells, {tr['road_cells']} "
                       "road cells)")
    if "note" in rep:
        click.echo(f"  {rep['note']}")


def _say_replay(rep: dict) -> None:
    t = rep["timings_ms"]
    parts = ", ".join(f"{k} {t[k]['median']:.0f}" for k in
                      ("map", "channels", "labels", "network", "path") if k in t)
    click.echo(f"replayed {rep['sweeps']} sweeps of {rep['input']} into {rep['bag']} "
               f"(+{rep['copied_messages']} input messages): median ms per sweep {parts}; "
               f"cost map {t['costmap_hz']:.1f} Hz, with the path {t['path_hz']:.1f} Hz")
    if rep.get("video"):
        click.echo(f"  video {rep['video']['file']}: {rep['video']['frames']} frames")
    pits = rep.get("pits", {})
    for before in ("5", "10"):
        share = pits.get(f"entered_share_{before}m")
        if share is not None:
            click.echo(f"  against the simulator's truth: the path planned {before} m before a "
                       f"pit enters it for {share:.0%} of {pits[f'judged_{before}m']} pits")


@main.command()
@click.option("--config", "config_file", required=True, type=click.Path(path_type=Path),
              help="Study config (experiments/paper.toml).")
@click.option("--out", required=True, type=click.Path(path_type=Path),
              help="Folder for datasets, runs, evaluations and results.md.")
@click.option("--quick", is_flag=True, help="The [quick] profile: a smoke test of every stage.")
@click.option("--data-from", "data_from", default=None,
              type=click.Path(path_type=Path, file_okay=False),
              help="Use the drives and E1-E4 of another study's --out (same drives, split and "
                   "synth config) and only train, evaluate and report here: an ablation.")
def experiment(config_file: Path, out: Path, quick: bool, data_from: Path | None) -> None:
    """Run (or resume) the paper's study: drives, E1-E4, training, evaluation, results.md."""
    from offroad_irl.study import run_study

    try:
        md = run_study(config_file, out, quick=quick, data_from=data_from)
    except ERRORS as err:
        fail(err)
    click.echo(f"results: {md}")


if __name__ == "__main__":
    main()
