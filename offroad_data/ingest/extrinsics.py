"""Sensor extrinsics: the pose of a sensor frame in base_link, from /tf_static or a file.

A calibration file (``--calib FILE``, TOML) overrides /tf_static frame by frame:

    [velodyne]
    parent = "base_link"
    xyz = [1.2, 0.0, 1.8]
    rpy_deg = [0.0, 0.0, 0.0]     # or quat_xyzw = [0, 0, 0, 1]
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from offroad_data.errors import OffroadDataError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

@dataclass(frozen=True)
class Extrinsic:
    """Pose of a sensor frame in base_link: x_base = R x_sensor + t."""

    t: np.ndarray  # (3,)
    r: Rotation

    @classmethod
    def identity(cls) -> Extrinsic:
        return cls(np.zeros(3), Rotation.identity())

    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.r.as_matrix()
        m[:3, 3] = self.t
        return m


BASE = "base_link"
Edges = dict[str, tuple[str, np.ndarray, np.ndarray]]


def _read_calib(path: str) -> tuple[tuple[str, str, tuple, tuple], ...]:
    """The extrinsics file, read again whenever it changed (its size or mtime)."""
    try:
        st = Path(path).stat()
    except FileNotFoundError as err:
        raise OffroadDataError(f"calibration file {path} does not exist") from err
    return _read_calib_version(path, st.st_mtime_ns, st.st_size)


@cache
def _read_calib_version(path: str, mtime_ns: int, size: int  # noqa: ARG001 - cache key
                        ) -> tuple[tuple[str, str, tuple, tuple], ...]:
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError as err:
        raise OffroadDataError(f"calibration file {path} does not exist") from err
    except tomllib.TOMLDecodeError as err:
        raise OffroadDataError(f"calibration file {path} is not valid TOML: {err}") from err
    out = []
    for child, entry in data.items():
        if not isinstance(entry, dict) or "xyz" not in entry:
            raise OffroadDataError(f"{path} [{child}]: needs xyz and rpy_deg or quat_xyzw")
        xyz = np.asarray(entry["xyz"], dtype=float)
        if "quat_xyzw" in entry:
            quat = np.asarray(entry["quat_xyzw"], dtype=float)
        else:
            rpy = entry.get("rpy_deg", [0.0, 0.0, 0.0])
            quat = Rotation.from_euler("xyz", rpy, degrees=True).as_quat()
        if xyz.shape != (3,) or quat.shape != (4,):
            raise OffroadDataError(f"{path} [{child}]: xyz needs 3 numbers, a quaternion 4")
        out.append((child, entry.get("parent", BASE), tuple(xyz), tuple(quat)))
    return tuple(out)


def resolve_extrinsic(frame: str | None, tf: Edges, calib: str | None, topic: str) -> Extrinsic:
    """Pose of ``frame`` in base_link, following parents up to base_link."""
    if not frame or frame == BASE:
        return Extrinsic.identity()
    edges = dict(tf)
    if calib:
        for child, parent, xyz, quat in _read_calib(calib):
            edges[child] = (parent, np.array(xyz), np.array(quat))
    t, r = np.zeros(3), Rotation.identity()
    node, seen = frame, set()
    while node != BASE:
        if node not in edges or node in seen:
            known = ", ".join(sorted(edges)) or "none"
            raise OffroadDataError(
                f"{topic}: no transform from frame {frame!r} to {BASE} (/tf_static frames: "
                f"{known}); give one with --calib FILE"
            )
        seen.add(node)
        parent, xyz, quat = edges[node]
        rot = Rotation.from_quat(quat)
        t, r = rot.apply(t) + xyz, rot * r  # child pose composed into the parent
        node = parent
    return Extrinsic(t, r)
