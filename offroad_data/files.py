"""Input paths checked before anything opens them: regular files and folders only.

Opening a FIFO blocks until something writes to it, and a device or socket is no log file, so
every input (a bag, a KITTI drive's files, a config, a dataset's files, a checkpoint) goes
through ``check_input`` first. A dataset's own files (its shards, info.json, a build's cache)
must also not be symbolic links (``check_own_file``): a dataset never depends on files outside
itself.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from offroad_data.errors import OffroadDataError

_KINDS = {stat.S_IFIFO: "a FIFO (named pipe)", stat.S_IFCHR: "a character device",
          stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket"}


def check_input(path: str | Path, what: str, *, folder: bool = False) -> Path:
    """``path`` as an input named ``what`` (``"bag"``, ``"config file"``): an existing regular
    file, or with ``folder`` a folder, symbolic links followed. OffroadDataError naming the
    path otherwise: missing, a dangling link or a loop of links, or another kind of file."""
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise OffroadDataError(f"{what} {p} is a loop of symbolic links") from None
        if os.path.islink(p):
            raise OffroadDataError(f"{what} {p} is a symbolic link to {os.readlink(p)}, which "
                                   "does not exist") from None
        if err.errno == errno.ENOENT:
            raise OffroadDataError(f"{what} {p} does not exist") from None
        raise OffroadDataError(f"{what} {p} cannot be read ({err.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        if folder:
            return p
        raise OffroadDataError(f"{what} {p} is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = _KINDS.get(stat.S_IFMT(st.st_mode), "not a regular file")
        raise OffroadDataError(f"{what} {p} is {kind}, not a file; give a file "
                               "(it is not opened)")
    return p


def check_own_file(path: str | Path, what: str) -> Path:
    """A file a dataset (or a build's cache) holds as its own: a regular file that is not a
    symbolic link; OffroadDataError naming it otherwise."""
    p = Path(path)
    if os.path.islink(p):
        raise OffroadDataError(f"{what} {p} is a symbolic link (to {os.readlink(p)}): a "
                               "dataset holds its own files, never links to others; replace "
                               "the link by a copy of the file")
    return check_input(p, what)


def check_output_folder(path: str | Path) -> Path:
    """An output folder to write into: absent (it will be made) or a folder, and its parent
    not a file; OffroadDataError naming it otherwise."""
    p = Path(path)
    if os.path.lexists(p) and not p.is_dir():
        what = "a symbolic link to nothing" if not p.exists() else "a file"
        raise OffroadDataError(f"output {p} is {what}, not a folder; choose another folder")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OffroadDataError(f"output {p}: {parent} is a file, not a folder")
            break
    return p


def is_own_file(path: str | Path) -> bool:
    """Whether ``path`` is a regular file and not a symbolic link (no error)."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False
