"""Speed of synthesized demonstrations on the scenes built from the sample bag.

    python benchmarks/bench_synth.py [--repeat 3]
    python benchmarks/bench_synth.py --quick        # one repeat: a smoke test (CI)

Builds the sample bag's dataset (ground truth beside it), then times ``cross-all`` (and the
other behaviours) over its scenes, best of ``--repeat``. The reference, in the same
process, is one plain shortest path per scene on the same lattice and grid (no stages, no
behaviour masks): the floor of any lattice planner here. Last line:
``scenes_per_s=<float>`` for cross-all.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from offroad_data.dataset.build import build_dataset
from offroad_data.dataset.shards import read_info, read_rows
from offroad_data.demos.synth import plan_path, synthesize
from offroad_data.lattice import Lattice

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--labels", default="detected", choices=["detected", "truth"])
    ap.add_argument("--quick", action="store_true", help="one repeat")
    args = ap.parse_args()
    if args.quick:
        args.repeat = 1
    with tempfile.TemporaryDirectory() as tmp:
        ds = Path(tmp) / "sample"
        build_dataset([REPO / "sample_data" / "sample.bag"], ds)
        info, rows = read_info(ds), read_rows(ds)
    lattice = Lattice.from_dict(info["lattice"])
    res = info["grid"]["resolution"]
    print(f"{len(rows)} scenes of {info['grid']['height']} x {info['grid']['width']} cells, "
          f"lattice {lattice.n_orientations} x {lattice.n_actions}, labels {args.labels}")

    def best(fn) -> float:
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return min(times)

    ones = np.ones(rows[0].features.shape[-2:])
    ref = best(lambda: [plan_path(ones, r.start, r.goal, lattice, res) for r in rows])
    print(f"reference, one plain shortest path a scene: {len(rows) / ref:.2f} scenes/s")
    rate = {}
    for behavior in ("avoid", "cross-blocking", "cross-all"):
        results = []
        t = best(lambda b=behavior, out=results: out.append(
            [synthesize(r, info["labels"], b, lattice, res, labels=args.labels) for r in rows]))
        kept = sum(x.path is not None for x in results[-1])
        rate[behavior] = len(rows) / t
        print(f"{behavior:<15} {rate[behavior]:6.2f} scenes/s ({t / ref:4.1f}x the reference), "
              f"kept {kept} of {len(rows)}")
    print(f"scenes_per_s={rate['cross-all']:.2f}")


if __name__ == "__main__":
    main()
