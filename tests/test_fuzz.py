"""Property-based tests: the PointCloud2 decoder against a ``struct`` reference on any field
layout, and the dataset's write/read round trip on random scenes. Seeds are fixed
(``derandomize``), so a failure reproduces."""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offroad_data.dataset.shards import SceneRow, read_rows, write_dataset
from offroad_data.errors import OffroadDataError
from offroad_data.ingest.bags import decode_scan
from offroad_data.ingest.pointcloud import cloud_to_array
from offroad_data.lattice import Lattice

FUZZ = settings(max_examples=80, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
# PointField datatype -> struct code
CODES = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}
NAMES = ["x", "y", "z", "intensity", "ring", "time", "extra"]


@st.composite
def clouds(draw):
    """A PointCloud2 message (as the decoder sees it) and the values it holds, written with
    ``struct``: any subset and order of fields, any datatypes, gaps between fields, padding
    after them and after each row, either byte order, NaN and inf in float fields."""
    names = draw(st.lists(st.sampled_from(NAMES), min_size=1, max_size=len(NAMES), unique=True))
    if draw(st.booleans()):  # most clouds have the three coordinates
        names = ["x", "y", "z"] + [n for n in names if n not in "xyz"]
    fields, offset = [], 0
    for name in draw(st.permutations(names)):
        dt = draw(st.sampled_from(sorted(CODES)))
        offset += draw(st.integers(0, 3))  # a gap before the field
        fields.append(SimpleNamespace(name=name, offset=offset, datatype=dt, count=1))
        offset += struct.calcsize(CODES[dt])
    point_step = offset + draw(st.integers(0, 5))
    width, height = draw(st.integers(0, 12)), draw(st.integers(1, 3))
    row_step = width * point_step + draw(st.integers(0, 7))
    big = draw(st.booleans())
    order = ">" if big else "<"
    values = {}
    for f in fields:
        code = CODES[f.datatype]
        n = width * height
        if code in "fd":
            el = st.floats(allow_nan=True, allow_infinity=True, width=32 if code == "f" else 64)
        else:
            lo, hi = ((-(2 ** (8 * struct.calcsize(code) - 1)), 2 ** (8 * struct.calcsize(code) - 1) - 1)
                      if code.islower() else (0, 2 ** (8 * struct.calcsize(code)) - 1))
            el = st.integers(lo, hi)
        values[f.name] = draw(st.lists(el, min_size=n, max_size=n))
    pad = draw(st.integers(0, 255))
    data = bytearray([pad]) * (row_step * height + draw(st.integers(0, 4)))
    for r in range(height):
        for c in range(width):
            k = r * width + c
            for f in fields:
                struct.pack_into(order + CODES[f.datatype], data,
                                 r * row_step + c * point_step + f.offset, values[f.name][k])
    msg = SimpleNamespace(fields=fields, point_step=point_step, row_step=row_step, width=width,
                          height=height, is_bigendian=big, data=bytes(data),
                          header=SimpleNamespace(stamp=SimpleNamespace(sec=100, nanosec=5)))
    return msg, values


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


@FUZZ
@given(clouds())
def test_the_decoder_reads_what_struct_wrote(cloud):
    msg, values = cloud
    pts = cloud_to_array(msg)
    assert len(pts) == msg.width * msg.height
    for name, want in values.items():
        got = pts[name].tolist()
        assert all(_same(float(g), float(w)) for g, w in zip(got, want, strict=True)), name


@FUZZ
@given(clouds())
def test_decode_scan_drops_exactly_the_non_finite_points(cloud):
    msg, values = cloud
    if not {"x", "y", "z"} <= values.keys():
        with pytest.raises(OffroadDataError, match="the cloud has no"):
            decode_scan(msg, 3, "/pts")
        return
    scan = decode_scan(msg, 3, "/pts")
    xyz = np.array([values[a] for a in "xyz"], dtype=np.float64).T.reshape(-1, 3)
    # the decoder reads each coordinate in its own type, then as float64
    ok = np.isfinite(xyz).all(1) if len(xyz) else np.zeros(0, bool)
    with np.errstate(invalid="ignore", over="ignore"):
        ok &= np.isfinite(xyz.sum(1)) if len(xyz) else ok
    assert scan.dropped == int((~ok).sum())
    np.testing.assert_array_equal(scan.xyz, xyz[ok])


@FUZZ
@given(clouds(), st.sampled_from(["point_step", "row_step", "data", "offset"]),
       st.integers(1, 9))
