"""Build datasets from the sample bag and a 60 s full-resolution drive; report speed.

    python benchmarks/bench_build.py [--work DIR]

Each build runs in a fresh process, so its peak memory is its own. The real-time factor is
bag seconds over wall seconds, registration included. Last line, for the 60 s drive:
``rtf=<bag seconds / wall seconds> peak_mb=<float> scenes=<int>``.
"""

from __future__ import annotations

import json
import subprocess
import sys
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


def build_in_child(bag: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(bag)], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    sys.path.insert(0, str(REPO / "benchmarks"))
    from bench_map import simulate, work_folder

    work = work_folder(__doc__, "bench_build.")

    for name, bag in (("sample bag", REPO / "sample_data" / "sample.bag"),
                      ("60 s drive (10 Hz, HDL-64E)", simulate(work, 60.0))):
        r = build_in_child(bag)
        print(f"{name}: {r['scenes']} scenes from {r['bag']:.1f} s of bag in {r['wall']:.1f} s "
              f"-> rtf {r['bag'] / r['wall']:.2f}, peak {r['peak_mb']:.0f} MB, skipped "
              f"{r['skipped']}")
    print(f"rtf={r['bag'] / r['wall']:.2f} peak_mb={r['peak_mb']:.1f} scenes={r['scenes']}")


if __name__ == "__main__":
    main()
