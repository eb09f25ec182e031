"""The kinematics question's data-efficiency axis: both methods trained on N scenes.

For every condition (a name and an experiment's dataset: the study's E1 or E2, the winding
world's, an online-map view), every size N (``--sizes``; 0 is every training scene), both
models and every seed, it trains a cost function with the study config's ``[train]`` and
``train_scenes = N`` (the first N of a permutation drawn from the seed: nested sizes, the
seeds' subsets differ), and evaluates it with the config's ``[eval] samples`` on the
dataset's test split, the same test scenes for every N (E1's figure on its flat-road test
scenes, as the study's). Writes ``--out``:

- ``runs/<condition>-<model>-n<N>-s<seed>/`` and ``eval/<same>.json``: each run and its
  evaluation (a finished one is not run again: the script resumes);
- ``data_efficiency.json``: per condition and N, each model's Hausdorff distance (cells) by
  seed, their mean, min and max, and the ratio ours / Wulfmeier of the means, with the
  seeds' min-max of the ratio (each seed's ours over each seed's Wulfmeier: the pairs of
  one seed share their training scenes);
- ``data_efficiency.png``: that ratio against N, one line per condition.

    python3 experiments/data_efficiency.py --config experiments/kinematics.toml --out de/ \\
        --condition winding-E2=kin/experiments/E2 --condition study-E2=results/experiments/E2

``--view NAME=DATASET:SHARDS`` adds a condition of another map view: DATASET's scenes, each in
its split, from the drives' datasets under SHARDS (the online-map features of a study's
shards-online/, a weak-feature condition). ``--quick`` runs the config's [quick] profile (a
few steps, one seed): a smoke test.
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
from offroad_irl.study import _chosen, _measure, _pool, _threads, load_study  # noqa: E402

MODELS = ("kinematic", "wulfmeier")


def _job(key: str, data: Path, run: Path, kept: Path, cfg, samples: int, jobs: int,
         flat_only: bool) -> dict:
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
           "train_scenes": cfg.train_scenes}
    atomic_write(kept, json.dumps(out) + "\n")
    return out


def summarise(done: dict[str, dict], conditions: dict[str, Path], sizes: list[int],
              seeds: list[int]) -> dict:
    table: dict = {}
    for cond in conditions:
        for n in sizes:
            per = {m: [done.get(f"{cond}-{m}-n{n}-s{s}", {}).get("hd_cells") for s in seeds]
                   for m in MODELS}
            if any(v is None for vs in per.values() for v in vs):
                continue
            entry = {m: {"by_seed": vs, "mean": float(np.mean(vs)), "min": float(min(vs)),
                         "max": float(max(vs))} for m, vs in per.items()}
            pairs = [a / b for a, b in zip(per["kinematic"], per["wulfmeier"], strict=True)]
            entry["ratio"] = entry["kinematic"]["mean"] / entry["wulfmeier"]["mean"]
            entry["ratio_by_seed_min"], entry["ratio_by_seed_max"] = min(pairs), max(pairs)
            entry["spreads_overlap"] = not (entry["kinematic"]["max"] < entry["wulfmeier"]["min"]
                                            or entry["wulfmeier"]["max"]
                                            < entry["kinematic"]["min"])
            table.setdefault(cond, {})[str(n)] = entry
    return table


def figure(table: dict, path: Path, all_sizes: dict[str, int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for cond, by_n in table.items():
        ns = sorted(by_n, key=lambda n: int(n) or all_sizes[cond])
        x = [int(n) or all_sizes[cond] for n in ns]
        y = [by_n[n]["ratio"] for n in ns]
        lo = [by_n[n]["ratio_by_seed_min"] for n in ns]
        hi = [by_n[n]["ratio_by_seed_max"] for n in ns]
        ax.errorbar(x, y, yerr=[np.subtract(y, lo), np.subtract(hi, y)], marker="o",
                    capsize=3, label=cond)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(0.8, color="k", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_xlabel("training scenes")
    ax.set_ylabel("Hausdorff distance, ours / Wulfmeier")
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
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 100, 200, 0])
    ap.add_argument("--quick", action="store_true", help="the config's [quick] profile")
    args = ap.parse_args()
    doc = load_study(args.config, args.quick)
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
    all_sizes = {n: sum(r.split == "train" for r in read_rows(f)) for n, f in conditions.items()}
    todo, done = [], {}
    for cond, data in conditions.items():
        for n in args.sizes:
            if n > all_sizes[cond]:
                raise SystemExit(f"{cond}: {n} training scenes asked, {data} has "
                                 f"{all_sizes[cond]}")
            for model in MODELS:
                for seed in study.seeds:
                    key = f"{cond}-{model}-n{n}-s{seed}"
                    kept = args.out / "eval" / f"{key}.json"
                    if kept.exists():
                        done[key] = json.loads(kept.read_text())
                        continue
                    cfg = replace(doc["train"], model=model, seed=seed, train_scenes=n)
                    todo.append((key, data, args.out / "runs" / key, kept, cfg,
                                 doc["eval"].samples, study.jobs, "E1" in cond))
    (args.out / "eval").mkdir(parents=True, exist_ok=True)
    print(f"{len(todo)} runs to train and evaluate, {len(done)} done", flush=True)
    jobs = min(study.jobs, len(todo))
    if jobs <= 1:
        for task in todo:
            got = _job(*task[:6], 1, task[7])
            done[got["key"]] = got
            print(json.dumps(got), flush=True)
    else:
        from concurrent.futures import as_completed

        with _pool(jobs) as pool:
            futures = [pool.submit(_job, *task) for task in todo]
            for f in as_completed(futures):
                got = f.result()
                done[got["key"]] = got
                print(json.dumps(got), flush=True)
    table = summarise(done, conditions, args.sizes, study.seeds)
    result = {"config": str(args.config), "sizes": args.sizes, "seeds": study.seeds,
              "training_scenes_of_all": all_sizes,
              "conditions": {k: str(v) for k, v in conditions.items()}, "table": table}
    atomic_write(args.out / "data_efficiency.json", json.dumps(result, indent=1) + "\n")
    figure(table, args.out / "data_efficiency.png", all_sizes)
    for cond, by_n in table.items():
        for n, e in by_n.items():
            print(f"{cond:>16} N={n:>4}: ours {e['kinematic']['mean']:.2f} "
                  f"({e['kinematic']['min']:.2f}-{e['kinematic']['max']:.2f}), Wulfmeier "
                  f"{e['wulfmeier']['mean']:.2f} ({e['wulfmeier']['min']:.2f}-"
                  f"{e['wulfmeier']['max']:.2f}), ratio {e['ratio']:.2f}")


if __name__ == "__main__":
    main()
