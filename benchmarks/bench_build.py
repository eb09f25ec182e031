"""Build datasets from the sample bag and a 60 s full-resolution drive; report speed. And
build the same four 15 s drives with ``--jobs 1`` and with ``--executor ray`` (a local Ray of
2 CPUs); report both times and their ratio.

    python benchmarks/bench_build.py [--work DIR] [--executors] [--quick]

``--quick`` (a smoke test, CI): the sample bag alone; with ``--executors``, two 12 s drives
of 2 Hz sweeps.

Each build runs in a fresh process, so its peak memory is its own. The real-time factor is
bag seconds over wall seconds, registration included. The Ray build's time includes starting
the local Ray (printed apart too); both builds must give the same shards (checked). Last line,
for the 60 s drive: ``rtf=<bag seconds / wall seconds> peak_mb=<float> scenes=<int>``; with
``--executors`` (the executor comparison only): ``serial_s=<float> ray_s=<float>
speedup=<serial / ray> serial_omp1_s=<float> speedup_omp1=<float>``, the last two with
``--jobs 1`` run under OMP_NUM_THREADS=1, as Ray runs its workers.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = """
import json, resource, sys, tempfile, time, pathlib
from offroad_data.dataset.build import build_dataset
from offroad_data.ingest.baginfo import bag_info
bag = sys.argv[1]
seconds = bag_info(bag, scan_points=False).duration_s
with tempfile.TemporaryDirectory() as d:
    t = time.perf_counter()
    s = build_dataset([bag], pathlib.Path(d) / "ds")
    wall = time.perf_counter() - t
print(json.dumps({"wall": wall, "bag": seconds, "scenes": s.scenes, "skipped": s.skipped,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


EXECUTOR_CHILD = """
import json, logging, sys, tempfile, time, pathlib
from offroad_data.dataset.build import build_dataset
executor, bags = sys.argv[1], sys.argv[2:]
start = 0.0
t = time.perf_counter()
if executor == "ray":  # started here so that its start-up is timed apart
    import ray
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             logging_level=logging.WARNING, object_store_memory=256 * 2**20)
    start = time.perf_counter() - t
with tempfile.TemporaryDirectory() as d:
    s = build_dataset(bags, pathlib.Path(d) / "ds", executor=executor,
                      jobs=1 if executor == "local" else None)
    wall = time.perf_counter() - t
    info = json.loads((pathlib.Path(d) / "ds" / "info.json").read_text())
print(json.dumps({"wall": wall, "start": start, "scenes": s.scenes,
                  "shards": [x["sha256"] for x in info["shards"]]}))
"""


def build_in_child(bag: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(bag)], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def drive(work: Path, seconds: float, seed: int, scan_rate: float = 10.0) -> Path:
    """A simulated drive of its own seed (kept in ``work`` to reuse), full-rate by default."""
    from offroad_data.sim.config import SimConfig
    from offroad_data.sim.simulate import simulate

    bag = work / f"drive{seconds:g}s-seed{seed}-{scan_rate:g}hz.bag"
    if not bag.exists():
        cfg = SimConfig.from_dict({"duration": seconds, "scan_rate": scan_rate,
                                   "compression": "none", "seed": seed})
        simulate(cfg, bag, progress=False)
    return bag


def executors(work: Path, quick: bool = False) -> str:
    """Four 15 s drives (quick: two of 12 s, 2 Hz sweeps) built with --jobs 1, then as Ray
    tasks on a local Ray of 2 CPUs; prints both and returns the figures' line."""
    from concurrent.futures import ProcessPoolExecutor

    n, seconds, rate = (2, 12.0, 2.0) if quick else (4, 15.0, 10.0)
    with ProcessPoolExecutor(2) as pool:
        bags = list(pool.map(drive, [work] * n, [seconds] * n, (11, 12, 13, 14)[:n],
                             [rate] * n))
    run = {}
    # Ray gives each task's worker OMP_NUM_THREADS=1; --jobs 1 runs as the user's shell has it,
    # and once with one OpenMP thread too, so that the ratio of like to like is there as well.
    for name, executor, env in (("serial", "local", {}), ("ray", "ray", {}),
                                ("serial_omp1", "local", {"OMP_NUM_THREADS": "1"})):
        out = subprocess.run([sys.executable, "-c", EXECUTOR_CHILD, executor, *map(str, bags)],
                             capture_output=True, text=True, check=True,
                             env={**os.environ, **env})
        run[name] = json.loads(out.stdout.strip().splitlines()[-1])
    serial, ray, omp1 = run["serial"], run["ray"], run["serial_omp1"]
    same = serial["shards"] == ray["shards"] == omp1["shards"]
    print(f"{len(bags)} drives of {seconds:g} s, {serial['scenes']} scenes: --jobs 1 in "
          f"{serial['wall']:.1f} s ({omp1['wall']:.1f} s with OMP_NUM_THREADS=1); "
          f"--executor ray (local, 2 CPUs) in {ray['wall']:.1f} s, of which "
          f"{ray['start']:.1f} s starting Ray; same shards: {same}")
    print(f"ratio --jobs 1 / ray: {serial['wall'] / ray['wall']:.2f} "
          f"({serial['wall'] / (ray['wall'] - ray['start']):.2f} without Ray's start); "
          f"with OMP_NUM_THREADS=1: {omp1['wall'] / ray['wall']:.2f} "
          f"({omp1['wall'] / (ray['wall'] - ray['start']):.2f})")
    if not same:
        raise SystemExit("the shards differ between the builds")
    return (f"serial_s={serial['wall']:.1f} ray_s={ray['wall']:.1f} "
            f"speedup={serial['wall'] / ray['wall']:.2f} serial_omp1_s={omp1['wall']:.1f} "
            f"speedup_omp1={omp1['wall'] / ray['wall']:.2f}")


def main() -> None:
    sys.path.insert(0, str(REPO / "benchmarks"))
    from bench_map import simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None, help="folder for the simulated bags")
    ap.add_argument("--executors", action="store_true",
                    help="only the --jobs 1 / --executor ray comparison")
    ap.add_argument("--quick", action="store_true", help="a smoke test (see above)")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_build."))
    work.mkdir(parents=True, exist_ok=True)
    if args.executors:
        print(executors(work, args.quick))
        return

    bags = [("sample bag", REPO / "sample_data" / "sample.bag")]
    if not args.quick:
        bags.append(("60 s drive (10 Hz, HDL-64E)", simulate(work, 60.0)))
    for name, bag in bags:
        r = build_in_child(bag)
        print(f"{name}: {r['scenes']} scenes from {r['bag']:.1f} s of bag in {r['wall']:.1f} s "
              f"-> rtf {r['bag'] / r['wall']:.2f}, peak {r['peak_mb']:.0f} MB, skipped "
              f"{r['skipped']}")
    print(f"rtf={r['bag'] / r['wall']:.2f} peak_mb={r['peak_mb']:.1f} scenes={r['scenes']}")


if __name__ == "__main__":
    main()
