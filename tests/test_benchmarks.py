"""Every benchmark's quick mode runs and prints its figures, so that none can break unnoticed.

No time is asserted (these machines are too noisy for that): the figures the docs quote come
from the full runs. These take about five minutes together, so ``python3 -m pytest`` leaves
them out (the ``bench_smoke`` marker); ``.ci/run`` runs them after the suite with
``python3 -m pytest -m bench_smoke tests/test_benchmarks.py``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from conftest import REPO

# script and options -> the figures its figures line names, in order
QUICK = {
    ("bench_irl.py", "--quick"): ["rl_ms", "svf_ms", "rl_x_floor", "svf_x_floor", "step_ms"],
    ("bench_map.py", "--quick"): ["rtf", "peak_mb", "decode_clouds_per_s",
                                  "packets_decode_sweeps_per_s"],
    ("bench_build.py", "--quick"): ["rtf", "peak_mb", "scenes"],
    ("bench_build.py", "--quick", "--executors"): ["serial_s", "ray_s", "speedup",
                                                   "serial_omp1_s", "speedup_omp1"],
    ("bench_simulate.py", "--quick"): ["scans_per_s", "mb_per_scan", "drive_s_per_wall_s"],
    ("bench_synth.py", "--quick"): ["scenes_per_s"],
    ("bench_readers.py", "--quick"): ["readers_v2", "readers_v1", "median_ratio_v2_over_v1"],
    ("bench_scale.py", "--quick"): ["peak_mb_8", "peak_mb_16", "train_steps_per_s"],
    ("bench_jobs.py", "--quick"): ["serial_s", "jobs2_s", "speedup"],
    ("bench_costmap.py", "--quick"): ["costmap_hz", "path_hz"],
}


def _positive(value: str) -> bool:
    """A figure: a positive number, or a count ``n/m`` of at least one."""
    if re.fullmatch(r"\d+/\d+", value):
        return int(value.split("/")[0]) > 0
    try:
        return float(value) > 0  # nan fails too
    except ValueError:
        return False


@pytest.mark.bench_smoke
@pytest.mark.parametrize("command", sorted(QUICK), ids=" ".join)
def test_quick_mode_runs_and_prints_its_figures(command, tmp_path):
    script, *options = command
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    res = subprocess.run([sys.executable, str(REPO / "benchmarks" / script), *options],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    keys = QUICK[command]
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith(f"{keys[0]}=")]
    assert lines, res.stdout[-2000:]
    figures = dict(re.findall(r"(\w+)=(\S+)", lines[-1]))
    assert list(figures) == keys, lines[-1]
    bad = {k: v for k, v in figures.items() if not _positive(v)}
    assert not bad, lines[-1]
