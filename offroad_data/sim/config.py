"""Configuration of a simulated drive: one frozen section per part, defaults in code.

A config file is TOML with the section names below (``[road]``, ``[lidar]``, ...), read by the
toolkit's one config loader (``offroad_data.config``): any key left out keeps its default, an
unknown key or a value of the wrong type is an error naming the file, section and key. The
effective config is written next to every output (``<bag>.truth/config.json``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offroad_data.config import from_dict, read_toml, to_dict
from offroad_data.errors import OffroadDataError
from offroad_data.ingest.velodyne import read_calibration

SCENARIOS = ("flat-road", "negative-obstacles", "mixed")
ROAD_SHAPES = ("gentle", "winding")
FORMATS = ("ros1", "ros2")
COMPRESSIONS = {"ros1": ("none", "lz4", "bz2"), "ros2": ("none", "zstd")}  # by format
STORAGES = ("sqlite3", "mcap")  # ROS2 storage plugins
LIDAR_FORMATS = ("pointcloud2", "packets")


@dataclass(frozen=True)
class TerrainConfig:
    """Rolling ground with small-scale roughness; heights in metres, wavelengths in metres."""

    rolling_amplitude: float = 1.5
    rolling_wavelength: float = 70.0
    roughness: float = 0.03  # off-road roughness amplitude
    roughness_wavelength: float = 0.8
    road_roughness: float = 0.006
    offroad_rise: float = 0.06  # vegetation and soft soil beside the road sit a little higher


@dataclass(frozen=True)
class RoadConfig:
    """A dirt road with a crown: gentle curves, or a winding trail (``shape``)."""

    width_min: float = 3.0
    width_max: float = 5.0
    crown: float = 0.06  # centre above the edges, metres
    min_curve_radius: float = 30.0
    shoulder: float = 1.0  # drivable strip beside each edge, metres
    # "gentle": curves of min_curve_radius or more (sinusoids of the heading); "winding": a
    # trail of bends of a radius drawn in [bend_radius_min, bend_radius_max] turning by
    # bend_angle_min_deg..bend_angle_max_deg, entered and left along bend_transition metres
    # of linearly changing curvature (a clothoid, as a car steers), straights of
    # straight_min..straight_max metres between them, the next bend turning the other way
    # (an S-bend) with probability s_bend_share, the heading kept within
    # max_heading_swing_deg of the first one (the trail never doubles back on itself)
    shape: str = "gentle"
    bend_radius_min: float = 8.0
    bend_radius_max: float = 20.0
    bend_angle_min_deg: float = 40.0
    bend_angle_max_deg: float = 120.0
    bend_transition: float = 3.0
    straight_min: float = 2.0
    straight_max: float = 12.0
    s_bend_share: float = 0.7
    max_heading_swing_deg: float = 70.0


@dataclass(frozen=True)
class ObstaclesConfig:
    """Positive obstacles beside and off the road, densities per square metre."""

    tree_density: float = 0.004
    bush_density: float = 0.010
    rock_density: float = 0.006
    clearance: float = 2.5  # free strip between the road edge and any obstacle footprint


@dataclass(frozen=True)
class PitsConfig:
    """Negative obstacles on the road: pits, potholes and ditch pieces."""

    size_min: float = 0.5  # across, metres
    size_max: float = 2.0
    depth_min: float = 0.2
    depth_max: float = 1.0
    spacing_min: float = 12.0  # along the road between consecutive pits
    spacing_max: float = 22.0
    stretch_length: float = 40.0  # length of each stretch in the 'mixed' scenario
    # share of the negative obstacles drawn as ditches across the whole passable road (no
    # way round: the driver slows down and crosses them)
    blocking_share: float = 0.0
    # share of the others drawn as ditches across the road that leave one gap at a road
    # edge, just wide enough for the vehicle with driver.avoid_margin: a way round, but only
    # by a swerve to the edge (the detour that makes crossing the efficient choice)
    narrowing_share: float = 0.0


@dataclass(frozen=True)
class VehicleConfig:
    """Car-like kinematic model; base_link is on the ground below the rear axle."""

    wheelbase: float = 2.8
    track: float = 1.6
    width: float = 1.9
    max_steer_deg: float = 32.0
    max_steer_rate_deg: float = 40.0
    speed_min: float = 2.0
    speed_max: float = 5.0
    speed_near_pits: float = 2.5
    max_accel: float = 1.0
    # the speed at most sqrt(max_lateral_accel / road curvature): the driver slows for bends
    # (on the default 30 m curves the cap lies above speed_max and changes nothing)
    max_lateral_accel: float = 2.0


@dataclass(frozen=True)
class DriverConfig:
    """The expert: the line it drives minimises a hidden true cost (``sim.cost``) plus a
    personal preference for one side of the road, bounded and consistent over a drive."""

    centre_weight: float = 1.0  # true cost on the road: 1 + centre_weight * (d / half width)^2
    shoulder_cost: float = 4.0  # per cell of the drivable shoulder beside the road
    offroad_cost: float = 10.0  # per cell of rough ground beyond the shoulder
    pit_cost: float = 100.0  # added within a pit grown by half the vehicle width + avoid_margin
    obstacle_cost: float = 200.0  # per cell of a positive obstacle's footprint
    avoid_margin: float = 0.4  # clearance between the vehicle's side and a pit rim
    max_lateral_slope: float = 0.6  # metres sideways per metre along, at most
    smoothness: float = 4.0  # cost of a lateral slope of 1 m/m, per metre along
    preference_bias: float = 0.3  # the drive's own preferred offset is drawn in +- this, m
    preference_noise: float = 0.1  # and varies slowly by at most this much along it, m
    preference_wavelength: float = 40.0  # metres
    # 0: the line chooses an offset every 0.5 m, its slope bounded (max_lateral_slope);
    # > 0: it chooses one every line_knot_spacing metres, straight between them, with its
    # slope bounded and its curvature too, at most line_curvature_share of the vehicle's
    # tightest turn (tan(max_steer) / wheelbase): a line the vehicle can follow at the
    # trail's bends and swerves (the 'winding' world's experiments set it)
    line_knot_spacing: float = 0.0
    line_curvature_share: float = 0.8
    # pure pursuit aims at the line this far ahead: max(lookahead_min, lookahead_time * speed)
    lookahead_min: float = 4.0  # metres
    lookahead_time: float = 1.6  # seconds


@dataclass(frozen=True)
class LidarConfig:
    """Velodyne HDL-64E: the real per-laser calibration, 10 Hz rotation."""

    rotation_hz: float = 10.0
    azimuth_step_deg: float = 0.1728
    max_range: float = 120.0
    min_range: float = 1.0
    range_noise: float = 0.02
    distance_resolution: float = 0.002
    intensity_noise: float = 4.0
    mount_xyz: tuple[float, float, float] = (1.2, 0.0, 1.8)
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_id: str = "velodyne"
    topic: str = "/velodyne_points"
    # "pointcloud2": sensor_msgs/PointCloud2 sweeps on `topic`, as the ROS driver publishes
    # them; "packets": the same sweeps as raw HDL-64E packets (velodyne_msgs/VelodyneScan)
    # on `packets_topic`, as a driver records them
    format: str = "pointcloud2"
    packets_topic: str = "/velodyne_packets"


@dataclass(frozen=True)
class GnssConfig:
    """GNSS receiver: white noise plus a slowly drifting (Gauss-Markov) bias."""

    rate_hz: float = 10.0
    datum_lat: float = 39.9925
    datum_lon: float = 116.3055
    datum_alt: float = 50.0
    white_noise: float = 0.05
    bias: float = 0.5  # standard deviation of the horizontal bias, metres
    vertical_bias: float = 0.8
    bias_time_constant: float = 120.0
    mount_xyz: tuple[float, float, float] = (0.6, 0.0, 1.6)
    frame_id: str = "gnss_link"
    topic: str = "/gnss/fix"


@dataclass(frozen=True)
class ImuConfig:
    """IMU with an attitude filter: orientation (REP-145, relative to ENU), rates, accelerations."""

    rate_hz: float = 100.0
    gyro_noise: float = 0.002  # rad/s
    gyro_bias: float = 0.0005
    accel_noise: float = 0.05  # m/s^2
    accel_bias: float = 0.02
    tilt_noise_deg: float = 0.05
    yaw_noise_deg: float = 0.15
    mount_xyz: tuple[float, float, float] = (0.6, 0.0, 1.0)
    frame_id: str = "imu_link"
    topic: str = "/imu/data"


@dataclass(frozen=True)
class TruthConfig:
    """Ground-truth grids written beside the bag."""

    resolution: float = 0.1
    margin: float = 20.0  # around the driven path, metres


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines a simulated drive; the same config gives the same bag."""

    seed: int = 0
    scenario: str = "mixed"
    duration: float = 30.0  # seconds
    scan_rate: float = 10.0  # published sweeps per second (each sweep lasts 1/rotation_hz)
    format: str = "ros1"
    compression: str = "lz4"  # ros1: none|lz4|bz2; ros2: none|zstd
    storage: str = "sqlite3"  # ros2 only: sqlite3|mcap
    start_time_ns: int = 1_600_000_000_000_000_000
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    road: RoadConfig = field(default_factory=RoadConfig)
    obstacles: ObstaclesConfig = field(default_factory=ObstaclesConfig)
    pits: PitsConfig = field(default_factory=PitsConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    truth: TruthConfig = field(default_factory=TruthConfig)

    def __post_init__(self) -> None:
        _check(self)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form of the config."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str = "config") -> SimConfig:
        """Build from a nested mapping; unknown keys and wrong types raise OffroadDataError."""
        return from_dict(cls, data, where=where)

    def replace(self, **changes: Any) -> SimConfig:
        """A copy with top-level fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def load_config(path: str | Path | None) -> SimConfig:
    """Read a simulator TOML file (its sections at the top), or the defaults for None."""
    if path is None:
        return SimConfig()
    return SimConfig.from_dict(read_toml(path), where=str(path))


def with_options(config: SimConfig, **options: Any) -> SimConfig:
    """The config with command-line options (None: not given) on top (``lidar_format`` sets
    ``lidar.format``); a ROS2 bag asked for without a compression gets zstd where the
    config's is a ROS1 one."""
    changes = {k: v for k, v in options.items() if v is not None}
    lidar_format = changes.pop("lidar_format", None)
    if lidar_format is not None:
        changes["lidar"] = dataclasses.replace(config.lidar, format=lidar_format)
    if (changes.get("format") == "ros2" and "compression" not in changes
            and config.compression in ("lz4", "bz2")):
        changes["compression"] = "zstd"
    return config.replace(**changes)


def _positive(where: str, **values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise OffroadDataError(f"{where}.{name} must be > 0, got {value!r}")


def _check(c: SimConfig) -> None:
    if c.scenario not in SCENARIOS:
        raise OffroadDataError(f"scenario must be one of {', '.join(SCENARIOS)}, got {c.scenario!r}")
    if c.format not in FORMATS:
        raise OffroadDataError(f"format must be one of {', '.join(FORMATS)}, got {c.format!r}")
    allowed = COMPRESSIONS[c.format]
    if c.compression not in allowed:
        raise OffroadDataError(
            f"compression {c.compression!r} does not fit format {c.format}: use {', '.join(allowed)}"
        )
    if c.storage not in STORAGES:
        raise OffroadDataError(f"storage must be one of {', '.join(STORAGES)}, got {c.storage!r}")
    if not 0 < c.duration <= 3600:
        raise OffroadDataError(f"duration must be in (0, 3600] seconds, got {c.duration!r}")
    if not 0 < c.scan_rate <= c.lidar.rotation_hz:
        raise OffroadDataError(
            f"scan rate must be in (0, {c.lidar.rotation_hz:g}] Hz (one sweep per rotation at most),"
            f" got {c.scan_rate!r}"
        )
    if c.seed < 0:
        raise OffroadDataError(f"seed must be >= 0, got {c.seed}")
    _positive("road", width_min=c.road.width_min, min_curve_radius=c.road.min_curve_radius)
    if c.road.width_max < c.road.width_min:
        raise OffroadDataError("road.width_max must be >= road.width_min")
    r = c.road
    if r.shape not in ROAD_SHAPES:
        raise OffroadDataError(f"road.shape must be one of {', '.join(ROAD_SHAPES)}, got "
                               f"{r.shape!r}")
    _positive("road", bend_radius_min=r.bend_radius_min, bend_angle_min_deg=r.bend_angle_min_deg,
              max_heading_swing_deg=r.max_heading_swing_deg)
    for lo, hi in (("bend_radius_min", "bend_radius_max"),
                   ("bend_angle_min_deg", "bend_angle_max_deg"), ("straight_min", "straight_max")):
        if getattr(r, hi) < getattr(r, lo):
            raise OffroadDataError(f"road.{hi} must be >= road.{lo}")
    if r.bend_transition < 0 or r.straight_min < 0 or not 0 <= r.s_bend_share <= 1:
        raise OffroadDataError("road: bend_transition and straight_min must be >= 0 and "
                               "s_bend_share in [0, 1]")
    if r.bend_angle_max_deg >= r.max_heading_swing_deg * 2:
        raise OffroadDataError("road.bend_angle_max_deg must be below twice "
                               "road.max_heading_swing_deg (a bend must fit the swing)")
    _positive("pits", size_min=c.pits.size_min, depth_min=c.pits.depth_min,
              spacing_min=c.pits.spacing_min, stretch_length=c.pits.stretch_length)
    if c.pits.size_max < c.pits.size_min or c.pits.depth_max < c.pits.depth_min:
        raise OffroadDataError("pits: the max of size and depth must be >= their min")
    if c.pits.spacing_max < c.pits.spacing_min:
        raise OffroadDataError("pits.spacing_max must be >= pits.spacing_min")
    for key in ("blocking_share", "narrowing_share"):
        if not 0 <= getattr(c.pits, key) <= 1:
            raise OffroadDataError(f"pits.{key} must be in [0, 1], got "
                                   f"{getattr(c.pits, key)}")
    v = c.vehicle
    _positive("vehicle", wheelbase=v.wheelbase, track=v.track, width=v.width,
              max_steer_deg=v.max_steer_deg, speed_min=v.speed_min, max_accel=v.max_accel)
    if v.speed_max < v.speed_min:
        raise OffroadDataError("vehicle.speed_max must be >= vehicle.speed_min")
    d = c.driver
    _positive("driver", centre_weight=d.centre_weight, shoulder_cost=d.shoulder_cost,
              offroad_cost=d.offroad_cost, pit_cost=d.pit_cost, obstacle_cost=d.obstacle_cost,
              max_lateral_slope=d.max_lateral_slope, preference_wavelength=d.preference_wavelength)
    _positive("driver", lookahead_min=d.lookahead_min,
              line_curvature_share=d.line_curvature_share)
    if d.line_knot_spacing < 0 or (d.line_knot_spacing > 0 and d.line_knot_spacing % 0.5):
        raise OffroadDataError("driver.line_knot_spacing must be 0 or a positive multiple of "
                               f"0.5 m, got {d.line_knot_spacing}")
    _positive("vehicle", max_lateral_accel=v.max_lateral_accel)
    for name in ("avoid_margin", "smoothness", "preference_bias", "preference_noise",
                 "lookahead_time"):
        if getattr(d, name) < 0:
            raise OffroadDataError(f"driver.{name} must be >= 0, got {getattr(d, name)}")
    _positive("lidar", rotation_hz=c.lidar.rotation_hz, azimuth_step_deg=c.lidar.azimuth_step_deg,
              max_range=c.lidar.max_range)
    if c.lidar.format not in LIDAR_FORMATS:
        raise OffroadDataError(f"lidar.format must be one of {', '.join(LIDAR_FORMATS)}, got "
                               f"{c.lidar.format!r}")
    resolution = read_calibration(None).distance_resolution
    if c.lidar.distance_resolution != resolution:
        raise OffroadDataError(f"lidar.distance_resolution must be the calibration's "
                               f"{resolution} m (a packet's distance unit), got "
                               f"{c.lidar.distance_resolution}")
    _positive("gnss", rate_hz=c.gnss.rate_hz, bias_time_constant=c.gnss.bias_time_constant)
    _positive("imu", rate_hz=c.imu.rate_hz)
    _positive("truth", resolution=c.truth.resolution)
    for name, value in (("gnss", c.gnss.white_noise), ("gnss bias", c.gnss.bias),
                        ("lidar range_noise", c.lidar.range_noise)):
        if value < 0:
            raise OffroadDataError(f"{name} must be >= 0, got {value}")
