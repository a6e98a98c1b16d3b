"""Resumable stage directories: a JSON manifest that pins what a directory was made from, npz
results without pickle, and chunked loops whose finished chunks survive a kill.

Used by the stage runner (``stages``) and the collection cache (``landmarks.selection``).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from shapespace.errors import InputError
from shapespace.store.atomic import check_replaceable, write_npz
from shapespace.store.executors import LocalExecutor


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` (no pickle); InputError naming the file if it is damaged."""
    try:
        with np.load(path, allow_pickle=False) as d:
            return {k: d[k] for k in d.files}
    except Exception as e:  # damaged or foreign file: say which, suggest the fix
        raise InputError(path, f"unreadable stage file ({type(e).__name__}); delete it to recompute") from None


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 22) -> str:
    """The sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def _os_reason(e: OSError) -> str:
    return e.strerror or errno.errorcode.get(e.errno or 0, type(e).__name__)


def prepare_output_dir(path: str | os.PathLike) -> Path:
    """Create the output folder ``path`` (and its parents) and check that files can be written in
    it, before any long work starts; InputError naming it if not."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists() and not q.is_dir():
            raise InputError(p, "exists and is not a directory" if q == p else f"{q} is a file, not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", suffix=".tmp", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(p, f"cannot write here ({_os_reason(e)})") from None
    return p


def prepare_output_file(path: str | os.PathLike) -> Path:
    """Check that the file ``path`` can be written (its folder is made and writable, and it is
    not a directory); InputError naming it if not."""
    p = check_replaceable(path)  # a directory, a device node, a FIFO or a socket is refused
    prepare_output_dir(p.parent if str(p.parent) else ".")
    return p


#: the deepest nesting a JSON file of ours may have (a manifest nests 5 deep): much deeper,
#: Python's json parser raises RecursionError, and so would the code that walks the document
MAX_JSON_DEPTH = 64


class NestingError(ValueError):
    """JSON nested deeper than ``MAX_JSON_DEPTH``."""


def loads_json(text: str | bytes) -> object:
    """JSON text parsed; ValueError if it is not JSON, NestingError if it nests too deeply."""
    try:
        doc = json.loads(text)
    except RecursionError:
        raise NestingError(f"nested deeper than {MAX_JSON_DEPTH} levels") from None
    stack = [(doc, 1)]
    while stack:  # iteratively: a recursive walk would hit the limit it checks for
        v, depth = stack.pop()
        if isinstance(v, (dict, list)):
            if depth > MAX_JSON_DEPTH:
                raise NestingError(f"nested deeper than {MAX_JSON_DEPTH} levels")
            stack.extend((c, depth + 1) for c in (v.values() if isinstance(v, dict) else v))
    return doc


def _why(e: Exception) -> str:
    return str(e) if isinstance(e, NestingError) else type(e).__name__


#: the largest JSON file of ours read whole (a config, a walk file: a few KB; the manifest of a
#: space of 1000 landmarks: about 1 MB); past it, a file is refused before it is read
MAX_JSON_BYTES = 64 << 20


def read_text_file(path: str | os.PathLike, max_bytes: int = MAX_JSON_BYTES, what: str = "file") -> str:
    """The UTF-8 text of the regular file ``path``, read only if it is one and at most
    ``max_bytes`` long: a device (``/dev/zero``), a FIFO or an endless file would otherwise be
    read until memory runs out. InputError naming the file otherwise."""
    p = Path(path)
    try:
        # opened without blocking (a FIFO's open waits for a writer), then the open file is
        # checked: what is checked is what is read
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with open(fd, "rb") as f:
            st = os.fstat(f.fileno())
            if stat.S_ISDIR(st.st_mode):
                raise InputError(p, f"is a directory, not a {what}")
            if not stat.S_ISREG(st.st_mode):
                raise InputError(p, f"is not a regular file: cannot read it as a {what}")
            if st.st_size > max_bytes:
                raise InputError(p, f"is {st.st_size / 2**20:.1f} MB, larger than any {what} "
                                    f"({max_bytes / 2**20:.0f} MB at most)")
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise InputError(p, f"unreadable {what} ({_os_reason(e)})") from None
    if len(data) > max_bytes:  # it grew while it was read
        raise InputError(p, f"larger than any {what} ({max_bytes / 2**20:.0f} MB at most)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(p, f"unreadable {what} (not UTF-8 text)") from None


def read_json(path: str | Path, what: str = "JSON file") -> object:
    """A JSON file's content (a regular file of at most ``MAX_JSON_BYTES``); InputError naming
    the file if it is unreadable, too large or not JSON."""
    text = read_text_file(path, MAX_JSON_BYTES, what)
    try:
        return loads_json(text)
    except ValueError as e:
        raise InputError(path, f"unreadable JSON ({_why(e)})") from None


def read_manifest(path: Path, fmt: str, version: int, what: str) -> dict | None:
    """The JSON manifest at ``path`` checked for format ``fmt`` and a version up to ``version``;
    None if there is none. The one reader of manifests: a stage directory's
    (``StageDir.read_manifest``) and the collection cache's (``open_manifest``). InputError
    naming the file if it is unreadable, of another format, of a damaged or newer version
    (``what`` names the directory kind in the message)."""
    if not path.is_file():
        return None
    text = read_text_file(path, MAX_JSON_BYTES, "manifest")
    try:
        man = loads_json(text)
    except ValueError as e:
        raise InputError(path, f"unreadable manifest ({_why(e)})") from None
    if not isinstance(man, dict) or man.get("format") != fmt:
        raise InputError(path, f"not a shapespace {what} manifest")
    v = man.get("version")
    if not isinstance(v, int) or isinstance(v, bool):
        raise InputError(path, f"damaged manifest (version {v!r} is not an integer)")
    if v > version:
        raise InputError(path, f"made by a newer shapespace (version {v} > {version})")
    return man


def open_manifest(path: Path, fmt: str, version: int, ident: dict, what: str) -> dict | None:
    """The manifest at ``path`` (``read_manifest``) if it matches ``ident`` on every key, None if
    there is none; InputError if it was made from different inputs."""
    man = read_manifest(path, fmt, version, what)
    for key, value in ident.items() if man is not None else ():
        if json.dumps(man.get(key), sort_keys=True) != json.dumps(value, sort_keys=True):
            raise InputError(path, f"this {what} was made with a different {key}; use another --out or delete it")
    return man


def resumable_chunks(part: Path, n: int, chunk: int, compute: Callable[[int, int], dict[str, np.ndarray]],
                     desc: str, progress: bool = True, executor=None, unit: str = "item") -> dict[str, np.ndarray]:
    """Run ``compute(start, stop)`` over items 0..n-1 in chunks, each returning arrays whose
    first axis is the chunk's items; the results so far are written to ``part`` atomically
    whenever the finished chunks grow the finished prefix, and an existing ``part`` is continued.
    ``executor`` (``store.executors``; default: this process) runs the chunks, maybe out of order
    and elsewhere; only this process writes. Returns the concatenation. The progress bar counts
    items (rate and time left in ``unit``s)."""
    done = load_npz(part) if part.exists() else {}
    first = next(iter(done.values())).shape[0] if done else 0
    ranges = [(s, min(s + chunk, n)) for s in range(first, n, chunk)]
    if not ranges:
        return done
    executor = executor or LocalExecutor()
    waiting: dict[int, dict[str, np.ndarray]] = {}
    nxt = 0
    with tqdm(total=n, initial=first, desc=desc, unit=unit, disable=not progress, leave=False, smoothing=0.1) as bar:
        for i, new in executor.map(compute, ranges):
            waiting[i] = new
            bar.update(ranges[i][1] - ranges[i][0])
            grew = False
            while nxt in waiting:  # append in order: the partial file is always a prefix
                new = waiting.pop(nxt)
                done = new if not done else {k: np.concatenate([done[k], new[k]]) for k in new}
                nxt += 1
                grew = True
            if grew:
                write_npz(part, **done)
    return done
