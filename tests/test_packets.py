"""Raw HDL-64E packets: the simulator writes them, velodyne-decoder reads them back, and a
packet bag maps and builds as its PointCloud2 twin does."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial import cKDTree

from cli.data import main
from offroad_data.dataset.scenes import CHANNELS
from offroad_data.dataset.shards import read_scenes
from offroad_data.errors import OffroadDataError
from offroad_data.ingest.bags import find_topics, messages, open_bag, scan_decoder
from offroad_data.ingest.velodyne import PacketDecoder, read_calibration
from offroad_data.sim.beams import beam_model, decode_grid
from offroad_data.sim.config import SimConfig
from offroad_data.sim.packets import encode_packets
from offroad_data.sim.simulate import simulate

N_COLUMNS = 2083  # the default sweep: 0.1728 degrees a firing


def test_packets_follow_the_manuals_layout():
    """Parsed back with struct, field by field as the HDL-64E manual lays them out."""
    rng = np.random.default_rng(0)
    n_col = 8  # two packets, the second padded
    rotation = np.arange(n_col) * 17 + 35990
    rotation %= 36000
    dist = rng.integers(0, 65536, (n_col, 64))
    inten = rng.integers(0, 256, (n_col, 64))
    buf = encode_packets(rotation, dist, inten, np.array([123456, 3599999999]))
    assert buf.shape == (2, 1206)
    for c in range(n_col):
        packet, firing = divmod(c, 6)
        for half, block_id in ((0, 0xEEFF), (1, 0xDDFF)):
            at = (2 * firing + half) * 100
            bid, rot = struct.unpack_from("<HH", buf[packet], at)
            assert (bid, rot) == (block_id, rotation[c])
            for j in range(32):
                d, i = struct.unpack_from("<HB", buf[packet], at + 4 + 3 * j)
                assert (d, i) == (dist[c, 32 * half + j], inten[c, 32 * half + j])
    assert struct.unpack_from("<L", buf[0], 1200)[0] == 123456
    assert struct.unpack_from("<L", buf[1], 1200)[0] == 3599999999
    # The padding firings continue the rotation and hold no return.
    assert struct.unpack_from("<H", buf[1], 2 * 2 * 100 + 2)[0] == (rotation[-1] + 17) % 36000
    assert not buf[1, 2 * 2 * 100 + 4:2 * 2 * 100 + 100].reshape(32, 3)[:, :2].any()


def test_the_beams_have_the_calibrations_angles():
    """Against the YAML itself: each beam's elevation is its laser's vert_correction and its
    azimuth is minus the head's rotation plus rot_correction (clockwise head), give or take
    the head's turn while a block's 32 lasers fire one after another (at most about one
    firing step, 0.17 degrees; the decoder's timing model)."""
    calib = read_calibration(None)
    beams = beam_model(N_COLUMNS)
    u = beams.direction
    elevation = np.degrees(np.arcsin(u[..., 2]))
    assert np.abs(elevation - np.degrees(calib.values("vert_correction"))[None]).max() < 0.05
    azimuth = np.degrees(np.arctan2(u[..., 1], u[..., 0]))
    expect = -beams.rotation[:, None] / 100.0 + np.degrees(calib.values("rot_correction"))[None]
    diff = (azimuth - expect + 180.0) % 360.0 - 180.0
    assert np.abs(diff).max() < 0.25
    assert np.abs(diff).mean() < 0.1
    # The lasers sit up to about 20 cm off the head's centre (vert_offset_correction).
    off = np.linalg.norm(beams.origin, axis=-1)
    assert 0.1 < off.max() < 0.3


def test_decoded_counts_land_on_the_beams_where_the_simulator_aimed():
    """The calibration inverted: the count the simulator writes for a hit at distance t
    along a beam decodes to that point, within 1 cm up to 15 m and 4 cm beyond. The decoder's
    points are not quite on a line (1-3 cm of curvature at 60-120 m) and step back by up
    to 3 cm at 25 m, where its two-point distance correction ends; elsewhere the distance
    along the beam is right to the 2 mm count."""
    beams = beam_model(N_COLUMNS)
    rng = np.random.default_rng(1)
    col, laser = np.indices((N_COLUMNS, 64)).reshape(2, -1)
    t = rng.uniform(2.0, 120.0, col.size)
    counts = np.round(beams.counts(t, col, laser))
    assert np.isfinite(counts).all()
    grid = np.zeros((N_COLUMNS, 64), np.int64)
    grid[col, laser] = counts
    decoded = decode_grid(beams.calib, beams.rotation, grid)[col, laser]
    aimed = beams.origin[col, laser] + t[:, None] * beams.direction[col, laser]
    err = np.linalg.norm(decoded - aimed, axis=1)
    along = np.abs(np.sum((decoded - aimed) * beams.direction[col, laser], axis=1))
    assert err.max() < 0.04
    assert np.percentile(err, 99) < 0.02
    assert err[t < 15.0].max() < 0.01
    assert along[(t < 20.0) | (t > 30.0)].max() < 0.0015


def _drive(tmp_path, fmt, lidar_format, **changes):
    cfg = SimConfig.from_dict({"seed": 7, "scenario": "negative-obstacles", "duration": 1.2,
                               "scan_rate": 5.0, "format": fmt,
                               "compression": "none" if fmt == "ros1" else "zstd",
                               "lidar": {"format": lidar_format}, **changes})
    out = tmp_path / f"{lidar_format}-{fmt}{'.bag' if fmt == 'ros1' else ''}"
    return simulate(cfg, out, progress=False).bag


def _scans(bag, calib=None):
    with open_bag([bag]) as reader:
        topics = find_topics(reader)
        decode = scan_decoder(reader, topics.lidar, calib)
        return topics.lidar, [decode(m, i, topics.lidar) for i, _, m in messages(reader, topics.lidar)]


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_a_packet_bag_decodes_to_the_pointcloud2_sweeps_of_the_same_seed(tmp_path, fmt):
    """ROS2 sqlite3 bags carry no message definitions: the type store must know
    velodyne_msgs. Points within 1 cm, the same rings, times within the packet clock's 1 us."""
    topic, clouds = _scans(_drive(tmp_path, fmt, "pointcloud2"))
    ptopic, packets = _scans(_drive(tmp_path, fmt, "packets"))
    assert (topic, ptopic) == ("/velodyne_points", "/velodyne_packets")
    assert len(packets) == len(clouds) == 6
    for a, b in zip(clouds, packets, strict=True):
        assert a.stamp_ns == b.stamp_ns
        assert len(a.xyz) == len(b.xyz) > 100_000
        dist, j = cKDTree(a.xyz).query(b.xyz)
        assert dist.max() < 0.01
        assert np.array_equal(a.ring[j], b.ring)
        assert np.abs(a.time[j] - b.time).max() < 2e-6  # the packets' clock counts microseconds
        assert -1e-6 <= b.time.min() and b.time.max() < 0.1  # float seconds since 1970: 0.2 us


def test_a_sweep_across_the_hour_keeps_its_point_times(tmp_path):
    """The packets' clock counts microseconds past the hour: a sweep that crosses it must
    not send its later points back in time."""
    hour = 1_600_002_000_000_000_000  # 13:00:00 UTC
    bag = _drive(tmp_path, "ros1", "packets", start_time_ns=hour - 50_000_000,
                 duration=0.5)
    _, scans = _scans(bag)
    crossing = next(s for s in scans if s.stamp_ns < hour < s.stamp_ns + 100_000_000)
    assert -1e-6 <= crossing.time.min() and crossing.time.max() < 0.1
    assert (crossing.time > (hour - crossing.stamp_ns) * 1e-9).any()


def test_packet_errors_name_the_message_and_packet(tmp_path):
    bag = _drive(tmp_path, "ros1", "packets", duration=0.3)
    with open_bag([bag]) as reader:
        topics = find_topics(reader)
        _, _, msg = next(messages(reader, topics.lidar))
    decoder = PacketDecoder()
    msg.packets[3].data = msg.packets[3].data[:1000]
    with pytest.raises(OffroadDataError, match=r"/v message 2: packet 3 has 1000 bytes"):
        decoder.decode(msg, 2, "/v")
    with open_bag([bag]) as reader:
        _, _, msg = next(messages(reader, topics.lidar))
    damaged = msg.packets[5].data.copy()
    damaged[200:202] = 0
    msg.packets[5].data = damaged
    with pytest.raises(OffroadDataError, match=r"packet 5 block 2 starts with 0x0000"):
        decoder.decode(msg, 0, "/v")
    with open_bag([bag]) as reader:
        _, _, msg = next(messages(reader, topics.lidar))
    vlp16 = tmp_path / "vlp16.yaml"
    lasers = "\n".join(f"- {{laser_id: {k}, vert_correction: {(k - 8) * 0.03}, "
                       f"rot_correction: 0.0}}" for k in range(16))
    vlp16.write_text(f"distance_resolution: 0.002\nlasers:\n{lasers}\n")
    with pytest.raises(OffroadDataError, match=r"lasers 32-63.*vlp16.yaml has 16"):
        PacketDecoder(vlp16).decode(msg, 0, "/v")


@pytest.mark.parametrize(("text", "match"), [
    ("lasers: [1, 2", "not a YAML file"),
    ("distance_resolution: 0.002\n", "expected a 'lasers' list"),
    ("lasers:\n- {laser_id: 0, vert_correction: 0.1}\n", "laser entry 0 has no rot_correction"),
    ("lasers:\n- {laser_id: 1, vert_correction: 0.1, rot_correction: 0}\n", "laser ids must be"),
    ("lasers:\n- {laser_id: 0, vert_correction: .nan, rot_correction: 0}\n", "finite numbers"),
])
def test_a_bad_calibration_file_is_named(tmp_path, text, match):
    path = tmp_path / "calib.yaml"
    path.write_text(text)
    with pytest.raises(OffroadDataError, match=match) as err:
        read_calibration(path)
    assert str(path) in str(err.value)


def test_inspect_summarises_a_packet_topic(tmp_path):
    bag = _drive(tmp_path, "ros1", "packets", duration=0.3)
    r = CliRunner().invoke(main, ["inspect", str(bag)])
    assert r.exit_code == 0, r.output
    assert "velodyne_msgs/msg/VelodyneScan" in r.output
    assert "packets/scan min 348" in r.output and "firing blocks upper lower" in r.output


def test_build_on_a_packet_bag_gives_the_pointcloud2_bags_scenes(tmp_path):
    """The same drive as packets and as PointCloud2: the same scenes and demonstrations
    (trajectories within 1.2 cm), height features within 1 cm RMS (0.3 mm when measured)."""
    out = {}
    for lidar_format in ("pointcloud2", "packets"):
        cfg = {"seed": 3, "scenario": "mixed", "duration": 14.0, "scan_rate": 2.5,
               "format": "ros1", "compression": "none", "lidar": {"format": lidar_format}}
        bag = simulate(SimConfig.from_dict(cfg), tmp_path / f"{lidar_format}.bag",
                       progress=False).bag
        out[lidar_format] = tmp_path / f"{lidar_format}-scenes"
        r = CliRunner().invoke(main, ["build", "--bag", str(bag), "--out",
                                      str(out[lidar_format]), "--quiet"])
        assert r.exit_code == 0, r.output
    a, b = (read_scenes(out[k]).to_pylist() for k in ("pointcloud2", "packets"))
    assert len(a) == len(b) >= 1
    channels = list(CHANNELS)
    for sa, sb in zip(a, b, strict=True):
        ta, tb = (np.array([[p["row"], p["col"]] for p in s["trajectory"]]) for s in (sa, sb))
        assert ta.shape == tb.shape and np.abs(ta - tb).max() < 0.05  # cells (1.2 cm)
        assert sa["lattice_path"] == sb["lattice_path"]
        fa, fb = (np.asarray(s["features"], float).reshape(len(channels), -1) for s in (sa, sb))
        seen = (fa[channels.index("observed")] > 0) & (fb[channels.index("observed")] > 0)
        assert seen.mean() > 0.3
        for name in ("max_height", "min_height", "mean_height"):
            k = channels.index(name)
            rms = np.sqrt(np.mean((fa[k, seen] - fb[k, seen]) ** 2))
            assert rms < 0.01, (name, rms)
