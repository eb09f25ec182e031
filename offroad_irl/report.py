"""results.md of a study: Table II (Hausdorff), the Fig. 8 claims, Table III (stage times),
training curves and scene figures."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from offroad_irl.study import EXPERIMENTS

PAPER_HD = {"E1": (6.8803, 4.2696), "E2": (7.2213, 4.2000), "E3": (5.1404, 4.6698),
            "E4": (9.3647, 2.2606)}  # (Wulfmeier et al., ours), cells
PAPER_TIMES = {"RL": (0.2647, 0.7501, 0.3958), "Svf": (0.1635, 1.0671, 0.5161)}  # s


def stage_timing(work: Path, *, quick: bool = False) -> dict[str, float]:
    """RL and Svf per sample at the paper's setting (100 x 100, 8 x 6, K 150, T 120, batch 5)."""
    import torch

    from offroad_data.lattice import Lattice
    from offroad_irl.planning import soft_value_iteration, state_visitation

    path = work / "timing.json"
    if path.exists():
        return json.loads(path.read_text())
    torch.set_flush_denormal(True)
    gen = torch.Generator().manual_seed(0)
    lattice = Lattice.kinematic()
    reward = -(0.5 + 2.0 * torch.rand(5, 100, 100, generator=gen))
    goal = torch.tensor([[4, 95], [10, 10], [50, 50], [95, 60], [3, 3]])
    start = torch.tensor([[95, 5, 2], [90, 90, 3], [5, 50, 6], [5, 40, 7], [96, 96, 1]])
    out: dict[str, float] = {}
    for name, holo in (("kinematic", False), ("wulfmeier", True)):
        lat = Lattice.holonomic() if holo else lattice
        st = start.clone()
        if holo:
            st[:, 2] = 0
        rl, svf = [], []
        for _ in range(1 if quick else 3):
            t = time.perf_counter()
            _, _, lp = soft_value_iteration(reward, goal, lat, n_iter=150)
            rl.append(time.perf_counter() - t)
            t = time.perf_counter()
            state_visitation(lp, st, goal, lat, n_steps=120)
            svf.append(time.perf_counter() - t)
        out[f"{name}_rl_s"] = min(rl) / 5
        out[f"{name}_svf_s"] = min(svf) / 5
    out["threads"] = torch.get_num_threads()
    path.write_text(json.dumps(out, indent=2) + "\n")
    return out


