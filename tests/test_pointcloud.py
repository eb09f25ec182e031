"""PointCloud2 decoding against a per-point struct.unpack reference."""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np
import pytest

from offroad_data.errors import OffroadDataError
from offroad_data.ingest.pointcloud import cloud_to_array


def _field(name, offset, datatype, count=1):
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=count)


_BITS = {"f": "I", "d": "Q", "H": "H"}


def _reference(data: bytes, width: int, height: int, point_step: int, row_step: int, layout):
    out = []
    for r in range(height):
        for c in range(width):
            base = r * row_step + c * point_step
            # Raw bits (so NaN payloads compare too): f -> I, d -> Q.
            out.append(tuple(struct.unpack_from("<" + _BITS[fmt], data, base + off)[0]
                             for _, off, fmt in layout))
    return out


@pytest.mark.parametrize("kind", ["velodyne", "float64_padded_rows", "kitti_xyzi"])
def test_decode_matches_struct_reference(kind):
    rng = np.random.default_rng(0)
    if kind == "velodyne":
        layout = [("x", 0, "f"), ("y", 4, "f"), ("z", 8, "f"), ("intensity", 12, "f"),
                  ("ring", 16, "H"), ("time", 18, "f")]
        codes = {"f": 7, "H": 4, "d": 8}
        step, width, height, pad = 22, 37, 1, 0
    elif kind == "float64_padded_rows":
        layout = [("x", 0, "d"), ("y", 8, "d"), ("z", 16, "d"), ("ring", 28, "H")]
        codes = {"d": 8, "H": 4}
        step, width, height, pad = 32, 5, 4, 7
    else:
        layout = [("x", 0, "f"), ("y", 4, "f"), ("z", 8, "f"), ("intensity", 16, "f")]
        codes = {"f": 7}
        step, width, height, pad = 32, 11, 1, 0
    row_step = width * step + pad
    data = rng.integers(0, 256, row_step * height, dtype=np.uint8).tobytes()
    msg = SimpleNamespace(
        fields=[_field(n, o, codes[f]) for n, o, f in layout], point_step=step,
        row_step=row_step, width=width, height=height, is_bigendian=False,
        data=np.frombuffer(data, np.uint8),
    )
    got = cloud_to_array(msg)
    want = _reference(data, width, height, step, row_step, layout)
    assert len(got) == len(want)
    for name_idx, (name, _, _) in enumerate(layout):
        a = got[name]
        bits = a.view(f"<u{a.dtype.itemsize}")
        b = np.array([w[name_idx] for w in want], dtype=bits.dtype)
        assert np.array_equal(bits, b)


def test_field_beyond_point_step_is_an_error():
    msg = SimpleNamespace(fields=[_field("x", 0, 7), _field("time", 20, 7)], point_step=22,
                          row_step=22, width=1, height=1, is_bigendian=False,
                          data=np.zeros(22, np.uint8))
    with pytest.raises(OffroadDataError, match="'time' .* does not fit point_step 22"):
        cloud_to_array(msg)


def test_short_data_is_an_error():
    msg = SimpleNamespace(fields=[_field("x", 0, 7)], point_step=4, row_step=40, width=10,
                          height=1, is_bigendian=False, data=np.zeros(36, np.uint8))
    with pytest.raises(OffroadDataError, match="does not match its 36 bytes"):
        cloud_to_array(msg)
