"""``offroad-data build --executor ray``: each bag (or KITTI drive) one Ray task.

A task runs ``build.build_bag`` (mapping, windows, demonstrations, labels; the build gives
it to ``build_on_ray``, which imports nothing of the build) and writes the bag's shards into
the output folder's resume cache (``buildcache``), so the output folder, the bags and the files
the config names must be seen at the same path by every worker: local disk for a local Ray,
a shared mount (NFS, ...) for a cluster; paths are made absolute before they are sent. The
output may instead be a URI (``s3://...``: ``remote``, ``output``), which each worker opens
itself. The
driver waits for the tasks, then writes the dataset as every executor does. A worker that
dies (killed, out of memory, its node lost) is retried up to ``RETRIES`` times by Ray; an
error of the toolkit (a bad bag) is not retried and reaches the user naming the bag, the
other tasks cancelled. Ray is an optional extra: ``pip install -e ".[ray]"``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

from offroad_data.choices import EXECUTORS
from offroad_data.dataset.buildconfig import BuildConfig
from offroad_data.dataset.output import Output
from offroad_data.errors import OffroadDataError
from offroad_data.ingest.kitti import KittiDrive
from offroad_data.mapping.mapconfig import MAP_FILES

INSTALL = 'pip install -e ".[ray]"'
RETRIES = 3  # attempts after the first of a task whose worker died
OBJECT_STORE = 256 * 2**20  # bytes: a local Ray's object store (tasks return no data)


def import_ray() -> Any:
    """The ray module; an error saying how to install it where it is missing."""
    try:
        import ray
    except ImportError as err:
        raise OffroadDataError(f"--executor ray needs Ray, which is not installed: run "
                               f"{INSTALL} in the toolkit's folder (on every machine of a "
                               "cluster)") from err
    return ray


def check_executor(executor: str, address: str | None, jobs: int | None) -> None:
    """Refuse options that do not go together, before anything is read."""
    if executor not in EXECUTORS:
        raise OffroadDataError(f"executor must be one of {', '.join(EXECUTORS)}, got "
                               f"{executor!r}")
    if address is not None and executor != "ray":
        raise OffroadDataError("--ray-address needs --executor ray")
    if address is not None and jobs is not None:
        raise OffroadDataError("--jobs sets the CPUs of a local Ray; with --ray-address the "
                               "cluster's CPUs run the bags: leave --jobs out")
    if executor == "ray":
        import_ray()


@contextmanager
def connected(address: str | None, cpus: int | None) -> Iterator[Any]:
    """A Ray session: the caller's where Ray is already initialised (kept open), else the
    cluster at ``address`` or a new local Ray of ``cpus`` CPUs (default: all), shut down
    after."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    quiet = {"include_dashboard": False, "log_to_driver": False,
             "logging_level": logging.WARNING}
    try:
        if address is None:
            ray.init(num_cpus=cpus or os.cpu_count() or 1, object_store_memory=OBJECT_STORE,
                     **quiet)
        else:
            ray.init(address=address, **quiet)
    except (ConnectionError, RuntimeError, ValueError) as err:
        where = f"the Ray cluster at {address}" if address else "a local Ray"
        raise OffroadDataError(f"could not start or join {where}: {err} (on the head node: "
                               "ray start --head; then --ray-address auto there, or "
                               "HEAD_IP:6379 elsewhere)") from err
    try:
        yield ray
    finally:
        ray.shutdown()


def build_on_ray(todo: Sequence[tuple[Path | KittiDrive, str, str]], cfg: BuildConfig,
                 labels: list[str], out: Output, *, build_one: Callable[..., Any],
                 name_of: Callable[[Path | KittiDrive], str], address: str | None,
                 cpus: int | None, progress: bool) -> None:
    """Build the bags of ``todo`` ((bag, sha256, cache key) each) as Ray tasks, one CPU each,
    each task ``build_one`` (``build.build_bag``) of one bag; returns when every bag's entry
    is in the cache of ``out`` (a folder, or a URI: ``output``), raises the first failure naming its bag
    (``name_of`` it)."""
    if not todo:
        return
    with connected(address, cpus) as ray:
        task = ray.remote(num_cpus=1, max_retries=RETRIES, retry_exceptions=False)(build_one)
        work_cfg = portable_config(cfg)
        refs = {task.remote(portable(bag), digest, work_cfg, labels, out.cache_where, False, key):
                (name_of(bag), key) for bag, digest, key in todo}
        pending = list(refs)
        from tqdm import tqdm

        try:
            with tqdm(total=len(refs), desc="bags", unit="bag", disable=not progress) as bar:
                while pending:
                    done, pending = ray.wait(pending, num_returns=1)
                    for ref in done:
                        try:
                            ray.get(ref)
                        except ray.exceptions.RayError as err:
                            raise _toolkit_error(ray, err, refs[ref][0]) from err
                        bar.update()
        except BaseException:
            for ref in pending:  # a failed bag (or Ctrl-C) stops the others
                ray.cancel(ref, force=True)
            raise
    out.wait_visible([key for _, key in refs.values()])  # a shared mount may show them late


def portable(bag: Path | KittiDrive) -> Path | KittiDrive:
    """The bag (or drive) with absolute paths, as a worker elsewhere needs them."""
    if not isinstance(bag, KittiDrive):
        return Path(bag).absolute()
    return replace(bag, folder=bag.folder.absolute(),
                   scan_files=tuple(p.absolute() for p in bag.scan_files),
                   oxts_files=tuple(p.absolute() for p in bag.oxts_files),
                   calib=None if bag.calib is None else bag.calib.absolute())


def portable_config(cfg: BuildConfig) -> BuildConfig:
    """The build config with the files it names (``MAP_FILES``) as absolute paths: the
    same files, so the same cache key and scenes (the key is computed from the original)."""
    files = {k: str(Path(getattr(cfg.map, k)).absolute()) for k in MAP_FILES
             if getattr(cfg.map, k) is not None}
    return replace(cfg, map=replace(cfg.map, **files))


def _toolkit_error(ray: Any, err: Exception, name: str) -> BaseException:
    """What the user sees of a failed task: the toolkit's error (or the task's own exception)
    naming the bag, or that its worker died on every attempt."""
    if isinstance(err, ray.exceptions.RayTaskError):
        cause = getattr(err, "cause", None)
        if isinstance(cause, OffroadDataError):
            return cause if name in str(cause) else OffroadDataError(f"{name}: {cause}")
        return cause if isinstance(cause, Exception) else err
    return OffroadDataError(f"{name}: the Ray worker building it was lost on each of "
                            f"{RETRIES + 1} attempts ({type(err).__name__}: {err}); the bags "
                            "finished are kept: run the same command again to resume")
