"""results.md of a study: Table II (Hausdorff), the Fig. 8 claims, Table III (stage times),
and the training curves and scene figures (drawn by ``offroad_irl.figures``)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.atomic import atomic_write
from offroad_irl.choices import EXPERIMENTS
from offroad_irl.figures import scene_figure, training_curves

PAPER_HD = {"E1": (6.8803, 4.2696), "E2": (7.2213, 4.2000), "E3": (5.1404, 4.6698),
            "E4": (9.3647, 2.2606)}  # (Wulfmeier et al., ours), cells
PAPER_TIMES = {"RL": (0.2647, 0.7501, 0.3958), "Svf": (0.1635, 1.0671, 0.5161)}  # s


# where a missed target's gap is located (the full run's ablations)
GAPS = ("Where the toolkit's full run misses a target, its ablations locate the gap: "
        "docs/results/notes.md, \"Where the gaps are\", and docs/results/ablations/.")

TIMING_KEYS = ("kinematic_rl_s", "kinematic_svf_s", "wulfmeier_rl_s", "wulfmeier_svf_s",
               "kinematic_rl_length_s", "wulfmeier_rl_length_s")


def _read_timing(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {}


def record_stage(work: Path, stage: str, seconds: float) -> dict[str, Any]:
    """Add this call's wall time of ``stage`` to ``timing.json``: ``stages_wall_s`` holds the
    seconds spent on each stage over every call of the study (a resumed study adds what it
    ran), ``total_wall_s`` their sum."""
    path = work / "timing.json"
    doc = _read_timing(path)
    stages = doc.setdefault("stages_wall_s", {})
    stages[stage] = round(stages.get(stage, 0.0) + seconds, 1)
    doc["total_wall_s"] = round(sum(stages.values()), 1)
    atomic_write(path, json.dumps(doc, indent=2) + "\n")
    return doc


def stage_timing(work: Path, *, quick: bool = False) -> dict[str, Any]:
    """RL and Svf per sample at the paper's setting (100 x 100, 8 x 6, K 150, T 120, batch 5;
    the median of 3 runs): with the paper's reward per step and (``*_rl_length_s``) with the
    study's per cell of length (visitation does not depend on it), all 150 iterations, as the
    paper's (these random costs never let V settle, so the early stop would not end them
    sooner either). Kept in ``timing.json`` beside the stages' wall times; measured once per
    study folder."""
    import torch

    from offroad_data.lattice import Lattice
    from offroad_irl.planning import soft_value_iteration
    from offroad_irl.visitation import state_visitation

    path = work / "timing.json"
    doc = _read_timing(path)
    if all(k in doc for k in TIMING_KEYS):
        return doc
    torch.set_flush_denormal(True)
    gen = torch.Generator().manual_seed(0)
    lattice = Lattice.kinematic()
    reward = -(0.5 + 2.0 * torch.rand(5, 100, 100, generator=gen))
    goal = torch.tensor([[4, 95], [10, 10], [50, 50], [95, 60], [3, 3]])
    start = torch.tensor([[95, 5, 2], [90, 90, 3], [5, 50, 6], [5, 40, 7], [96, 96, 1]])
    out: dict[str, Any] = {}
    for name, holo in (("kinematic", False), ("wulfmeier", True)):
        lat = Lattice.holonomic() if holo else lattice
        st = start.clone()
        if holo:
            st[:, 2] = 0
        rl, rl_len, svf = [], [], []
        for _ in range(1 if quick else 3):
            t = time.perf_counter()
            _, _, lp = soft_value_iteration(reward, goal, lat, n_iter=150, tolerance=None)
            rl.append(time.perf_counter() - t)
            t = time.perf_counter()
            state_visitation(lp, st, goal, lat, n_steps=120)
            svf.append(time.perf_counter() - t)
            t = time.perf_counter()
            soft_value_iteration(reward, goal, lat, n_iter=150, move_reward="length",
                                 tolerance=None)
            rl_len.append(time.perf_counter() - t)
        out[f"{name}_rl_s"] = float(np.median(rl)) / 5
        out[f"{name}_svf_s"] = float(np.median(svf)) / 5
        out[f"{name}_rl_length_s"] = float(np.median(rl_len)) / 5
    out["threads"] = torch.get_num_threads()
    doc = {**_read_timing(path), **out}
    atomic_write(path, json.dumps(doc, indent=2) + "\n")
    return doc


def _fmt(x: float | None, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def _hd_of(ev: dict[str, Any], name: str) -> tuple[float, int, str]:
    rows = ev["scenes"]
    if name == "E1":  # the paper's Exp. 1 is on-road: its flat-road test scenes
        flat = [r for r in rows if "flat-road" in r.get("tags", [])]
        if flat:
            return float(np.mean([r["hd_cells"] for r in flat])), len(flat), "flat-road"
    return float(np.mean([r["hd_cells"] for r in rows])), len(rows), "all"


def _spread(rec: dict[str, Any], what: str, *, pct: bool = False) -> str:
    """'mean (min-max)' of a figure over the seeds of a model's record, or '-'."""
    if not rec or rec.get("mean", {}).get(what) is None:
        return "-"
    scale, nd = (100.0, 0) if pct else (1.0, 2)
    m, lo, hi = (rec[k][what] * scale for k in ("mean", "min", "max"))
    unit = "%" if pct else ""
    if len(rec["by_seed"]) == 1:
        return f"{m:.{nd}f}{unit}"
    return f"{m:.{nd}f}{unit} ({lo:.{nd}f}-{hi:.{nd}f})"


