"""``offroad-data build --out URI``: a dataset written to a ``pyarrow.fs`` filesystem.

``--out`` may be a folder path or a URI that ``pyarrow.fs.FileSystem.from_uri`` opens:
``s3://bucket/prefix`` (S3 and S3-compatible stores), ``gs://bucket/prefix`` (Google Cloud
Storage), ``hdfs://host:port/path``, ``file:///path``; credentials as pyarrow finds them (the
environment, the cloud's configuration files). Each worker builds its bag's shards in a local
temporary folder, as every build does, then copies them into ``URI/.build-cache/`` and its
summary last (``RemoteStore.upload_entry``); the driver checks each summary as it does on
disk (the shards' sha256, rows and schema, read back from the store:
``buildcache.read_entry``), then copies the shards into ``URI/data/``, writes stats.json, and
info.json last (``output.UriOutput.write``).

An object store has no rename, so the dataset is not swapped in as a folder is:
- until info.json is written the URI is no dataset (every reader refuses it) and the resume
  cache holds the bags finished; the same command resumes;
- ``--overwrite`` of a dataset at a URI deletes its info.json only once every bag is built,
  then its shards and stats.json, then writes the new ones: a failure in those last copies
  leaves no dataset there (the cache is kept, and the same command writes it);
- there is no lock: run one build into a URI at a time.

``Store`` is the few file operations the build needs, on a local folder (``LocalStore``) or
at a URI (``RemoteStore``), so that one ``read_entry`` serves both; ``output`` builds the
dataset's destination (``FolderOutput``, ``UriOutput``) on them.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import urlsplit

import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from offroad_data.errors import OffroadDataError
from offroad_data.files import is_own_file
from offroad_data.hashing import sha256_file

SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")  # s3://, gs://, hdfs://, file://, ...
BLOCK = 1 << 20  # bytes hashed at a time


def is_uri(out: str | Path) -> bool:
    """Whether ``out`` names a URI (``scheme://...``) rather than a folder path."""
    return isinstance(out, str) and bool(SCHEME.match(out))


class Store(Protocol):
    """A folder's files by name (``a/b`` below the folder)."""

    def is_file(self, name: str) -> bool: ...
    def read_text(self, name: str) -> str: ...
    def sha256(self, name: str) -> str: ...
    def schema(self, name: str) -> pa.Schema: ...


@dataclass(frozen=True)
class LocalStore:
    """A folder on this machine's file system."""

    folder: Path

    def is_file(self, name: str) -> bool:
        """A regular file of the folder's own: a symbolic link is not taken as one (a
        dataset never depends on files outside itself)."""
        return is_own_file(self.folder / name)

    def read_text(self, name: str) -> str:
        return (self.folder / name).read_text()

    def sha256(self, name: str) -> str:
        return sha256_file(self.folder / name)

    def schema(self, name: str) -> pa.Schema:
        return pq.read_schema(self.folder / name)

    def __str__(self) -> str:
        return str(self.folder)


@dataclass(frozen=True)
class RemoteStore:
    """A folder at a URI: ``fs`` the filesystem ``pyarrow.fs`` opened for it, ``root`` the
    folder's path on it."""

    uri: str
    fs: Any
    root: str

    @classmethod
    def open(cls, uri: str) -> RemoteStore:
        """The store at ``uri``; an error naming it where pyarrow cannot open it (an unknown
        scheme, a filesystem pyarrow was built without, bad credentials)."""
        try:
            fs, root = pafs.FileSystem.from_uri(uri)
        except (pa.ArrowException, OSError, ValueError) as err:
            shown = RemoteStore(uri=uri, fs=None, root="").shown
            raise OffroadDataError(f"--out {shown}: pyarrow.fs cannot open it ({err}); give a "
                                   "folder path or a URI such as s3://bucket/prefix, "
                                   "gs://bucket/prefix, hdfs://host:port/path or "
                                   "file:///path") from err
        return cls(uri=uri, fs=fs, root=root.rstrip("/"))

    def child(self, name: str) -> RemoteStore:
        """The folder ``name`` below; its URI keeps this one's options (``?region=...``)."""
        base, mark, options = self.uri.partition("?")
        return RemoteStore(uri=f"{base.rstrip('/')}/{name}{mark}{options}", fs=self.fs,
                           root=self.path(name))

    def path(self, name: str) -> str:
        return f"{self.root}/{name}" if self.root else name

    @property
    def shown(self) -> str:
        """The URI as errors show it: without its options and any credentials in it."""
        parts = urlsplit(self.uri)
        return f"{parts.scheme}://{parts.netloc.rpartition('@')[2]}{parts.path}".rstrip("/")

    @contextmanager
    def _io(self, name: str) -> Iterator[None]:
        """An I/O error of the store (unreachable, denied, gone) as the toolkit's error,
        naming the object."""
        try:
            yield
        except OSError as err:
            raise OffroadDataError(f"{self.shown}/{name}: {err}") from err

    def _kind(self, name: str) -> Any:
        with self._io(name):
            return self.fs.get_file_info(self.path(name)).type

    def is_file(self, name: str) -> bool:
        return self._kind(name) == pafs.FileType.File

    def exists(self, name: str) -> bool:
        return self._kind(name) != pafs.FileType.NotFound

    def names(self) -> list[str]:
        """The names directly in the folder (none where it does not exist)."""
        with self._io(""):
            found = self.fs.get_file_info(pafs.FileSelector(self.root, allow_not_found=True))
        return sorted(Path(f.path).name for f in found)

    def read_text(self, name: str) -> str:
        with self._io(name), self.fs.open_input_stream(self.path(name)) as fh:
            return fh.read().decode()

    def sha256(self, name: str) -> str:
        h = hashlib.sha256()
        with self._io(name), self.fs.open_input_stream(self.path(name)) as fh:
            for block in iter(lambda: fh.read(BLOCK), b""):
                h.update(block)
        return h.hexdigest()

    def schema(self, name: str) -> pa.Schema:
        with self._io(name):  # a file that is no Parquet raises ArrowInvalid, not this
            return pq.read_schema(self.path(name), filesystem=self.fs)

    def mkdir(self) -> None:
        with self._io(""):
            self.fs.create_dir(self.root, recursive=True)

    def upload(self, local: Path, name: str) -> None:
        """Copy a local file to ``name`` (a store's object is whole or absent: a failed copy
        leaves no partial file to be read as complete; the entry's sha256 checks it too)."""
        with self._io(name):
            pafs.copy_files(str(local), self.path(name),
                            source_filesystem=pafs.LocalFileSystem(),
                            destination_filesystem=self.fs)

    def upload_entry(self, key: str, local: Path) -> None:
        """A bag's cache entry (``buildcache.write_entry``) from a local folder: its shards,
        then (last) its summary, which marks it complete."""
        doc = json.loads((local / f"{key}.json").read_text())
        for p in doc["parts"]:
            self.upload(local / p["file"], p["file"])
        self.upload(local / f"{key}.json", f"{key}.json")

    def copy(self, name: str, to_name: str) -> None:
        """Copy ``name`` to ``to_name`` in the store (server side where it can)."""
        with self._io(name):
            self.fs.copy_file(self.path(name), self.path(to_name))

    def delete(self, name: str) -> None:
        if self.is_file(name):
            with self._io(name):
                self.fs.delete_file(self.path(name))

    def delete_dir(self, name: str) -> None:
        if self.exists(name):
            with self._io(name):
                self.fs.delete_dir(self.path(name))

    def __str__(self) -> str:
        return self.shown
