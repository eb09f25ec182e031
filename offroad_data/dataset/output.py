"""Where a dataset is written: a folder on this machine or a folder at a URI, behind one
``Output`` that every dataset writer uses.

A dataset folder holds ``info.json`` (written last: without it the folder is no dataset),
``stats.json``, the card ``README.md``, the shards in ``data/`` and, while a build runs, its
resume cache ``.build-cache/``. An ``Output`` says what may be written there and how:

- ``check(overwrite)``: refuse a folder that holds another dataset (without overwrite) or
  anything that is not a dataset's;
- ``lock()``: one writer at a time (a lock file beside a folder; none at a URI, where one
  build at a time is the user's to keep: ``remote``);
- ``cache``: the resume cache as ``buildcache.read_entry`` reads it (a ``remote.Store``), and
  ``cache_where``: the same as a string a worker in another process or on another node opens
  (``entry_folder``);
- ``cache_ready()``: the cache made for the workers; a failure inside leaves no empty folder
  behind;
- ``write(moved, write_rest)``: the dataset from the cache's shards (``moved``: cache file,
  dataset file each) and the files ``write_rest(folder)`` writes into a local folder
  (stats.json, the card, info.json last). A folder is replaced whole (``atomic.staged``: a
  failure leaves it as it was); at a URI, where nothing renames, the old info.json goes first
  and the new one last (``remote``'s docstring).

``open_output`` gives a build's ``Output`` for ``--out``; ``FolderOutput`` alone serves the
writers that write a whole dataset at once (``shards.write_dataset``, ``upgrade``,
``synth``, ``split``) through ``replacing()``.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from offroad_data.atomic import locked, staged
from offroad_data.dataset.card import CARD
from offroad_data.dataset.remote import LocalStore, RemoteStore, Store, is_uri
from offroad_data.errors import OffroadDataError
from offroad_data.files import check_output_folder, check_own_file

INFO = "info.json"
STATS = "stats.json"
DATA = "data"
CACHE = ".build-cache"
MANGLED_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+:/(?!/)")  # s3://b as a Path: s3:/b
VISIBLE_S = 60.0  # how long a finished bag's files may take to show (NFS attribute caches)

WriteRest = Callable[[Path], dict[str, Any]]


class Output(Protocol):
    """A dataset's destination (module docstring)."""

    @property
    def cache(self) -> Store: ...
    @property
    def cache_where(self) -> str: ...
    def check(self, overwrite: bool) -> None: ...
    def lock(self) -> AbstractContextManager[Any]: ...
    def cache_ready(self) -> AbstractContextManager[None]: ...
    def wait_visible(self, keys: list[str]) -> None: ...
    def write(self, moved: list[tuple[str, str]], write_rest: WriteRest) -> dict[str, Any]: ...


def open_output(out: str | Path) -> FolderOutput | UriOutput:
    """A build's output: a folder, or the store at a URI; a name that looks like a URI with
    a slash lost (``s3:/bucket``, what ``pathlib.Path("s3://bucket")`` makes) is refused."""
    if is_uri(out):
        return UriOutput(RemoteStore.open(str(out)))
    if MANGLED_URI.match(str(out)):  # (one letter, C:/..., is a path)
        raise OffroadDataError(f"--out {out}: neither a folder path nor a URI (a URI has "
                               "'://'; from Python, pass it as a str, not a pathlib.Path)")
    return FolderOutput(Path(out))


