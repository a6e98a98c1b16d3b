"""Atomic file writes: write to a temporary file beside the target, then rename over it.

A killed process therefore never leaves a half-written file, and an existing file is only
replaced once its successor is complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator

import numpy as np

from shapespace.errors import InputError

_UMASK = os.umask(0)
os.umask(_UMASK)


def check_replaceable(path: str | os.PathLike) -> Path:
    """``path`` if a file may be written there: it does not exist (a dangling link counts as
    absent), or it is a regular file (or a link to one). InputError naming it otherwise: the
    rename of an atomic write would put a regular file in place of a directory, a device
    node, a FIFO or a socket (as root, even one under /dev)."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        return p
    except OSError as e:
        raise InputError(p, f"cannot be written ({e.strerror or type(e).__name__})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(p, "is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(p, f"exists and is not a regular file (a {_kind(st.st_mode)}): refusing to replace it")
    return p


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device"), (stat.S_ISFIFO, "FIFO"),
                       (stat.S_ISSOCK, "socket")):
        if test(mode):
            return name
    return "special file"


@contextlib.contextmanager
def _replacing(path: Path, suffix: str) -> Iterator[tuple[int, str]]:
    """(fd, name) of a new temporary file beside ``path``, renamed over it when the block ends
    without an exception; removed otherwise (``path`` untouched). Refused before anything is
    written if ``path`` is not a regular file (``check_replaceable``)."""
    check_replaceable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        # mkstemp makes 0600 files; give the result the permissions open() would have
        os.chmod(tmp, 0o666 & ~_UMASK)
        yield fd, tmp
        check_replaceable(path)  # it may have appeared while the file was written
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno is not None and e.filename is None:
            e.filename = str(path)  # a full disk says which file it could not write
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success rename it to ``path``.

    ``mode`` is ``"w"`` (text) or ``"wb"`` (binary). On an exception the temporary file is
    removed and ``path`` is left untouched.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open supports modes 'w' and 'wb', not {mode!r}")
    with _replacing(Path(path), ".tmp") as (fd, _):
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path next to ``path`` (ending in ``path``'s suffix, for writers such as
    ffmpeg that pick the format from it) for another program to write; on success it is
    renamed to ``path``; on an exception it is removed and ``path`` is left untouched."""
    path = Path(path)
    with _replacing(path, f".tmp{path.suffix}") as (fd, tmp):
        os.close(fd)
        yield Path(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_open(path, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=2, sort_keys=False)
        f.write("\n")


def write_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """Write arrays to an uncompressed ``.npz`` atomically (never pickled objects)."""
    for k, a in arrays.items():
        if np.asarray(a).dtype == object:
            raise TypeError(f"write_npz: array {k!r} has dtype object; refusing to pickle")
    with atomic_open(path, "wb") as f:
        np.savez(f, **arrays)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write raw bytes atomically."""
    with atomic_open(path, "wb") as f:
        f.write(data)