def results_table(doc: dict[str, Any], results: dict[str, Any]) -> dict[str, Any]:
    """Every figure of results.md per experiment, model and seed, with their mean, min and
    max over the seeds (written as results.json)."""
    out: dict[str, Any] = {"seeds": list(doc["study"].seeds), "map_mode": doc["study"].map_mode,
                           "experiments": {}}
    for name, fn in EXPERIMENTS.items():
        models = {}
        for model in doc["study"].models:
            per: dict[str, dict[str, Any]] = {}
            for seed, one in results["by_seed"].items():
                rec: dict[str, Any] = {}
                ev = one["own"].get(f"{name}-{model}")
                if ev is not None and ev["scenes"]:
                    hd, n, which = _hd_of(ev, name)
                    rec.update(hd_cells=hd, test_scenes=n, test_scenes_are=which)
                    rec.update({k: ev["summary"].get(k) for k in (
                        "planned_hd_cells", "sampled_turns_per_m", "expert_turns_per_m")})
                for prefix, part in (("", "shared"), ("online_", "shared_online")):
                    sh = one.get(part, {}).get(f"{name}-{model}")
                    if sh is None:
                        continue
                    s = sh["summary"]
                    mask = ("negative_obstacle_truth"
                            if s.get("crosses_negative_obstacle_truth") is not None
                            else "negative_obstacle")
                    rec.update({f"{prefix}crosses": s.get(f"crosses_{mask}"),
                                f"{prefix}cost_ratio": sh["costs"].get("ratio"),
                                f"{prefix}cost_auc": sh["costs"].get("auc"),
                                f"{prefix}rank_corr": sh["costs"].get("rank_corr"),
                                f"{prefix}mask": mask})
                per[seed] = rec
            keys = {k for r in per.values() for k, v in r.items() if isinstance(v, (int, float))}
            stats = {}
            for stat, fun in (("mean", np.mean), ("min", np.min), ("max", np.max)):
                stats[stat] = {k: float(fun([r[k] for r in per.values() if r.get(k) is not None]))
                               for k in sorted(keys)
                               if all(r.get(k) is not None for r in per.values())}
            models[model] = {"by_seed": per, **stats}
        out["experiments"][name] = {"cost_function": fn, "models": models}
    return out


def _changed(cfg: Any) -> dict[str, Any]:
    """The keys of a config that differ from their defaults (the rest are the paper's)."""
    default = type(cfg)().to_dict()
    return {k: v for k, v in cfg.to_dict().items() if v != default[k]}


