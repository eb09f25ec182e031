"""Figures of trained cost functions: one scene's planning picture (the paper's Fig. 7), a
study's scene figures (Figs. 7 and 8) and its training curves."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from offroad_irl.choices import EXPERIMENTS
from offroad_irl.errors import OffroadIrlError
from offroad_irl.evaluate import scene_products
from offroad_irl.metrics import hausdorff


def _heat(values: np.ndarray, colormap: int, log: bool = False,
          robust: bool = False) -> np.ndarray:
    """Colours from the minimum to the maximum (``robust``: the 1st to 99th percentile)."""
    import cv2

    v = np.log1p(values) if log else values
    lo, hi = ((float(np.percentile(v, 1)), float(np.percentile(v, 99))) if robust
              else (float(v.min()), float(v.max())))
    t = np.clip((v - lo) / max(hi - lo, 1e-9), 0, 1)
    return cv2.applyColorMap((t * 255).astype(np.uint8), colormap)


def draw_path(img: np.ndarray, path: np.ndarray, colour, thick: int, scale: int) -> None:
    """Draw a path's cells as a polyline on a panel of ``scale`` pixels per cell, in place."""
    import cv2

    pts = ((np.asarray(path)[:, [1, 0]] + 0.5) * scale).round().astype(np.int32)
    cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, thick, cv2.LINE_AA)


def panel_title(img: np.ndarray, text: str) -> np.ndarray:
    """Write ``text`` in the panel's top left corner, in place; returns the panel."""
    import cv2

    cv2.putText(img, text, (6, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1,
                cv2.LINE_AA)
    return img


def heat_panel(values: np.ndarray, colormap: int, scale: int, *, log: bool = False,
               robust: bool = False) -> np.ndarray:
    """A square map as a colour panel of ``scale`` x ``scale`` pixels per cell."""
    import cv2

    size = values.shape[0]
    return cv2.resize(_heat(values, colormap, log=log, robust=robust),
                      (size * scale, size * scale), interpolation=cv2.INTER_NEAREST)


def plan_figure(run: str | Path, data: list[str | Path], scene_id: str | None, png: str | Path,
                *, device: str = "auto", samples: int = 30, seed: int = 0,
                scale: int = 4) -> Path:
    """Features, cost map, visitation map, and sampled / planned / expert paths of a scene,
    side by side (the paper's Fig. 7)."""
    import cv2

    from offroad_data.dataset.pictures import scene_image

    got = scene_products(run, data, scene_id, device=device, samples=samples, seed=seed)
    one, scene_id = got["scene"], got["scene_id"]
    features = scene_image(one.features[0], one.channels, lattice_path=one.paths[0],
                           start=one.start[0], goal=one.goal[0], labels=one.labels[0],
                           label_names=one.label_names, resolution=one.resolution, scale=scale,
                           title=f"{scene_id}: max height, expert")
    c = got["cost"]
    cost_img = panel_title(heat_panel(c, cv2.COLORMAP_INFERNO, scale, robust=True),
                           f"cost {c.min():.1f} .. {c.max():.1f} (colours 1-99th pct)")
    visits = got["visitation"]
    mu_img = panel_title(heat_panel(visits, cv2.COLORMAP_JET, scale, log=True),
                         f"visitation (log), sum {visits.sum():.0f}")
    hmax = one.features[0][one.channels.index("max_height")]
    paths_img = heat_panel(hmax, cv2.COLORMAP_BONE, scale)
    for p in got["sampled"]:
        draw_path(paths_img, p, (230, 200, 120), 1, scale)
    draw_path(paths_img, one.paths[0], (0, 140, 255), 2, scale)
    draw_path(paths_img, got["best"], (255, 60, 30), 2, scale)
    hd = np.mean([hausdorff(one.paths[0], p) for p in got["sampled"]])
    panel_title(paths_img, f"orange expert, blue planned, light {samples} samples; "
                           f"HD {hd:.1f}")
    sheet = np.concatenate([features, cost_img, mu_img, paths_img], axis=1)
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(png), sheet):
        raise OffroadIrlError(f"cannot write picture {png}")
    return png


def training_curves(runs: dict[str, Path], png: Path) -> Path:
    """Loss and the expert's and policy's rewards against the step, for every run."""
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
