"""The kinematics question's data-efficiency axis: the methods trained on N scenes.

For every condition (a name and an experiment's dataset: the study's E1 or E2, the winding
world's, an online-map view), every size N (``--sizes``; 0 is every training scene), every
arm (method, ``--arms``) and every seed, it trains a cost function with the study config's
``[train]`` and ``train_scenes = N`` (the first N of a permutation drawn from the seed: nested sizes, the
seeds' subsets differ), and evaluates it with the config's ``[eval] samples`` on the
dataset's test split, the same test scenes for every N (E1's figure on its flat-road test
scenes, as the study's). Writes ``--out``:

- ``runs/<condition>-<arm>-n<N>-s<seed>/`` and ``eval/<same>.json``: each run and its
  evaluation (a finished one is not run again: the script resumes);
- ``data_efficiency.json``: per condition and N, each arm's Hausdorff distance (cells) by
  seed, their mean, min and max, and each arm's ratio to Wulfmeier's means, with the seeds'
  min-max of the ratio (each seed's arm over that seed's Wulfmeier: the runs of one seed
  share their training scenes) and whether the two arms' seed spreads overlap;
- ``data_efficiency.png``: those ratios against N, one line per condition and arm;
- ``data_efficiency.md``: the table of docs/results/kinematics, a row per condition and N,
  with the known-cost ratio beside each (``--known``).

``--known NAME=JSON:EXPERIMENT`` names, for a condition, the file experiments/truth_planner.py
wrote for its world (``--families true``) and the experiment in it: the true cost sampled as
``[eval] samples`` paths on each arm's lattice, over the grid's, is that condition's
known-cost ratio (what the planner alone gives, with a cost nothing had to learn).

``--arms`` (default ``kinematic wulfmeier``, the study's two methods) may add ``turning``:
the kinematic model on the turning-radius lattice.

    python3 experiments/data_efficiency.py --config experiments/kinematics.toml --out de/ \\
        --condition winding-E2=kin/experiments/E2 --condition study-E2=results/experiments/E2

``--view NAME=DATASET:SHARDS`` adds a condition of another map view: DATASET's scenes, each in
its split, from the drives' datasets under SHARDS (the online-map features of a study's
shards-online/, a weak-feature condition). ``--quick`` runs the config's [quick] profile (a
few steps, one seed): a smoke test; ``--summarise`` trains nothing and tabulates the runs
already evaluated (a run stopped part-way).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from offroad_data.atomic import atomic_write  # noqa: E402
from offroad_irl.study import (  # noqa: E402
    _chosen,
    _measure,
    _pool,
    _threads,
    load_study,
    study_provenance,
)

# an arm: a model and its planning lattice. "kinematic" is the study's ours (the dataset's
# 8 x 6 lattice), "wulfmeier" the grid baseline, "turning" the kinematic model on the
# turning-radius lattice ([train] lattice = "turning", at turn_radius_m; a reward per swept
# cell, as that lattice needs)
ARMS = ("kinematic", "wulfmeier", "turning")


def arm_config(train, arm: str, seed: int, n: int):
    if arm == "turning":
        return replace(train, model="kinematic", lattice="turning", move_reward="state",
                       seed=seed, train_scenes=n)
    return replace(train, model=arm, seed=seed, train_scenes=n)


def _job(key: str, data: Path, run: Path, kept: Path, cfg, samples: int, jobs: int,
         flat_only: bool, provenance: dict) -> dict:
    """Train one run (resuming a killed one) and evaluate it; returns its figures."""
    from offroad_irl.checkpoints import CHECKPOINT, load_checkpoint
    from offroad_irl.train import train

    if jobs > 1:
        _threads(jobs)
    t = time.perf_counter()
    resume = (run / CHECKPOINT).exists()
    if not resume or load_checkpoint(run)["step"] < cfg.iterations:
        train([data], run, cfg, resume=resume, overwrite=not resume, progress=False,
              device="cpu")
    took = time.perf_counter() - t
    got = _measure("eval", _chosen(run), data, samples, "cpu")
    rows = [r for r in got["scenes"] if not flat_only or "flat-road" in r["tags"]]
    out = {"key": key, "hd_cells": float(np.mean([r["hd_cells"] for r in rows])),
           "scenes": len(rows), "train_s": round(took, 1),
           "train_scenes": cfg.train_scenes, "provenance": provenance}
    atomic_write(kept, json.dumps(out) + "\n")
    return out


def summarise(done: dict[str, dict], conditions: dict[str, Path], sizes: list[int],
              seeds: list[int], arms: list[str]) -> dict:
    """Per condition and N: each arm's figures by seed, and each arm's ratio to Wulfmeier's
    (the arms run with every seed there, beside Wulfmeier's; none without it)."""
    table: dict = {}
    for cond in conditions:
        for n in sizes:
            per = {a: [done.get(f"{cond}-{a}-n{n}-s{s}", {}).get("hd_cells") for s in seeds]
                   for a in arms}
            per = {a: vs for a, vs in per.items() if all(v is not None for v in vs)}
            if "wulfmeier" not in per or len(per) < 2:
                continue
            entry: dict = {a: {"by_seed": vs, "mean": float(np.mean(vs)),
                               "min": float(min(vs)), "max": float(max(vs))}
                           for a, vs in per.items()}
            base = entry["wulfmeier"]
            entry["ratios"] = {}
            for a in per:
                if a == "wulfmeier":
                    continue
                pairs = [x / y for x, y in zip(per[a], per["wulfmeier"], strict=True)]
                entry["ratios"][a] = {
                    "ratio": entry[a]["mean"] / base["mean"], "by_seed_min": min(pairs),
                    "by_seed_max": max(pairs),
                    "spreads_overlap": not (entry[a]["max"] < base["min"]
                                            or base["max"] < entry[a]["min"])}
            table.setdefault(cond, {})[str(n)] = entry
    return table


def _truth_figure(doc: dict, path: Path, cond: str, exp: str, lattice: str, samples: int
                  ) -> float:
    key, field = f"{exp} true {lattice}", f"sampled_x{samples}"
    if field not in doc.get(key, {}):
        raise SystemExit(f"--known {cond}: {path} has no {field!r} of {key!r} (run "
                         "experiments/truth_planner.py --families true with that lattice)")
    return float(doc[key][field])


def known_ratios(known: dict[str, tuple[Path, str]], arms: list[str], samples: int
                 ) -> dict[str, dict[str, float]]:
    """Each condition's known-cost ratio per arm: experiments/truth_planner.py's figure of the
    true cost sampled on the arm's lattice (the kinematic arm's is the 8 x 6 lattice) over
    the grid's."""
    out: dict[str, dict[str, float]] = {}
    for cond, (path, exp) in known.items():
        doc = json.loads(path.read_text())
        grid = _truth_figure(doc, path, cond, exp, "grid", samples)
        out[cond] = {a: _truth_figure(doc, path, cond, exp, a, samples) / grid for a in arms
                     if a != "wulfmeier"}
    return out


def markdown(table: dict, all_sizes: dict[str, int], known: dict[str, dict[str, float]]
             ) -> str:
    """The table of docs/results/kinematics: a row per condition, N and arm."""
    head = ("| condition | N | arm | arm, mean (min-max) | Wulfmeier, mean (min-max) | "
            "arm / Wulfmeier (the seeds' min-max) | seed spreads apart | "
            "known-cost ratio |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n")
    rows = []
    for cond, by_n in table.items():
        for n in sorted(by_n, key=lambda n: int(n) or all_sizes[cond]):
            e = by_n[n]
            size = n if int(n) else f"all ({all_sizes[cond]})"
            base = e["wulfmeier"]
            for arm, r in e["ratios"].items():
                k = known.get(cond, {}).get(arm)
                rows.append(
                    f"| {cond} | {size} | {arm} | {e[arm]['mean']:.2f} "
                    f"({e[arm]['min']:.2f}-{e[arm]['max']:.2f}) | {base['mean']:.2f} "
                    f"({base['min']:.2f}-{base['max']:.2f}) | {r['ratio']:.2f} "
                    f"({r['by_seed_min']:.2f}-{r['by_seed_max']:.2f}) | "
                    f"{'no' if r['spreads_overlap'] else 'yes'} | "
                    f"{'-' if k is None else f'{k:.2f}'} |")
    return head + "\n".join(rows) + "\n"


def figure(table: dict, path: Path, all_sizes: dict[str, int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.4))
    lines = list(dict.fromkeys((cond, arm) for cond, by_n in table.items()
                               for e in by_n.values() for arm in e["ratios"]))
    for i, (cond, arm) in enumerate(lines):
        by_n = table[cond]
        ns = sorted((n for n in by_n if arm in by_n[n]["ratios"]),
                    key=lambda n: int(n) or all_sizes[cond])
        # each line a little aside of the others, so that equal sizes do not hide each other
        dodge = 1 + 0.035 * (i - (len(lines) - 1) / 2)
        x = [(int(n) or all_sizes[cond]) * dodge for n in ns]
        r = [by_n[n]["ratios"][arm] for n in ns]
        y = [e["ratio"] for e in r]
        err = [np.subtract(y, [e["by_seed_min"] for e in r]),
               np.subtract([e["by_seed_max"] for e in r], y)]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=f"{cond}, {arm}")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(0.8, color="k", lw=0.8, ls=":",
               label="0.8: the threshold asked (the paper's ratios: 0.24-0.91)")
    ax.set_xscale("log")
    ax.set_xticks([25, 50, 100, 200, 300, 500], ["25", "50", "100", "200", "300", "500"])
    ax.minorticks_off()
    ax.set_xlabel("training scenes (the rightmost point of a line: all of them)")
    ax.set_ylabel("Hausdorff distance, arm / Wulfmeier")
    ax.set_title("mean over 3 seeds; bars: the seeds' min-max of the ratio", fontsize=9)
    if table:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--condition", action="append", default=[], metavar="NAME=DATASET",
                    help="a condition: its name and an experiment's dataset folder")
    ap.add_argument("--view", action="append", default=[], metavar="NAME=DATASET:SHARDS",
                    help="a condition of another map view: the scenes of DATASET, each in its "
                         "split, taken from the drives' datasets under SHARDS (a study's "
                         "shards-online/), written into --out/views/NAME")
    ap.add_argument("--known", action="append", default=[], metavar="NAME=JSON:EXPERIMENT",
                    help="a condition's known-cost figures: experiments/truth_planner.py's "
                         "file for its world and the experiment in it")
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 100, 200, 0])
    ap.add_argument("--arms", nargs="+", default=["kinematic", "wulfmeier"], choices=ARMS,
                    help="the methods compared (wulfmeier always among them)")
    ap.add_argument("--quick", action="store_true", help="the config's [quick] profile")
    ap.add_argument("--summarise", action="store_true",
                    help="train nothing: tabulate and draw the runs already evaluated")
    args = ap.parse_args()
    doc = load_study(args.config, args.quick)
    arms = list(dict.fromkeys(args.arms + ["wulfmeier"]))
    study = doc["study"]
    conditions = {}
    for c in args.condition:
        name, _, folder = c.partition("=")
        if not folder or not (Path(folder) / "info.json").exists():
            raise SystemExit(f"--condition {c}: give NAME=DATASET, a dataset folder")
        conditions[name] = Path(folder)
    from offroad_data.dataset.shards import read_rows
    from offroad_data.demos.split import same_scenes

    for v in args.view:
        name, _, rest = v.partition("=")
        dataset, _, shards = rest.partition(":")
        drives = sorted(p.parent for p in Path(shards).glob("*/info.json"))
        if not drives or not (Path(dataset) / "info.json").exists():
            raise SystemExit(f"--view {v}: give NAME=DATASET:SHARDS, a dataset folder and a "
                             "folder of the drives' datasets in the other view")
        folder = args.out / "views" / name
        if not (folder / "info.json").exists():
            rows = read_rows(dataset)
            same_scenes([r.scene_id for r in rows], drives, folder,
                        split={r.scene_id: r.split for r in rows},
                        provenance={"view_of": str(dataset), "from": str(shards)})
        conditions[name] = folder
    known = {}
    for k in args.known:
        name, _, rest = k.partition("=")
        path, _, exp = rest.rpartition(":")
        if name not in conditions or not path or not Path(path).is_file():
            raise SystemExit(f"--known {k}: give NAME=JSON:EXPERIMENT for a condition given, "
                             "JSON a file of experiments/truth_planner.py")
        known[name] = (Path(path), exp)
    all_sizes = {n: sum(r.split == "train" for r in read_rows(f)) for n, f in conditions.items()}
    provenance = study_provenance(args.config)
    todo, done = [], {}
    for cond, data in conditions.items():
        for n in args.sizes:
            if n > all_sizes[cond]:
                raise SystemExit(f"{cond}: {n} training scenes asked, {data} has "
                                 f"{all_sizes[cond]}")
            for arm in arms:
                for seed in study.seeds:
                    key = f"{cond}-{arm}-n{n}-s{seed}"
                    kept = args.out / "eval" / f"{key}.json"
                    if kept.exists():
                        done[key] = json.loads(kept.read_text())
                        continue
                    cfg = arm_config(doc["train"], arm, seed, n)
                    todo.append((key, data, args.out / "runs" / key, kept, cfg,
                                 doc["eval"].samples, study.jobs, "E1" in cond, provenance))
    if args.summarise:
        todo = []
    (args.out / "eval").mkdir(parents=True, exist_ok=True)
    print(f"{len(todo)} runs to train and evaluate, {len(done)} done", flush=True)
    jobs = min(study.jobs, len(todo))
    if jobs <= 1:
        for task in todo:
            got = _job(*task[:6], 1, *task[7:])
            done[got["key"]] = got
            print(json.dumps({k: v for k, v in got.items() if k != "provenance"}), flush=True)
    else:
        from concurrent.futures import as_completed

        with _pool(jobs) as pool:
            futures = [pool.submit(_job, *task) for task in todo]
            for f in as_completed(futures):
                got = f.result()
                done[got["key"]] = got
                print(json.dumps({k: v for k, v in got.items() if k != "provenance"}), flush=True)
    table = summarise(done, conditions, args.sizes, study.seeds, arms)
    known_cost = known_ratios(known, arms, doc["eval"].samples)
    # each run's eval JSON keeps the provenance it ran with; this, the summary's
    result = {"config": str(args.config), "provenance": provenance, "sizes": args.sizes,
              "seeds": study.seeds, "arms": arms,
              "training_scenes_of_all": all_sizes,
              "conditions": {k: str(v) for k, v in conditions.items()},
              "known_cost_ratio": known_cost, "table": table}
    atomic_write(args.out / "data_efficiency.json", json.dumps(result, indent=1) + "\n")
    figure(table, args.out / "data_efficiency.png", all_sizes)
    atomic_write(args.out / "data_efficiency.md", markdown(table, all_sizes, known_cost))
    for cond, by_n in table.items():
        for n, e in by_n.items():
            arms_text = ", ".join(f"{a} {e[a]['mean']:.2f} ({e[a]['min']:.2f}-{e[a]['max']:.2f})"
                                  for a in arms if a in e)
            ratios = ", ".join(f"{a} / wulfmeier {r['ratio']:.2f}"
                               for a, r in e["ratios"].items())
            print(f"{cond:>16} N={n:>4}: {arms_text}; {ratios}")

if __name__ == "__main__":
    main()
