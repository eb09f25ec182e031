"""Two training runs one after the other (torch on every core) against two at a time in
worker processes of one thread each, as ``[study] jobs = 2`` runs them; report the speed-up.

    python benchmarks/bench_jobs.py DATA [--iterations N] [--model kinematic|wulfmeier]
    python benchmarks/bench_jobs.py --quick     # the sample bag's scenes, 2 steps (CI)

DATA is an experiment dataset with a train split (e.g. a study's experiments/E2). The
runs are alike but for their seed. Last line:
``serial_s=<float> jobs2_s=<float> speedup=<serial / jobs2>``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data", type=Path, nargs="?")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--model", default="kinematic")
    ap.add_argument("--quick", action="store_true",
                    help="without DATA: the sample bag's dataset, 2 steps; a smoke test")
    a = ap.parse_args()
    if a.data is None and not a.quick:
        ap.error("DATA is needed (or --quick)")
    if a.quick:
        a.iterations = 2
    with tempfile.TemporaryDirectory() as d:
        if a.data is None:
            from offroad_data.dataset.build import build_dataset

            a.data = Path(d) / "sample"
            build_dataset([Path(__file__).resolve().parents[1] / "sample_data" / "sample.bag"],
                          a.data)
        compare(a)


def compare(a: argparse.Namespace) -> None:
    from offroad_irl.study import _pool, _train_one
    from offroad_irl.trainconfig import TrainConfig

    cfg = TrainConfig(iterations=a.iterations, eval_every=a.iterations,
                      checkpoint_every=a.iterations, val_scenes=10, model=a.model)
    with tempfile.TemporaryDirectory() as d:
        tasks = [(f"seed {s}", a.data, Path(d) / f"serial-{s}", replace(cfg, seed=s), False,
                  "cpu")
                 for s in (0, 1)]
        t = time.perf_counter()
        with _pool(1) as pool:  # a fresh process too, so both sides pay the same start-up
            for task in tasks:
                pool.submit(_train_one, *task, 1).result()
        serial = time.perf_counter() - t
        tasks = [(w, data, run.with_name(run.name.replace("serial", "jobs")), c, r, dev)
                 for w, data, run, c, r, dev in tasks]
        t = time.perf_counter()
        with _pool(2) as pool:
            for f in [pool.submit(_train_one, *task, 2) for task in tasks]:
                f.result()
        jobs2 = time.perf_counter() - t
    print(f"{a.model}, {a.iterations} steps, 2 runs")
    print(f"serial_s={serial:.1f} jobs2_s={jobs2:.1f} speedup={serial / jobs2:.2f}")


if __name__ == "__main__":
    main()