def write_report(work: Path, doc: dict[str, Any], exp: Path, runs: dict[str, Path],
                 results: dict[str, Any], timing: dict[str, float]) -> Path:
    """Write work/results.md and work/figures/*.png: the header, the summary of the targets
    (which the sections check), then the sections in order."""
    figs = work / "figures"
    figs.mkdir(exist_ok=True)
    split = json.loads((exp / "split.json").read_text())
    table = results_table(doc, results)
    summary: list[tuple[str, bool]] = []  # (target and figure, met), as the sections check
    sections = (_datasets_section(doc, split)
                + _table2_section(doc, exp, results, table, summary)
                + _path_shape_section(doc, table)
                + _cost_functions_section(doc, table, summary)
                + _table3_section(timing)
                + _figures_section(doc, exp, runs, figs))
    L = _report_header(doc) + _summary_section(summary) + sections
    md = work / "results.md"
    atomic_write(md, "\n".join(L) + "\n")
    return md


def _report_header(doc: dict[str, Any]) -> list[str]:
    """The title, what the study ran and with what."""
    study = doc["study"]
    L: list[str] = ["# Results: experiments E1-E4 on simulated drives", ""]
    L += [f"Generated by `offroad-irl experiment` on {time.strftime('%Y-%m-%d %H:%M')} "
          f"({len(study.flat_seeds)} flat-road and {len(study.negative_seeds)} "
          f"negative-obstacle drives of {study.duration:g} s at {study.scan_rate:g} sweeps/s; "
          f"obstacle masks for synth: {study.labels}; training: "
          f"{_changed(doc['train'])}).", ""]
    given = list(doc["train"].label_channels)
    truth_given = [n for n in given if n.endswith("_truth")]
    if truth_given:
        L += [f"**An ablation, not a cost function a vehicle could use:** the network is given "
              f"the labels {', '.join(given)} as input channels besides "
              "the LiDAR features (an oracle: where it meets a target the features miss, the "
              "gap is in the features; where it misses too, in the learning).", ""]
    elif given:
        L += [f"The network is given the detected labels {', '.join(given)} (from the LiDAR "
              "alone: docs/dataset.md) as input channels besides the LiDAR features.", ""]
    return L


def _summary_section(summary: list[tuple[str, bool]]) -> list[str]:
    """How many targets are met, and each."""
    return (
        ["## Summary", "", f"{sum(ok for _, ok in summary)} of {len(summary)} targets met "
         "(means over the seeds; the details below):", ""]
        + [f"- {'met' if ok else 'MISSED'}: {what}" for what, ok in summary] + [""])


def _datasets_section(doc: dict[str, Any], split: dict[str, Any]) -> list[str]:
    """The experiment datasets: their scenes, stretches and synthesized demonstrations."""
    study = doc["study"]
    L: list[str] = []
    L += ["## Datasets", "", "| experiment | cost function | train scenes | val scenes | test scenes |",
          "| --- | --- | --- | --- | --- |"]
    short = []
    for name, fn in EXPERIMENTS.items():
        c = split["datasets"][name]
        L.append(f"| {name} | {fn} | {c['train']} | {c.get('val', 0)} | {c['test']} |")
        if c["train"] < study.min_train_scenes:
            short.append(f"{name} ({c['train']})")
    L.append("")
    if short:
        L += [f"Fewer training scenes than the paper's {study.min_train_scenes}: "
              f"{', '.join(short)}, as configured.", ""]
    L += [f"{split['stretches']} stretches of {split['stretch_m']:g} m, "
          f"{split['test_stretches']} held out for testing, {split['val_stretches']} for "
          f"validation; {split['dropped_overlapping_held_out']} training scenes dropped because "
          "their windows overlap a held-out scene's. Synthesized: "
          + "; ".join(f"{b} kept {s['kept']} of {s['scenes_in']} ({s['crossing']} crossing), "
                      f"skipped {s['skipped'] or 'none'}" for b, s in split["synth"].items())
          + ".", ""]
    return L


