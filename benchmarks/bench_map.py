"""Map the sample bag and full-resolution simulated drives; report speed and memory.

    python benchmarks/bench_map.py [--work DIR]
    python benchmarks/bench_map.py --quick      # 1-2 s drives: a smoke test (CI)

Simulates 30 s and 60 s drives at 10 Hz (kept in --work to reuse), maps each in a fresh
process (so peak memory is that of the mapping alone), and prints the time per stage
(decode, poses, deskew, registration, accumulation), the real-time factor (bag seconds over
wall seconds, registration included) and peak memory. The decode rate is measured on clouds
already read from the bag (deserialisation, field decoding and NaN filtering), next to the
rate with the bag reading included. A 10 s drive written as raw HDL-64E packets
(velodyne_msgs/VelodyneScan, 348 packets a sweep) gives the packet decode rate the same way
(deserialisation, velodyne-decoder, times and rings), with its ratio to the PointCloud2 rate
of the same process; target: at least 20 sweeps/s, twice the sensor's 10 Hz. Last line:
``rtf=<bag seconds / wall seconds> peak_mb=<float> decode_clouds_per_s=<float>
packets_decode_sweeps_per_s=<float>`` for the 60 s drive and the packet drive.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = """
import json, resource, sys, time
from offroad_data.mapping.chain import build_map
t = time.perf_counter()
res = build_map([sys.argv[1]])
wall = time.perf_counter() - t
print(json.dumps({"wall": wall, "bag": res.bag_seconds, "scans": len(res.records),
                  "timings": res.timings,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def map_in_child(bag: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(bag)], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def decode_rates(bag: Path, n: int = 100) -> tuple[float, float]:
    """Sweeps per second: (decode of in-memory messages, read from the bag plus decode), for
    the bag's LiDAR topic (PointCloud2 or raw packets)."""
    from offroad_data.ingest.bags import LIDAR_TYPES, open_bag, scan_decoder
    from offroad_data.ingest.bags import messages as topic_messages

    with open_bag([bag]) as reader:
        conn = next(c for c in reader.connections if c.msgtype in LIDAR_TYPES)
        decode_scan = scan_decoder(reader, conn.topic)
        n = min(n, conn.msgcount)
        raws = []
        t0 = time.perf_counter()
        for k, (_, _, msg) in enumerate(topic_messages(reader, conn.topic)):
            decode_scan(msg, k, conn.topic)
            if k + 1 == n:
                break
        with_read = n / (time.perf_counter() - t0)
        for _, _, raw in reader.messages(connections=[conn]):
            raws.append(raw)
            if len(raws) == 20:
                break
        t0 = time.perf_counter()
        for k in range(n):
            msg = reader.deserialize(raws[k % len(raws)], conn.msgtype)
            decode_scan(msg, k, conn.topic)
        pure = n / (time.perf_counter() - t0)
    return pure, with_read


def simulate(work: Path, seconds: float, lidar_format: str = "pointcloud2") -> Path:
    from offroad_data.sim.config import SimConfig
    from offroad_data.sim.simulate import simulate as run

    bag = work / f"drive{seconds:g}s-{lidar_format}.bag"
    if not bag.exists():
        cfg = SimConfig.from_dict({"duration": seconds, "scan_rate": 10.0, "compression": "none",
                                   "seed": 11, "lidar": {"format": lidar_format}})
        run(cfg, bag, progress=False)
    return bag


def line(name: str, r: dict) -> str:
    t = r["timings"]
    per = {k: v / r["scans"] * 1e3 for k, v in t.items()}
    stages = " ".join(f"{k} {v:.1f}" for k, v in per.items())
    return (f"{name}: {r['scans']} scans, {r['bag']:.1f} s of bag in {r['wall']:.1f} s -> "
            f"rtf {r['bag'] / r['wall']:.2f}, peak {r['peak_mb']:.0f} MB; ms/scan: {stages}")


def work_folder(doc: str, prefix: str) -> tuple[Path, bool]:
    """The ``--work DIR`` (a new temporary folder by default) and ``--quick`` of a benchmark's
    command line."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None, help="folder for the simulated bags")
    ap.add_argument("--quick", action="store_true", help="short drives: a smoke test")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix=prefix))
    work.mkdir(parents=True, exist_ok=True)
    return work, args.quick


def main() -> None:
    work, quick = work_folder(__doc__, "bench_map.")
    short, long, packets = (1.0, 2.0, 1.0) if quick else (30.0, 60.0, 10.0)
    if not quick:
        sample = map_in_child(REPO / "sample_data" / "sample.bag")
        print(line("sample bag (0.68 Hz sweeps, bz2)", sample))
    bags = {s: simulate(work, s) for s in (short, long)}
    results = {s: map_in_child(b) for s, b in bags.items()}
    for s, r in results.items():
        print(line(f"{s:g} s drive (10 Hz, HDL-64E)", r))
    m30, m60 = results[short]["peak_mb"], results[long]["peak_mb"]
    print(f"peak memory {short:g} s -> {long:g} s: {m30:.0f} -> {m60:.0f} MB "
          f"(ratio {m60 / m30:.2f})")
    pure, with_read = decode_rates(bags[long], n=10 if quick else 100)
    print(f"decode: {pure:.0f} clouds/s from memory, {with_read:.0f} clouds/s with the bag reading")
    packet_bag = simulate(work, packets, "packets")
    rp = map_in_child(packet_bag)
    print(line(f"{packets:g} s drive as raw packets (velodyne_msgs/VelodyneScan)", rp))
    ppure, pwith_read = decode_rates(packet_bag, n=5 if quick else 100)
    print(f"packet decode: {ppure:.1f} sweeps/s from memory ({ppure / pure:.2f} x the PointCloud2 "
          f"rate), {pwith_read:.1f} sweeps/s with the bag reading; target 20")
    r = results[long]
    print(f"rtf={r['bag'] / r['wall']:.2f} peak_mb={r['peak_mb']:.1f} decode_clouds_per_s={pure:.1f} "
          f"packets_decode_sweeps_per_s={ppure:.1f}")


if __name__ == "__main__":
    main()
