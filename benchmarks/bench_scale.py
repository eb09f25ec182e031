"""Memory of training against dataset size: ``train`` reads scenes a batch at a time.

    python benchmarks/bench_scale.py [--sizes 500 5000] [--steps 10] [--in-memory]
    python benchmarks/bench_scale.py --quick        # 8 and 16 scenes, 1 step: a smoke test (CI)

Builds the sample bag's dataset (3 scenes of 10 channels, 100 x 100) once, then datasets of
each size (500 and 5,000 scenes by default) from copies of its rows under new ids, each
copy's features scaled by its own factor (1 + 1e-5 k, k = 1..100) so that the shards do not
compress as repeats; all in a temporary folder, deleted at the end (5,000 scenes take about
0.7 GB). On each, in a fresh subprocess: ``load_scenes`` (the pooled statistics of
stats.json, the metadata) and ``train`` of ``--steps`` steps (batch 5, the paper's K and T,
on the CPU); the child reports its peak resident memory (VmHWM). Prints one line per size,
then

    peak_mb_500=... peak_mb_5000=... train_steps_per_s=...
    ratio peak_5000/peak_500=... (target <= 1.5)

(steps/s of the largest dataset, the loading excluded). ``--in-memory`` also trains on each
size with every scene read into memory first (``data.in_memory``, what training held before
it read by batch): the reference for the peak and the steps/s.
The tests run its ``--quick`` mode only (tests/test_benchmarks.py).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

BATCH = 5


def write_copies(base: Path, out: Path, n: int) -> None:
    """A dataset of ``n`` scenes: the rows of ``base`` again and again under new ids, written
    shard by shard (memory holds one shard's rows), statistics merged as the build does."""
    from offroad_data.dataset import shards
    from offroad_data.dataset.buildcache import Moments, count_rows
    from offroad_data.dataset.rows import arrow_schema, rows_table
    from offroad_data.lattice import Lattice

    info = shards.read_info(base)
    rows = shards.read_rows(base)
    schema = arrow_schema(len(info["channels"]), len(info["labels"]), info["grid"]["height"])
    (out / shards.DATA).mkdir(parents=True)
    listed, moments, counts = [], None, {"by_behavior": {}, "by_tag": {}, "by_split": {}}
    for part, k0 in enumerate(range(0, n, 64)):
        chunk = []
        for k in range(k0, min(n, k0 + 64)):
            row = rows[k % len(rows)]
            chunk.append(replace(row, scene_id=f"copy-{k:05d}", split="train",
                                 features=row.features * np.float32(1 + 1e-5 * (k % 100 + 1))))
        listed.append(shards.write_shard(out, f"{shards.DATA}/{shards.SHARD.format(part)}",
                                         rows_table(chunk, schema)))
        m = Moments.of(np.stack([r.features for r in chunk]))
        moments = m if moments is None else moments.merge(m)
        for what, by in count_rows(chunk).items():
            for key, c in by.items():
                counts[what][key] = counts[what].get(key, 0) + c
    std = moments.std()
    stats = {"split": "train", "scenes": n,
             "channels": {c: {"mean": moments.mean[i], "std": float(std[i])}
                          for i, c in enumerate(info["channels"])}}
    (out / shards.STATS).write_text(json.dumps(stats, indent=2) + "\n")
    shards.write_info(out, size=info["grid"]["height"], resolution=info["grid"]["resolution"],
                      channels=info["channels"], labels=info["labels"],
                      lattice=Lattice.from_dict(info["lattice"]),
                      counts={"scenes": n, **counts}, shards=listed,
                      provenance={"made_by": "benchmarks/bench_scale.py"}, where=out)


def peak_mb() -> float:
    """This process's peak resident memory (VmHWM), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def child(data: Path, run: Path, steps: int, in_memory: bool) -> None:
    """Load and pool the statistics, then train (on the scenes read whole into memory where
    ``in_memory``: the reference); print one JSON line."""
    import offroad_irl.train as train_mod
    from offroad_irl.data import in_memory as whole
    from offroad_irl.data import load_scenes
    from offroad_irl.trainconfig import TrainConfig

    t0 = time.perf_counter()
    scenes = load_scenes([data])
    stats = scenes.stats
    if in_memory:
        scenes = whole(scenes)
        train_mod.load_scenes = lambda folders: scenes  # train on these
    load_s = time.perf_counter() - t0
    cfg = TrainConfig(iterations=steps, batch_size=BATCH, eval_every=10**6,
                      checkpoint_every=10**6)
    t0 = time.perf_counter()
    train_mod.train([data], run, cfg, device="cpu", progress=False)
    train_s = time.perf_counter() - t0 - (0 if in_memory else load_s)  # (train loads again)
    print(json.dumps({"scenes": len(scenes), "channels": len(stats), "load_s": load_s,
                      "train_steps_per_s": steps / max(train_s, 1e-9), "peak_mb": peak_mb()}))


def measure(data: Path, run: Path, steps: int, in_memory: bool) -> dict:
    cmd = [sys.executable, __file__, "--child", str(data), str(run), str(steps)]
    out = subprocess.run(cmd + (["--in-memory"] if in_memory else []), check=True,
                         capture_output=True, text=True, cwd=REPO)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 5000])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--in-memory", action="store_true",
                    help="also measure every scene read into memory")
    ap.add_argument("--child", nargs=3, metavar=("DATA", "RUN", "STEPS"), help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="8 and 16 scenes, one step")
    args = ap.parse_args()
    if args.quick:
        args.sizes, args.steps = [8, 16], 1
    if args.child:
        child(Path(args.child[0]), Path(args.child[1]), int(args.child[2]), args.in_memory)
        return
    from offroad_data.dataset.build import build_dataset

    got, mem = {}, {}
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        tmp = Path(tmp)
        build_dataset([REPO / "sample_data" / "sample.bag"], tmp / "sample")
        for n in args.sizes:
            data = tmp / f"scenes-{n}"
            t0 = time.perf_counter()
            write_copies(tmp / "sample", data, n)
            disk = sum(p.stat().st_size for p in data.rglob("*") if p.is_file()) / 2**20
            write_s = time.perf_counter() - t0
            got[n] = measure(data, tmp / f"run-{n}", args.steps, False)
            line = (f"{n:>6} scenes  {disk:7.1f} MB on disk (written in {write_s:.1f} s)  "
                    f"load {got[n]['load_s']:.2f} s  peak {got[n]['peak_mb']:.0f} MB  "
                    f"{got[n]['train_steps_per_s']:.2f} steps/s")
            if args.in_memory:
                mem[n] = whole = measure(data, tmp / f"run-mem-{n}", args.steps, True)
                line += (f"  | in memory: load {whole['load_s']:.2f} s  peak "
                         f"{whole['peak_mb']:.0f} MB  {whole['train_steps_per_s']:.2f} steps/s")
            print(line, flush=True)
            shutil.rmtree(data)
    small, large = min(got), max(got)
    print(" ".join(f"peak_mb_{n}={got[n]['peak_mb']:.0f}" for n in sorted(got))
          + f" train_steps_per_s={got[large]['train_steps_per_s']:.2f}")
    print(f"ratio peak_{large}/peak_{small}={got[large]['peak_mb'] / got[small]['peak_mb']:.2f} "
          "(target <= 1.5)")
    if mem:
        print(f"in memory: peak_mb_{large}={mem[large]['peak_mb']:.0f} train_steps_per_s="
              f"{mem[large]['train_steps_per_s']:.2f}; by batch / in memory at {large} scenes: "
              f"peak {got[large]['peak_mb'] / mem[large]['peak_mb']:.2f}, steps/s "
              f"{got[large]['train_steps_per_s'] / mem[large]['train_steps_per_s']:.2f}")


if __name__ == "__main__":
    main()