def _table2_section(doc: dict[str, Any], exp: Path, results: dict[str, Any],
                    table: dict[str, Any], summary: list[tuple[str, bool]]) -> list[str]:
    """Table II: the Hausdorff distances, ours against Wulfmeier's and the paper's (its
    targets into ``summary``)."""
    study = doc["study"]
    seeds = ", ".join(map(str, study.seeds))
    L: list[str] = []
    L += ["## Table II: Hausdorff distance on the test scenes", "",
          "Mean over test scenes of the mean Hausdorff distance between the expert's path and "
          "30 paths sampled from the learned policy (E1: its flat-road test scenes; E2-E4: "
          "the shared negative-obstacle test scenes with that experiment's demonstrations); "
          f"each figure the mean over the training seeds ({seeds}) with the min-max in "
          "brackets. Each run is evaluated at the step of its lowest validation figure "
          "(best.pt) where it has one, else at its last step.",
          "", "| experiment | Wulfmeier (cells) | ours (cells) | ours (m) | ours / Wulfmeier "
          "| paper Wulfmeier | paper ours | target met |", "| --- | --- | --- | --- | --- | --- "
          "| --- | --- |"]
    missed = []
    for name in EXPERIMENTS:
        k = table["experiments"][name]["models"].get("kinematic", {})
        w = table["experiments"][name]["models"].get("wulfmeier", {})
        hd_k, hd_w = k.get("mean", {}).get("hd_cells"), w.get("mean", {}).get("hd_cells")
        if hd_k is None:
            missed.append(name)
            L.append(f"| {name} | - | - | - | - | {PAPER_HD[name][0]:.2f} | "
                     f"{PAPER_HD[name][1]:.2f} | not measured |")
            continue
        ratio = hd_k / hd_w if hd_w else None
        ok = hd_k <= PAPER_HD[name][1] and (ratio is not None and ratio <= 0.8)
        if not ok:
            missed.append(name)
        summary.append((f"{name} Hausdorff distance at most the paper's {PAPER_HD[name][1]:.2f} "
                        f"cells ({hd_k:.2f}, {hd_k - PAPER_HD[name][1]:+.2f})",
                        hd_k <= PAPER_HD[name][1]))
        summary.append((f"{name} ours at most 0.8 x Wulfmeier's ("
                        + ("not measured" if ratio is None else f"{ratio:.2f}") + ")",
                        ratio is not None and ratio <= 0.8))
        res = float(json.loads((exp / name / "info.json").read_text())["grid"]["resolution"])
        n = k["by_seed"][next(iter(k["by_seed"]))].get("test_scenes", 0)
        L.append(f"| {name} ({n} scenes) | {_spread(w, 'hd_cells')} | {_spread(k, 'hd_cells')} | "
                 f"{_fmt(hd_k * res)} | {_fmt(ratio)} | {PAPER_HD[name][0]:.2f} | "
                 f"{PAPER_HD[name][1]:.2f} | {'yes' if ok else 'no'} |")
    for what, why in results.get("not_measured", {}).items():
        L.append(f"\nNot measured, {what}: {why}")
    L += ["", "Target: ours at most the paper's figure and at most 0.8 x Wulfmeier's in the same "
          "run (means over seeds). " + (f"Missed in {', '.join(missed)}. {GAPS}" if missed else
                                        "Met in every experiment."), ""]
    return L


def _path_shape_section(doc: dict[str, Any], table: dict[str, Any]) -> list[str]:
    """The shape of the paths: where the distance comes from."""
    seeds = ", ".join(map(str, doc["study"].seeds))
    L: list[str] = []
    L += ["## Path shape on the test scenes", "",
          "The Hausdorff distance of the planned path (highest reward) to the expert's, and "
          "how often sampled and demonstrated paths change direction per metre (all test "
          f"scenes of the experiment; means over seeds {seeds}, min-max in brackets).", "",
          "| experiment | model | planned path HD (cells) | sampled: turns / m | "
          "demonstrated: turns / m |", "| --- | --- | --- | --- | --- |"]
    for name in EXPERIMENTS:
        for model, rec in table["experiments"][name]["models"].items():
            if "hd_cells" not in rec.get("mean", {}):
                continue
            L.append(f"| {name} | {model} | {_spread(rec, 'planned_hd_cells')} | "
                     f"{_spread(rec, 'sampled_turns_per_m')} | "
                     f"{_spread(rec, 'expert_turns_per_m')} |")
    L.append("")
    return L