def test_a_cloud_whose_sizes_do_not_add_up_is_an_error_not_a_crash(cloud, what, by):
    msg, _ = cloud
    if what == "point_step":
        msg.point_step = max(0, msg.point_step - by)
    elif what == "row_step":
        msg.row_step = max(0, msg.row_step - by)
    elif what == "data":
        msg.data = msg.data[: max(0, len(msg.data) - by - 4)]
    else:
        msg.fields[-1].offset += msg.point_step
    try:
        cloud_to_array(msg)
    except OffroadDataError:
        return
    # still valid: then it decodes every point
    assert len(cloud_to_array(msg)) == msg.width * msg.height


@st.composite
def scene_rows(draw):
    """A few random scenes of one small grid: features, labels, a trajectory, and a lattice
    path (a random walk of feasible moves) with its start and goal."""
    size = draw(st.integers(4, 9))
    n_ch, n_lab = draw(st.integers(1, 3)), draw(st.integers(1, 2))
    lat = Lattice.kinematic()
    rows = []
    for k in range(draw(st.integers(1, 4))):
        seed = draw(st.integers(0, 2 ** 32 - 1))
        rng = np.random.default_rng(seed)
        state = (size // 2, size // 2, int(rng.integers(8)))
        path = [state]
        for _ in range(draw(st.integers(0, 6))):
            nxt = [lat.step(path[-1], a) for a in range(lat.n_actions)]
            nxt = [s for s in nxt if 0 <= s[0] < size and 0 <= s[1] < size]
            path.append(nxt[int(rng.integers(len(nxt)))])
        path = np.array(path, np.int64)
        traj = np.column_stack([path[:, 1] + rng.random(len(path)),
                                path[:, 0] + rng.random(len(path)), np.arange(len(path)) * 0.5])
        rows.append(SceneRow(
            scene_id=f"s-{k}", source=draw(st.text("abc-_.", min_size=1, max_size=8)),
            behavior=draw(st.sampled_from(["expert", "avoid"])), derived_from=None,
            tags=draw(st.lists(st.sampled_from(["flat-road", "negative-obstacles"]),
                               unique=True)),
            split=draw(st.sampled_from(["train", "val", "test"])),
            t_start_ns=int(rng.integers(0, 2 ** 62)), t_end_ns=int(rng.integers(0, 2 ** 62)),
            features=rng.normal(0, 3, (n_ch, size, size)).astype(np.float32),
            labels=rng.integers(0, 2, (n_lab, size, size)).astype(np.uint8),
            T_world_grid=rng.normal(0, 100, (3, 3)), z_ref=float(rng.normal()),
            trajectory=traj.astype(np.float32).astype(np.float64), lattice_path=path,
            start=tuple(int(x) for x in path[0]), goal=(int(path[-1, 0]), int(path[-1, 1])),
            quality={"observed_fraction": float(rng.random())}))
    return rows, n_ch, n_lab


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(scene_rows(), st.integers(1, 3))
def test_the_dataset_round_trip_keeps_every_field(tmp_path_factory, drawn, shard_size):
    rows, n_ch, n_lab = drawn
    out = tmp_path_factory.mktemp("rt") / "d"
    write_dataset(out, rows, channels=[f"c{k}" for k in range(n_ch)],
                  labels=[f"l{k}" for k in range(n_lab)], lattice=Lattice.kinematic(),
                  resolution=0.25, provenance={}, shard_size=shard_size)
    back = read_rows(out)
    assert len(back) == len(rows)
    for a, b in zip(rows, back, strict=True):
        for name in ("scene_id", "source", "behavior", "derived_from", "tags", "split",
                     "t_start_ns", "t_end_ns", "start", "goal"):
            assert tuple(getattr(b, name)) == tuple(getattr(a, name)) if isinstance(
                getattr(a, name), (list, tuple)) else getattr(b, name) == getattr(a, name), name
        np.testing.assert_array_equal(b.features, a.features)
        np.testing.assert_array_equal(b.labels, a.labels)
        np.testing.assert_array_equal(b.lattice_path, a.lattice_path)
        np.testing.assert_array_equal(b.T_world_grid, a.T_world_grid)
        np.testing.assert_allclose(b.trajectory, a.trajectory, rtol=0, atol=0)
        assert b.z_ref == a.z_ref
        assert b.quality["observed_fraction"] == a.quality["observed_fraction"]
