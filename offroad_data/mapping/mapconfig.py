"""The mapping chain's options (``MapConfig``: the ``[map]`` section of a build config) and the
files they may name."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from offroad_data.errors import OffroadDataError
from offroad_data.mapping.heightmap import HeightMapConfig
from offroad_data.mapping.register import RegisterConfig


@dataclass(frozen=True)
class MapConfig:
    lidar_topic: str | None = None
    gnss_topic: str | None = None
    imu_topic: str | None = None
    odom_topic: str | None = None
    # TOML file of extrinsics, overriding /tf_static; for a KITTI drive, its
    # calib_imu_to_velo.txt (default: the one in the drive's date folder)
    calib: str | None = None
    # per-laser calibration (YAML, as the ROS Velodyne driver's) for raw Velodyne packets
    lidar_calib: str | None = None
    datum: tuple[float, float, float] | None = None  # lat, lon, alt; default: first fix kept
    deskew: bool = True
    sweep_s: float = 0.1  # sweep period assumed for clouds without a time field
    # a drive that loses more than this share of its GNSS fixes, or of its clouds (empty,
    # back in time, outside the GNSS/IMU span), is an error rather than a thinner map
    max_lost_share: float = 0.25
    register: RegisterConfig = field(default_factory=RegisterConfig)
    heightmap: HeightMapConfig = field(default_factory=HeightMapConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_lost_share <= 1.0:
            raise OffroadDataError(f"max_lost_share must be in [0, 1], got {self.max_lost_share}")
        if self.sweep_s <= 0.0:
            raise OffroadDataError(f"sweep_s must be > 0, got {self.sweep_s}")
        if self.datum is not None:
            lat, lon, _ = self.datum
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                raise OffroadDataError(f"datum must be latitude in [-90, 90] and longitude in "
                                       f"[-180, 180] degrees, then altitude; got {self.datum}")


# The files a mapping config may name: key -> what the file is (for errors).
MAP_FILES = {"calib": "extrinsics file", "lidar_calib": "per-laser calibration file"}


def check_map_files(cfg: MapConfig, where: str | None = None) -> None:
    """Every file ``cfg`` names exists; the error names the key in ``where`` (a config file and
    its section) or, without it, the command-line option."""
    for key, what in MAP_FILES.items():
        path = getattr(cfg, key)
        if path is not None and not Path(path).is_file():
            at = f"{where}: {key}" if where else f"--{key.replace('_', '-')}"
            why = "is not a file" if Path(path).exists() else "does not exist"
            raise OffroadDataError(f"{at}: {what} {path} {why}")
