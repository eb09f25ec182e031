"""The options of ``offroad-data build``: the ``[build]`` section of a TOML file
(``BuildConfig``) and the command line's overrides of it (``load_build_config``)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from offroad_data.config import load_section
from offroad_data.dataset.scenes import SceneConfig
from offroad_data.errors import OffroadDataError
from offroad_data.mapping.mapconfig import MAP_FILES, MapConfig, check_map_files
from offroad_data.mapping.negobs import DetectorConfig
from offroad_data.mapping.road import RoadDetectorConfig


@dataclass(frozen=True)
class BuildConfig:
    """The ``[build]`` section: ``[build.map]`` (with ``[build.map.register]`` and
    ``[build.map.heightmap]``), ``[build.scenes]`` (with ``[build.scenes.windows]``) and
    ``[build.detector]`` (the negative-obstacle detector of the ``negative_obstacle`` label)
    and ``[build.road]`` (the road detector of the ``road`` label, which also decides which
    negative obstacles are on the road)."""

    map: MapConfig = field(default_factory=MapConfig)
    scenes: SceneConfig = field(default_factory=SceneConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    road: RoadDetectorConfig = field(default_factory=RoadDetectorConfig)
    shard_size: int = 64  # scenes per Parquet shard

    def __post_init__(self) -> None:
        if self.shard_size < 1:
            raise OffroadDataError(f"shard_size must be at least 1, got {self.shard_size}")


def load_build_config(path: str | Path | None, *, map_mode: str | None = None,
                      spacing: float | None = None, register: bool | None = None,
                      map_options: dict[str, Any] | None = None) -> BuildConfig:
    """Defaults, then the ``[build]`` section of a TOML file, then the command line's
    ``--map``, ``--spacing``, ``--no-register`` and ``map_options`` (fields of ``MapConfig``:
    ``--lidar-topic``, ``--calib``, ``--datum``, ``--no-deskew`` ...); None: not given.

    A relative file name in the TOML file (``calib``, ``lidar_calib``) is relative to the
    file's folder; on the command line, to the working folder. A file named in the TOML file
    and not overridden must exist (the error names the file, section and key)."""
    cfg = load_section(path, "build", BuildConfig)
    given = {k: v for k, v in (map_options or {}).items() if v is not None}
    map_cfg = cfg.map
    if path is not None:
        files = {key: str(Path(path).parent / getattr(map_cfg, key)) for key in MAP_FILES
                 if getattr(map_cfg, key) is not None and key not in given}
        map_cfg = replace(map_cfg, **files)
        check_map_files(replace(map_cfg, **dict.fromkeys(given.keys() & MAP_FILES.keys())),
                        where=f"{path} [build.map]")
    scenes = cfg.scenes
    if map_mode is not None:
        scenes = replace(scenes, map_mode=map_mode)
    if spacing is not None:
        scenes = replace(scenes, windows=replace(scenes.windows, spacing=spacing))
    map_cfg = replace(map_cfg, **given)
    if register is not None:
        map_cfg = replace(map_cfg, register=replace(map_cfg.register, enabled=register))
    return replace(cfg, map=map_cfg, scenes=scenes)