@dataclass(frozen=True)
class FolderOutput:
    """A dataset folder on this machine's file system."""

    folder: Path

    @property
    def cache(self) -> LocalStore:
        return LocalStore(self.folder / CACHE)

    @property
    def cache_where(self) -> str:
        return str(self.folder.absolute() / CACHE)  # absolute: a worker's cwd may differ

    def check(self, overwrite: bool) -> None:
        out = self.folder
        check_output_folder(out)
        if (out / INFO).exists() and not overwrite:
            raise OffroadDataError(f"{out} already holds a dataset; pass --overwrite to "
                                   "replace it")
        if out.exists() and not (out / INFO).exists() and any(
                p.name not in (DATA, CACHE) for p in out.iterdir()):
            raise OffroadDataError(f"{out} is not empty and is not a dataset; choose another "
                                   "folder")

    def lock(self) -> AbstractContextManager[Path]:
        return locked(self.folder)

    @contextmanager
    def cache_ready(self) -> Iterator[None]:
        cache = self.folder / CACHE
        made = [p for p in (self.folder, cache) if not p.exists()]
        cache.mkdir(parents=True, exist_ok=True)
        try:
            yield
        except BaseException:
            for folder in reversed(made):  # a failure leaves no empty cache, nor output
                if folder.is_dir() and not any(folder.iterdir()):
                    folder.rmdir()
            raise

    def wait_visible(self, keys: list[str]) -> None:
        """Wait (up to ``VISIBLE_S``) until every finished bag's summary shows in the cache:
        on a shared mount a file written on another node may take a while to show here."""
        cache = self.folder / CACHE
        deadline = time.monotonic() + VISIBLE_S
        while not all((cache / f"{k}.json").is_file() for k in keys) and \
                time.monotonic() < deadline:
            time.sleep(0.5)

    def replacing(self) -> AbstractContextManager[list[Path]]:
        """A new folder (``(new,)``) swapped in for this one when the block completes."""
        return staged([self.folder])

    def write(self, moved: list[tuple[str, str]], write_rest: WriteRest) -> dict[str, Any]:
        """The cache's shards linked in (copied where the file system has no hard links)."""
        with self.replacing() as (new,):
            (new / DATA).mkdir(parents=True)
            for src, dst in moved:
                _link(self.folder / CACHE / src, new / dst)
            return write_rest(new)

    def __str__(self) -> str:
        return str(self.folder)


@dataclass(frozen=True)
class UriOutput:
    """A dataset folder at a URI (``remote.RemoteStore``)."""

    store: RemoteStore

    @property
    def cache(self) -> RemoteStore:
        return self.store.child(CACHE)

    @property
    def cache_where(self) -> str:
        return self.cache.uri  # workers open the URI themselves

    def check(self, overwrite: bool) -> None:
        out = self.store
        if out.is_file(INFO):
            if not overwrite:
                raise OffroadDataError(f"{out} already holds a dataset; pass --overwrite to "
                                       "replace it")
            return
        other = [n for n in out.names() if n not in (DATA, STATS, CARD, CACHE)]
        if other:
            raise OffroadDataError(f"{out} is not empty and is not a dataset (it holds "
                                   f"{', '.join(other[:3])}); choose another URI")

    def lock(self) -> AbstractContextManager[None]:
        return nullcontext()  # no lock at a URI: one build at a time (``remote``)

    @contextmanager
    def cache_ready(self) -> Iterator[None]:
        self.cache.mkdir()
        yield

    def wait_visible(self, keys: list[str]) -> None:
        """Nothing to wait for: a store's objects show once written."""

    def write(self, moved: list[tuple[str, str]], write_rest: WriteRest) -> dict[str, Any]:
        """The cache's shards copied in (server side where the store can), then what
        ``write_rest`` wrote locally, info.json last; the cache is removed after."""
        out = self.store
        out.delete(INFO)  # first: from here until the new one, no dataset is read here
        out.delete(STATS)
        out.delete(CARD)
        out.delete_dir(DATA)
        out.child(DATA).mkdir()
        for src, dst in moved:
            out.copy(f"{CACHE}/{src}", dst)
        with tempfile.TemporaryDirectory(prefix="offroad-data-") as tmp:
            info = write_rest(Path(tmp))
            for name in (STATS, CARD, INFO):
                out.upload(Path(tmp) / name, name)
        out.delete_dir(CACHE)
        return info

    def __str__(self) -> str:
        return str(self.store)


@contextmanager
def entry_folder(cache_where: str, key: str) -> Iterator[Path]:
    """A local folder for a worker to write one bag's cache entry into
    (``buildcache.write_entry``): the cache folder itself, or, where ``cache_where`` is a URI,
    a temporary one whose entry is copied to it once written (shards first, summary last)."""
    if not is_uri(cache_where):
        yield Path(cache_where)
        return
    with tempfile.TemporaryDirectory(prefix="offroad-data-bag-") as tmp:
        yield Path(tmp)
        RemoteStore.open(cache_where).upload_entry(key, Path(tmp))


def _link(src: Path, dst: Path) -> None:
    """A hard link (the resume cache keeps its file until the swap); a copy where the file
    system has none. Never of a symbolic link (``read_entry`` refuses those already)."""
    check_own_file(src, "build cache file")
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)