def _fmt(x: float | None, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def _hd_of(ev: dict[str, Any], name: str) -> tuple[float, int, str]:
    rows = ev["scenes"]
    if name == "E1":  # the paper's Exp. 1 is on-road: its flat-road test scenes
        flat = [r for r in rows if "flat-road" in r.get("tags", [])]
        if flat:
            return float(np.mean([r["hd_cells"] for r in flat])), len(flat), "flat-road"
    return float(np.mean([r["hd_cells"] for r in rows])), len(rows), "all"


def training_curves(runs: dict[str, Path], png: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    colours = {"E1": "tab:blue", "E2": "tab:green", "E3": "tab:orange", "E4": "tab:red"}
    for key, run in runs.items():
        name, model = key.split("-", 1)
        path = run / "metrics.jsonl"
        if not path.exists():
            continue
        recs = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
        step = [r["step"] for r in recs]
        style = "-" if model == "kinematic" else ":"
        label = f"{EXPERIMENTS[name]} ({model})"
        for ax, k in zip(axes, ("loss", "expert_reward", "policy_reward"), strict=True):
            ax.plot(step, [r[k] for r in recs], style, color=colours[name], lw=1.2, label=label)
    for ax, title in zip(axes, ("loss (NLL per scene)", "expert's reward (Eq. 1)",
                                "policy's reward (Eq. 1, 30 samples)"), strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6.5)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return png


def scene_figure(runs: dict[str, Path], data: Path, scene_id: str, png: Path,
                 scale: int = 3) -> Path:
    """Height map and expert path; per cost function its cost map with the planned path
    (top) and its visitation map (bottom): the paper's Figs. 7 and 8 for one scene."""
    import cv2

    from offroad_data.dataset.pictures import scene_image
    from offroad_irl.evaluate import draw_path, heat_panel, panel_title, scene_products

    top, bottom = [], []
    base = None
    for name in EXPERIMENTS:
        key = f"{name}-kinematic"
        if key not in runs:
            continue
        got = scene_products(runs[key], [data], scene_id, device="cpu", samples=10)
        one = got["scene"]
        if base is None:
            base = scene_image(one.features[0], one.channels, lattice_path=one.paths[0],
                               start=one.start[0], goal=one.goal[0], labels=one.labels[0],
                               label_names=one.label_names, resolution=one.resolution,
                               scale=scale, title=f"{scene_id[-24:]}")
        c = heat_panel(got["cost"], cv2.COLORMAP_INFERNO, scale, robust=True)
        draw_path(c, got["best"], (255, 200, 0), 2, scale)
        top.append(panel_title(c, f"{EXPERIMENTS[name]} cost {got['cost'].min():.1f}-"
                                  f"{got['cost'].max():.1f}, planned path"))
        bottom.append(panel_title(heat_panel(got["visitation"], cv2.COLORMAP_JET, scale,
                                             log=True), f"{EXPERIMENTS[name]} visitation"))
    assert base is not None
    blank = np.zeros_like(base)
    sheet = np.concatenate([np.concatenate([base] + top, axis=1),
                            np.concatenate([blank] + bottom, axis=1)], axis=0)
    cv2.imwrite(str(png), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return png


def write_report(work: Path, doc: dict[str, Any], exp: Path, runs: dict[str, Path],
                 results: dict[str, Any], timing: dict[str, float]) -> Path:
    """Write work/results.md and work/figures/*.png."""
    study = doc["study"]
    figs = work / "figures"
    figs.mkdir(exist_ok=True)
    split = json.loads((exp / "split.json").read_text())
    L: list[str] = ["# Results: experiments E1-E4 on simulated drives", ""]
    L += [f"Generated by `offroad-irl experiment` on {time.strftime('%Y-%m-%d %H:%M')} "
          f"({len(study.flat_seeds)} flat-road and {len(study.negative_seeds)} "
          f"negative-obstacle drives of {study.duration:g} s at {study.scan_rate:g} sweeps/s; "
          f"obstacle masks for synth: {study.labels}; training: "
          f"{doc.get('train', {})}).", ""]
    L += ["## Datasets", "", "| experiment | cost function | train scenes | test scenes |",
          "| --- | --- | --- | --- |"]
    short = []
    for name, fn in EXPERIMENTS.items():
        c = split["datasets"][name]
        L.append(f"| {name} | {fn} | {c['train']} | {c['test']} |")
        if c["train"] < study.min_train_scenes:
            short.append(f"{name} ({c['train']})")
    L.append("")
    if short:
        L += [f"Fewer training scenes than the paper's {study.min_train_scenes}: "
              f"{', '.join(short)}, as configured.", ""]
    L += [f"{split['stretches']} stretches of {split['stretch_m']:g} m, "
          f"{split['test_stretches']} held out; {split['dropped_overlapping_test']} training "
          "scenes dropped because their windows overlap a test scene's. Synthesized: "
          + "; ".join(f"{b} kept {s['kept']} of {s['scenes_in']} ({s['crossing']} crossing), "
                      f"skipped {s['skipped'] or 'none'}" for b, s in split["synth"].items())
          + ".", ""]
    # Table II
    L += ["## Table II: Hausdorff distance on the test scenes", "",
          "Mean over test scenes of the mean Hausdorff distance between the expert's path and "
          "30 paths sampled from the learned policy (E1: its flat-road test scenes; E2-E4: "
          "the shared negative-obstacle test scenes with that experiment's demonstrations).",
          "", "| experiment | Wulfmeier (cells) | ours (cells) | ours (m) | ours / Wulfmeier "
          "| paper Wulfmeier | paper ours | target met |", "| --- | --- | --- | --- | --- | --- "
          "| --- | --- |"]
    missed = []
    for name in EXPERIMENTS:
        k_ev = results["own"].get(f"{name}-kinematic")
        w_ev = results["own"].get(f"{name}-wulfmeier")
        if k_ev is None:
            missed.append(name)
            L.append(f"| {name} | - | - | - | - | {PAPER_HD[name][0]:.2f} | "
                     f"{PAPER_HD[name][1]:.2f} | not measured |")
            continue
        hd_k, n_k, which = _hd_of(k_ev, name)
        hd_w = _hd_of(w_ev, name)[0] if w_ev else None
        ratio = hd_k / hd_w if hd_w else None
        ok = hd_k <= PAPER_HD[name][1] and (ratio is not None and ratio <= 0.8)
        if not ok:
            missed.append(name)
        res = float(json.loads((exp / name / "info.json").read_text())["grid"]["resolution"])
        L.append(f"| {name} ({n_k} {which}) | {_fmt(hd_w)} | {_fmt(hd_k)} | {_fmt(hd_k * res)} | "
                 f"{_fmt(ratio)} | {PAPER_HD[name][0]:.2f} | {PAPER_HD[name][1]:.2f} | "
                 f"{'yes' if ok else 'no'} |")
    for what, why in results.get("not_measured", {}).items():
        L.append(f"\nNot measured, {what}: {why}")
    L += ["", "Target: ours at most the paper's figure and at most 0.8 x Wulfmeier's in the same "
          "run. " + (f"Missed in {', '.join(missed)}." if missed else "Met in every experiment."),
          ""]
    # Fig. 8 claims
    L += ["## The four cost functions on the shared negative-obstacle test scenes", "",
          "| cost function | planned path crosses an obstacle | obstacle cost / flat road "
          "cost | mask |", "| --- | --- | --- | --- |"]
    ratios = {}
    crossing = {}
    for name in EXPERIMENTS:
        sh = results["shared"].get(f"{name}-kinematic")
        if sh is None:
            continue
        s = sh["summary"]
        mask = "negative_obstacle_truth" if s.get("crosses_negative_obstacle_truth") is not None \
            else "negative_obstacle"
        crossing[name] = s.get(f"crosses_{mask}")
        ratios[name] = sh["costs"].get("ratio")
        L.append(f"| {EXPERIMENTS[name]} ({name}) | {_fmt(crossing[name] and 100 * crossing[name], 0)}"
                 f"% of {s.get('scenes_with_' + mask, 0)} | {_fmt(ratios[name])} | "
                 f"{sh['costs'].get('mask', '-')} |")
    checks = []
    if {"E2", "E4"} <= set(crossing):
        checks.append(("F_avoid-obs crosses on at most 10% of the scenes",
                       crossing["E2"] is not None and crossing["E2"] <= 0.10))
        checks.append(("F_cross-obs2 crosses on at least 80%",
                       crossing["E4"] is not None and crossing["E4"] >= 0.80))
    if set(ratios) == set(EXPERIMENTS) and None not in ratios.values():
        checks.append(("obstacle cost ordered F_cross-obs2 < F_cross-obs1 < F_onroad",
                       ratios["E4"] < ratios["E3"] < ratios["E1"]))
        checks.append(("F_avoid-obs obstacle cost above flat road", ratios["E2"] > 1.0))
    L += [""] + [f"- {what}: {'met' if ok else 'NOT met'}" for what, ok in checks] + [""]
    # Table III
    L += ["## Table III: time per sample of the two stages", "",
          "| stage | Wulfmeier, this CPU | ours, this CPU | paper Wulfmeier | paper ours (CPU) "
          "| paper ours (GPU) |", "| --- | --- | --- | --- | --- | --- |"]
    for stage, key in (("RL", "rl"), ("Svf", "svf")):
        p = PAPER_TIMES[stage]
        L.append(f"| {stage} | {timing[f'wulfmeier_{key}_s'] * 1e3:.1f} ms | "
                 f"{timing[f'kinematic_{key}_s'] * 1e3:.1f} ms | {p[0] * 1e3:.0f} ms | "
                 f"{p[1] * 1e3:.0f} ms | {p[2] * 1e3:.0f} ms |")
    L += ["", f"100 x 100 cells, 8 orientations x 6 actions (Wulfmeier: 1 x 8), K = 150, "
          f"T = 120, batch 5, float32, {timing['threads']} threads; the paper's on a Xeon E5 "
          "CPU and a TitanX GPU.", ""]
    # figures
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
    md = work / "results.md"
    md.write_text("\n".join(L) + "\n")
    return md
