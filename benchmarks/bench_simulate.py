"""Simulate a full-resolution drive and report the speed and size of what it writes.

    python benchmarks/bench_simulate.py [--duration 10] [--scenario mixed] [--memory]
    python benchmarks/bench_simulate.py --duration 120 --scan-rate 2 --scenario negative-obstacles
                                        # a drive as the study simulates it
    python benchmarks/bench_simulate.py --quick     # a 1 s drive: a smoke test (CI)

Prints the wall time, the ratio of simulation speed to the sensor's 10 Hz (real time),
the ratio of the time per scan to a bare open3d cast of the same rays against the same
scene in this process (the floor for ray casting), and the triangles the drive's scenes
were built of against one scene of every tile at each tile change (building a scene is
about 0.5 us a triangle: at the study's 2 Hz it was most of the casting time).
``--memory`` also simulates drives of 10 s and 30 s in fresh processes and prints their peak
memory (it should not grow). Last line: ``scans_per_s=<float> mb_per_scan=<float>
drive_s_per_wall_s=<float>`` (simulated seconds a wall second).
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from offroad_data.sim.config import SimConfig
from offroad_data.sim.lidar import Hdl64e
from offroad_data.sim.mesh import SceneCache
from offroad_data.sim.simulate import simulate
from offroad_data.sim.vehicle import drive
from offroad_data.sim.world import World


def bare_cast_ms(config: SimConfig, repeats: int = 10) -> float:
    """Milliseconds for one open3d cast of a full sweep's rays (scene already built)."""
    world = World(config, 200.0)
    traj = drive(world, 2.0, 0.01)
    scenes = SceneCache(world, config.lidar.max_range)
    lidar = Hdl64e(config.lidar, 0)
    lidar.sweep(scenes, 0.5, traj.pose_at)  # builds the scene
    d = lidar.directions.reshape(-1, 3)
    rays = np.concatenate([np.tile([0.0, 0.0, 2.0], (len(d), 1)), d], 1).astype(np.float32)
    tensor = o3d.core.Tensor(rays)
    scenes.scene.cast_rays(tensor)
    t0 = time.perf_counter()
    for _ in range(repeats):
        scenes.scene.cast_rays(tensor)
    return (time.perf_counter() - t0) / repeats * 1e3


def scene_triangles(config: SimConfig) -> tuple[int, int, int]:
    """Tile changes of the drive, the triangles its scenes are built of, and those of one
    scene of every tile at each change (the scenes are filled, not cast: no BVH built)."""
    from offroad_data.sim.simulate import sweep_starts

    world = World(config, config.vehicle.speed_max * config.duration + 150.0)
    traj = drive(world, config.duration, 1.0 / config.imu.rate_hz)
    scenes = SceneCache(world, config.lidar.max_range)
    lidar = Hdl64e(config.lidar, 0)
    centres = np.array([lidar.scene_centre(float(t), traj.pose_at) for t in sweep_starts(config)])
    scenes.expect(centres)
    for c in centres:
        scenes.update(c)
    return scenes.rebuilds, scenes.built_triangles, scenes.wanted_triangles


def peak_mb_of_drive(duration: float) -> float:
    """Peak resident memory (MB) of a fresh process that simulates a drive of ``duration`` s."""
    code = (
        "import resource, tempfile, pathlib\n"
        "from offroad_data.sim.config import SimConfig\n"
        "from offroad_data.sim.simulate import simulate\n"
        "with tempfile.TemporaryDirectory() as d:\n"
        f"    simulate(SimConfig(duration={duration}, scan_rate=10.0), pathlib.Path(d) / 'm.bag',"
        " progress=False)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--scenario", default="mixed")
    ap.add_argument("--scan-rate", type=float, default=10.0,
                    help="sweeps published a second (the study: 2)")
    ap.add_argument("--memory", action="store_true", help="peak memory of 10 s and 30 s drives")
    ap.add_argument("--quick", action="store_true", help="a 1 s drive, no --memory")
    args = ap.parse_args()
    if args.quick:
        args.duration, args.memory = 1.0, False
    if args.memory:
        m10, m30 = peak_mb_of_drive(10.0), peak_mb_of_drive(30.0)
        print(f"peak memory: 10 s drive {m10:.0f} MB, 30 s drive {m30:.0f} MB "
              f"(ratio 30 s / 10 s = {m30 / m10:.2f})")
    config = SimConfig(duration=args.duration, scenario=args.scenario, scan_rate=args.scan_rate)
    floor_ms = bare_cast_ms(config, repeats=2 if args.quick else 10)
    with tempfile.TemporaryDirectory() as tmp:
        summary = simulate(config, Path(tmp) / "bench.bag", progress=False)
    per_scan_ms = summary.wall_s / summary.scans * 1e3
    scans_per_s = summary.scans / summary.wall_s
    mb_per_scan = summary.bag_bytes / summary.scans / 1e6
    print(f"drive: {args.duration:g} s, {summary.distance_m:.1f} m, {summary.scans} scans, "
          f"{summary.points / summary.scans:.0f} points/scan, lz4 chunks")
    print(f"wall: {summary.wall_s:.2f} s in all, {per_scan_ms:.1f} ms per scan (everything "
          f"included: world, driver, mesh tiles, casting, packing, bag, truth)")
    print(f"bare open3d cast of one sweep: {floor_ms:.1f} ms -> per-scan time / cast = "
          f"{per_scan_ms / floor_ms:.2f}")
    print(f"real-time factor (scans/s over the 10 Hz sensor): {scans_per_s / 10.0:.2f}")
    changes, built, wanted = scene_triangles(config)
    print(f"scenes: {changes} tile changes, {built / 1e6:.1f} M triangles built; one scene of "
          f"every tile a change: {wanted / 1e6:.1f} M (built / that = {built / wanted:.2f})")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory of this process: {peak:.0f} MB")
    print(f"scans_per_s={scans_per_s:.2f} mb_per_scan={mb_per_scan:.2f} "
          f"drive_s_per_wall_s={args.duration / summary.wall_s:.2f}")


if __name__ == "__main__":
    main()