def _cost_functions_section(doc: dict[str, Any], table: dict[str, Any],
                            summary: list[tuple[str, bool]]) -> list[str]:
    """The Fig. 8 claims, and how well each cost function tells pits from road (its
    targets into ``summary``)."""
    mean = {name: table["experiments"][name]["models"].get("kinematic", {}).get("mean", {})
            for name in EXPERIMENTS}
    checks = _behaviour_checks(mean)
    L = _cost_functions_table(doc, table)
    L += [""] + [f"- {what}: {'met' if ok else 'NOT met'}" for what, ok in checks] + [""]
    shown = {"F_avoid-obs crosses": "E2", "F_cross-obs2 crosses": "E4"}
    for what, ok in checks:
        name = next((e for k, e in shown.items() if what.startswith(k)), None)
        fig = f" ({mean[name]['crosses']:.0%})" if name else ""
        summary.append((what + fig, ok))
    if not all(ok for _, ok in checks):
        L += [GAPS, ""]
    return L


def _cost_functions_table(doc: dict[str, Any], table: dict[str, Any]) -> list[str]:
    """The kinematic cost function of each experiment on the shared test scenes: crossings,
    pit / road cost, AUC and rank correlation, full and online map."""
    study = doc["study"]
    seeds = ", ".join(map(str, study.seeds))
    L: list[str] = []
    L += ["## The four cost functions on the shared negative-obstacle test scenes", "",
          f"Features from the {study.map_mode} map (what training saw); the online columns: "
          "the same test scenes with the online map (what the vehicle had seen on entering "
          "the window), for F_avoid-obs and F_cross-obs2. Crosses: share of the scenes with "
          "an obstacle whose planned path (highest reward) enters one; cost ratio: mean cost "
          "of pit cells over that of flat road cells; AUC: the probability that a pit cell "
          "costs more than a flat road cell (the cost recovered: 0.5 = pits not told apart); "
          "rank corr.: Spearman correlation of the learned cost with the simulator's true "
          "cost on the observed cells, mean over the scenes (1 = ordered alike). "
          f"Means over seeds ({seeds}), min-max in brackets.", "",
          "| cost function | crosses | cost ratio | AUC | rank corr. | online: crosses | "
          "online: cost ratio | online: AUC |",
          "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in EXPERIMENTS:
        k = table["experiments"][name]["models"].get("kinematic")
        if not k or "crosses" not in k["mean"]:
            continue
        L.append(f"| {EXPERIMENTS[name]} ({name}) | {_spread(k, 'crosses', pct=True)} | "
                 f"{_spread(k, 'cost_ratio')} | {_spread(k, 'cost_auc')} | "
                 f"{_spread(k, 'rank_corr')} | {_spread(k, 'online_crosses', pct=True)} | "
                 f"{_spread(k, 'online_cost_ratio')} | {_spread(k, 'online_cost_auc')} |")
    return L


def _behaviour_checks(mean: dict[str, dict[str, float]]) -> list[tuple[str, bool]]:
    """The paper's behaviour and cost-recovery targets, each met or not, from the kinematic
    cost functions' means over seeds (``mean[experiment][figure]``); a target whose figures
    are missing is left out."""

    def got(name: str, what: str) -> float | None:
        return mean[name].get(what)

    checks = []
    if all(got(n, "crosses") is not None for n in ("E1", "E2", "E3", "E4")):
        checks += [("F_avoid-obs crosses on at most 10% of the scenes", got("E2", "crosses") <= 0.1),
                   ("F_cross-obs2 crosses on at least 80%", got("E4", "crosses") >= 0.8),
                   ("F_cross-obs1 crosses between them", got("E2", "crosses")
                    <= got("E3", "crosses") <= got("E4", "crosses")),
                   ("F_onroad crosses more often than F_avoid-obs",
                    got("E1", "crosses") > got("E2", "crosses"))]
    if all(got(n, "cost_ratio") is not None for n in ("E2", "E3", "E4")):
        checks += [("pit / road cost of F_avoid-obs above 1.5", got("E2", "cost_ratio") > 1.5),
                   ("pit / road cost of F_cross-obs2 below 1", got("E4", "cost_ratio") < 1.0),
                   ("pit / road cost ordered F_cross-obs2 < F_cross-obs1 < F_avoid-obs",
                    got("E4", "cost_ratio") < got("E3", "cost_ratio") < got("E2", "cost_ratio"))]
    if got("E2", "cost_auc") is not None and got("E4", "cost_auc") is not None:
        checks += [("pit-vs-road AUC of F_avoid-obs at least 0.9", got("E2", "cost_auc") >= 0.9),
                   ("pit-vs-road AUC of F_cross-obs2 at most 0.5", got("E4", "cost_auc") <= 0.5)]
    return checks


def _table3_section(timing: dict[str, Any]) -> list[str]:
    """Table III: the time per sample of the two stages, and the study's wall time."""
    L: list[str] = []
    L += ["## Table III: time per sample of the two stages", "",
          "| stage | Wulfmeier, this CPU | ours, this CPU | paper Wulfmeier | paper ours (CPU) "
          "| paper ours (GPU) |", "| --- | --- | --- | --- | --- | --- |"]
    for stage, key, paper in (("RL", "rl", "RL"), ("RL, reward by length", "rl_length", "RL"),
                              ("Svf", "svf", "Svf")):
        p = PAPER_TIMES[paper]
        L.append(f"| {stage} | {timing[f'wulfmeier_{key}_s'] * 1e3:.1f} ms | "
                 f"{timing[f'kinematic_{key}_s'] * 1e3:.1f} ms | {p[0] * 1e3:.0f} ms | "
                 f"{p[1] * 1e3:.0f} ms | {p[2] * 1e3:.0f} ms |")
    L += ["", f"100 x 100 cells, 8 orientations x 6 actions (Wulfmeier: 1 x 8), K = 150, "
          f"T = 120, batch 5, float32, {timing['threads']} threads, the median of 3 runs "
          "(one with --quick); RL with the paper's reward per step and with the reward per "
          "cell of length that [train] move_reward = \"length\" trains with (the paper's "
          "figures are per step); the paper's on a Xeon E5 CPU and a TitanX GPU.", ""]
    stages = timing.get("stages_wall_s", {})
    if stages:
        L += ["Wall time of the study's stages on this machine (every call of it, "
              "timing.json): " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in stages.items())
              + ".", ""]
    return L


def _figures_section(doc: dict[str, Any], exp: Path, runs: dict[str, Path], figs: Path) -> list[str]:
    """The training curves and the scene figures."""
    study = doc["study"]
    L: list[str] = []
    curves = training_curves(runs, figs / "training.png")
    L += ["## Figures", "", f"![training curves](figures/{curves.name})", ""]
    e2 = exp / "E2"
    if e2.exists():
        from offroad_data.dataset.shards import read_scenes

        table = read_scenes(e2)
        ids = [i for i, s in zip(table.column("scene_id").to_pylist(),
                                 table.column("split").to_pylist(), strict=True) if s == "test"]
        picks = ids[:: max(1, len(ids) // max(1, study.figure_scenes))][:study.figure_scenes]
        for k, sid in enumerate(picks):
            png = scene_figure(runs, e2, sid, figs / f"scene-{k}.png")
            L += [f"![{sid}](figures/{png.name})", ""]
        L += ["Scene figures: left, the max-height map with the expert's lattice path (white), "
              "start (green) and goal (red), detected obstacles (magenta) and the truth's "
              "(red outline); then each kinematic cost function's cost map (colours from the "
              "1st to the 99th percentile) with its planned path (highest reward), and below it its "
              "visitation map (log scale).", ""]
    return L
