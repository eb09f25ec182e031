"""The winding world against the study's: a picture of its trail and the curvature of the
expert's line in each world (docs/simulator.md, "The winding world").

For each world (the study's, experiments/costmap-drive.toml's sections, which are
experiments/paper.toml's; and experiments/winding-world.toml) and scenario (flat-road,
negative-obstacles) it drives ``--seeds`` drives of ``--duration`` seconds (the vehicle
and driver only: no LiDAR) and measures the expert's path curvature, tan(steer) /
wheelbase (exact for the kinematic bicycle), every 0.1 s; the share of the time the
steering is rate-limited; and, where the driver's line is curvature-bounded, the share of
its knots at the bound. Writes ``--out``: winding-world.png (the trail of one pitted drive,
north up, with its pits, obstacles and the driven path; the curvature histograms) and
winding-world.json (the figures).

    python3 experiments/winding_world.py --out docs/figures
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from offroad_data.config import read_toml  # noqa: E402
from offroad_data.sim.config import SimConfig  # noqa: E402
from offroad_data.sim.cost import LINE_DS, driver_line, line_curvature  # noqa: E402
from offroad_data.sim.vehicle import drive, wheel_tracks  # noqa: E402
from offroad_data.sim.world import World  # noqa: E402

WORLDS = {"study": ROOT / "experiments" / "costmap-drive.toml",
          "winding": ROOT / "experiments" / "winding-world.toml"}
SCENARIOS = ("flat-road", "negative-obstacles")


def one_drive(doc: dict, scenario: str, seed: int, duration: float) -> dict:
    d = json.loads(json.dumps(doc))
    d.update(seed=seed, scenario=scenario, duration=duration)
    cfg = SimConfig.from_dict(d)
    world = World(cfg, 8.0 * duration + 100.0)
    tr = drive(world, duration, 0.1)
    v = cfg.vehicle
    kappa = np.tan(tr.steer) / v.wheelbase
    fine = drive(world, duration, 0.01)  # the steering rate, at 100 Hz
    rate = np.abs(np.diff(fine.steer)) / 0.01
    wheels = wheel_tracks(fine, cfg).reshape(-1, 2)
    out = {"kappa": kappa, "metres": float(tr.s[-1]), "speed": float(tr.speed.mean()),
           "rate_limited": float(np.mean(rate >= np.radians(v.max_steer_rate_deg) * 0.999)),
           "wheel_in_pit_samples": int(world.negative_mask(wheels[:, 0], wheels[:, 1]).sum()),
           "pits": len(world.pits), "world": world, "trajectory": tr}
    dr = cfg.driver
    if dr.line_knot_spacing > 0:
        s, line = driver_line(world)
        every = int(round(dr.line_knot_spacing / LINE_DS))
        road_kappa = world.road.curvature_at(s)
        curv = np.abs(line_curvature(line, every, road_kappa))
        bound = dr.line_curvature_share * np.tan(np.radians(v.max_steer_deg)) / v.wheelbase
        knots = s[::every][1:-1]
        driven = (knots > 0) & (knots < tr.s[-1])
        # at the bound: within one step of the knots' offsets (0.1 m over the spacing^2)
        step = 0.1 / dr.line_knot_spacing**2
        out["line_at_bound"] = float(np.mean(curv[driven] > bound - step))
    return out


def picture(ax, run: dict, span: float = 140.0) -> None:
    world, tr = run["world"], run["trajectory"]
    xy = tr.position[:, :2]
    start = np.searchsorted(tr.s, 40.0)
    stop = np.searchsorted(tr.s, 40.0 + span)
    part = xy[start:stop]
    lo, hi = part.min(0) - 15.0, part.max(0) + 15.0
    res = 0.2
    xs = np.arange(lo[0], hi[0], res)
    ys = np.arange(lo[1], hi[1], res)
    gx, gy = np.meshgrid(xs, ys)
    img = np.ones(gx.shape + (3,)) * np.array([0.80, 0.86, 0.74])  # ground
    _, d, hw = world.road.locate(gx, gy)
    shoulder = np.abs(d) <= hw + world.config.road.shoulder
    img[shoulder] = (0.86, 0.82, 0.72)
    img[np.abs(d) <= hw] = (0.72, 0.66, 0.56)
    img[world.negative_mask(gx, gy)] = (0.1, 0.1, 0.1)
    img[world.positive_mask(gx, gy, 16.0)] = (0.15, 0.45, 0.15)
    ax.imshow(img, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]))
    ax.plot(part[:, 0], part[:, 1], color="tab:red", lw=1.2, label="the expert's path")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="upper right", fontsize=8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[501, 502, 503])
    ap.add_argument("--duration", type=float, default=120.0)
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs: dict[str, list[dict]] = {}
    for name, path in WORLDS.items():
        doc = read_toml(path)
        for scenario in SCENARIOS:
            runs[f"{name} {scenario}"] = [one_drive(doc, scenario, s, args.duration)
                                          for s in args.seeds]
    table = {}
    for key, rs in runs.items():
        k = np.abs(np.concatenate([r["kappa"] for r in rs]))
        table[key] = {
            "drives": len(rs), "metres": round(sum(r["metres"] for r in rs), 1),
            "mean_speed_m_s": round(float(np.mean([r["speed"] for r in rs])), 2),
            "curvature_p50": round(float(np.median(k)), 4),
            "curvature_p95": round(float(np.percentile(k, 95)), 4),
            "curvature_max": round(float(k.max()), 4),
            "radius_below_10m_share": round(float(np.mean(k > 0.1)), 4),
            "steering_rate_limited_share": round(float(np.mean([r["rate_limited"]
                                                                for r in rs])), 4),
            "wheel_in_pit_samples": int(sum(r["wheel_in_pit_samples"] for r in rs)),
            "pits": int(sum(r["pits"] for r in rs))}
        if "line_at_bound" in rs[0]:
            table[key]["line_knots_at_curvature_bound"] = round(
                float(np.mean([r["line_at_bound"] for r in rs])), 4)
        print(key, json.dumps(table[key]))
    args.out.mkdir(parents=True, exist_ok=True)
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.1, 1]})
    picture(a, runs["winding negative-obstacles"][0])
    a.set_title(f"winding world, seed {args.seeds[0]}: trail (brown), shoulder, pits (black), "
                "trees, bushes, rocks (green)", fontsize=8)
    bins = np.linspace(0, 0.25, 51)
    for key, style in (("study flat-road", ":"), ("study negative-obstacles", "--"),
                       ("winding flat-road", "-."), ("winding negative-obstacles", "-")):
        k = np.abs(np.concatenate([r["kappa"] for r in runs[key]]))
        b.hist(k, bins=bins, histtype="step", density=True, ls=style, lw=1.4, label=key)
    b.set_yscale("log")
    doc = SimConfig.from_dict(read_toml(WORLDS["winding"]))
    tight = np.tan(np.radians(doc.vehicle.max_steer_deg)) / doc.vehicle.wheelbase
    top = b.get_ylim()[1]
    for k, text in ((tight, " steering limit\n (4.5 m radius)"),
                    (doc.driver.line_curvature_share * tight, " the line's\n bound")):
        b.axvline(k, color="k", lw=0.8, ls="-" if k == tight else ":")
        b.text(k, top * 0.05, text, fontsize=8)
    b.set_xlabel("|curvature| of the expert's path (1/m), every 0.1 s")
    b.set_ylabel("density")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "winding-world.png", dpi=110)
    (args.out / "winding-world.json").write_text(json.dumps(
        {"seeds": args.seeds, "duration_s": args.duration, "worlds": table}, indent=1) + "\n")
    print(f"wrote {args.out / 'winding-world.png'} and winding-world.json")


if __name__ == "__main__":
    main()
