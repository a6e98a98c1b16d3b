"""Atomic file writes: write to a temporary file beside the target, then rename over it.

A killed process therefore never leaves a half-written file, and an existing file is only
replaced once its successor is complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator

import numpy as np

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def _replacing(path: Path, suffix: str) -> Iterator[tuple[int, str]]:
    """(fd, name) of a new temporary file beside ``path``, renamed over it when the block ends
    without an exception; removed otherwise (``path`` untouched)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        # mkstemp makes 0600 files; give the result the permissions open() would have
        os.chmod(tmp, 0o666 & ~_UMASK)
        yield fd, tmp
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
