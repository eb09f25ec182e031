"""sensor_msgs/PointCloud2 <-> numpy, without a per-point Python loop."""

from __future__ import annotations

from typing import Any

import numpy as np

from offroad_data.errors import OffroadDataError

# sensor_msgs/PointField datatype codes.
_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def cloud_dtype(fields: Any, point_step: int, bigendian: bool = False) -> np.dtype:
    """Structured dtype of one point from the message's fields and point_step."""
    order = ">" if bigendian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        if f.datatype not in _DATATYPES:
            raise OffroadDataError(f"field {f.name!r} has unknown PointField datatype {f.datatype}")
        base = np.dtype(order + _DATATYPES[f.datatype])
        fmt = base if f.count <= 1 else np.dtype((base, (f.count,)))
        if f.offset + fmt.itemsize > point_step:
            raise OffroadDataError(
                f"field {f.name!r} (offset {f.offset}, {fmt.itemsize} bytes) does not fit "
                f"point_step {point_step}"
            )
        names.append(f.name)
        formats.append(fmt)
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": point_step})


def cloud_to_array(msg: Any) -> np.ndarray:
    """All points of a PointCloud2 as a structured array (rows padded by row_step handled)."""
    dtype = cloud_dtype(msg.fields, int(msg.point_step), bool(msg.is_bigendian))
    width, height = int(msg.width), int(msg.height)
    row_step = int(msg.row_step)
    data = (np.frombuffer(msg.data, np.uint8) if isinstance(msg.data, (bytes, bytearray, memoryview))
            else np.asarray(msg.data, dtype=np.uint8))
    if row_step < width * dtype.itemsize or data.size < row_step * height:
        raise OffroadDataError(
            f"PointCloud2 of {width} x {height} points, point_step {msg.point_step}, row_step "
            f"{row_step} does not match its {data.size} bytes of data"
        )
    rows = data[: row_step * height].reshape(height, row_step)[:, : width * dtype.itemsize]
    return np.ascontiguousarray(rows).view(dtype).reshape(-1)
