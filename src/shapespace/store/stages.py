"""Pipelines of resumable stages: a table of stages, their hashes, and the directory they fill.

A :class:`Stage` declares its name, the stages whose results it reads, the part of the
configuration it depends on, whether it depends on the generator's weights or on the inputs,
and a function. Its hash is derived from those declarations only: the hash of its settings
(as the manifest stores them), of its inputs, and the hashes of the stages it reads. A stage
whose recorded hash differs reruns, and with it every stage that reads it, while finished
stages with unchanged inputs are reused; adding a stage is adding a row to the table.

The stage function receives a :class:`StageRun` that hands out only what the stage declared
(``run.read(name)`` of another stage's arrays, ``run.config(key)`` of a setting; anything else
is a programming error), and runs chunked loops whose finished chunks survive a kill
(``run.chunks``). The runner writes each stage's arrays as ``<name>.npz`` atomically, records
it in ``manifest.json`` and deletes the partial files of chunked stages once they are done.

Directory layout (``StageDir``):
  manifest.json            format, version, what the directory was made from, stage records
  <stage>.npz              the arrays of each finished stage (no pickle)
  <stage>.partial.<h>.npz  finished chunks of an unfinished chunked stage with hash h
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import resource
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from shapespace.errors import InputError
from shapespace.runtime import release_freed_memory
from shapespace.store.atomic import write_json, write_npz
from shapespace.store.files import file_sha256, load_npz, resumable_chunks

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"

#: what a stage function returns: its arrays, and a JSON summary for the manifest
StageResult = tuple[dict[str, np.ndarray], dict[str, Any]]


def json_hash(obj: Any) -> str:
    """A short, stable hash of a JSON-serialisable object (keys sorted)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Stage:
    """One row of a stage table (see the module docstring).

    reads: names of earlier stages whose arrays ``run`` reads; config: top-level keys of the
    configuration it depends on; generator / inputs: whether its result depends on the
    generator's weights / on the hashes of the inputs (e.g. the meshes)."""

    name: str
    run: Callable[["StageRun"], StageResult]
    reads: tuple[str, ...] = ()
    config: tuple[str, ...] = ()
    generator: bool = False
    inputs: bool = False


@dataclass(frozen=True)
class StageTable:
    """Stages in the order they run; every stage reads only stages before it."""

    stages: tuple[Stage, ...]

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for s in self.stages:
            unknown = [r for r in s.reads if r not in seen]
            if unknown or s.name in seen:
                raise ValueError(f"stage {s.name!r}: reads {unknown} not defined before it (or defined twice)")
            seen.add(s.name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stages)

    def __getitem__(self, name: str) -> Stage:
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(name)

    def hashes(self, config: Mapping[str, Any], generator_hash: str | None, input_hash: str | None) -> dict[str, str]:
        """Each stage's hash from its declarations, given the stored config (a JSON dict)."""
        h: dict[str, str] = {}
        for s in self.stages:
            h[s.name] = json_hash({
                "stage": s.name,
                "reads": {r: h[r] for r in s.reads},
                "config": {k: config[k] for k in s.config},
                "generator": generator_hash if s.generator else None,
                "inputs": input_hash if s.inputs else None,
            })
        return h

    def until(self, name: str) -> tuple[str, ...]:
        """The stages up to and including ``name``, in table order."""
        return self.names[: self.names.index(name) + 1]


class StageDir:
    """A directory of stage results with its manifest (format ``fmt``, version ``version``)."""

    def __init__(self, path: str | Path, fmt: str, version: int, what: str):
        self.path = Path(path)
        self.fmt, self.version, self.what = fmt, version, what

    @property
    def manifest_path(self) -> Path:
        return self.path / MANIFEST

    def file(self, stage: str) -> Path:
        return self.path / f"{stage}.npz"

    def partial(self, stage: str, h: str) -> Path:
        return self.path / f"{stage}.partial.{h}.npz"

    def exists(self) -> bool:
        return self.manifest_path.exists()

    def read_manifest(self) -> dict:
        """The manifest, checked for format and version (InputError naming the file)."""
        f = self.manifest_path
        if not f.is_file():
            raise InputError(self.path, f"not a {self.what} (no {MANIFEST})")
        try:
            man = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise InputError(f, f"unreadable manifest ({type(e).__name__})") from None
        if not isinstance(man, dict) or man.get("format") != self.fmt:
            raise InputError(f, f"not a shapespace {self.what} manifest")
        v = man.get("version")
        if not isinstance(v, int) or isinstance(v, bool):
            raise InputError(f, f"damaged manifest (version {v!r} is not an integer)")
        if v > self.version:
            raise InputError(f, f"made by a newer shapespace (version {v} > {self.version})")
        if not isinstance(man.get("stages", {}), dict):
            raise InputError(f, "damaged manifest (stages is not an object)")
        return man

    def write_manifest(self, man: dict) -> None:
        write_json(self.manifest_path, man)

    def load(self, stage: str) -> dict[str, np.ndarray]:
        return load_npz(self.file(stage))

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the directory's lock file (``.lock``) while writing it: a second writer gets an
        InputError at once instead of interleaving its files with the first's."""
        fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise InputError(self.path, f"another process is writing this {self.what} (its .lock is held); "
                                            "wait for it to finish or use another --out") from None
            yield
        finally:
            os.close(fd)  # closing releases the lock

    def clean(self) -> None:
        """Remove temporary files a killed writer left behind (never a finished file)."""
        for p in self.path.glob(".*.tmp"):
            p.unlink(missing_ok=True)


@dataclass
class StageRun:
    """What a running stage may use: its declared reads and settings, the inputs, chunking."""

    stage: Stage
    directory: StageDir
    hash: str
    settings: Any  # the typed configuration object (attributes named as the config keys)
    inputs: Any  # whatever the pipeline passes every stage (meshes, generator, ...)
    progress: bool = True
    _cache: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def read(self, name: str) -> dict[str, np.ndarray]:
        """The arrays of a stage this stage declared it reads."""
        if name not in self.stage.reads:
            raise RuntimeError(f"stage {self.stage.name!r} reads {name!r} without declaring it")
        if name not in self._cache:
            self._cache[name] = self.directory.load(name)
        return self._cache[name]

    def config(self, key: str) -> Any:
        """A setting this stage declared it depends on."""
        if key not in self.stage.config:
            raise RuntimeError(f"stage {self.stage.name!r} uses setting {key!r} without declaring it")
        return getattr(self.settings, key)

    def chunks(self, n: int, size: int, compute: Callable[[int, int], dict[str, np.ndarray]],
               desc: str, unit: str = "item") -> dict[str, np.ndarray]:
        """``compute(start, stop)`` over items 0..n-1, ``size`` at a time, resumable across kills
        (finished chunks are kept in this stage's partial file), run by ``inputs.executor`` when
        the inputs carry one; returns the concatenation. The progress bar counts ``unit``s."""
        return resumable_chunks(self.directory.partial(self.stage.name, self.hash), n, max(1, int(size)), compute,
                                desc, self.progress, executor=getattr(self.inputs, "executor", None), unit=unit)


def stale_stages(table: StageTable, man: dict, hashes: Mapping[str, str], directory: StageDir) -> list[str]:
    """Stages that are missing, out of date, or whose file is gone, in table order."""
    recs = man.get("stages", {})

    def stale(name: str) -> bool:
        rec, f = recs.get(name), directory.file(name)
        if not isinstance(rec, dict) or rec.get("hash") != hashes[name] or not f.exists():
            return True
        return "sha256" in rec and file_sha256(f) != rec["sha256"]  # changed since it was written

    return [s.name for s in table.stages if stale(s.name)]


def run_stages(table: StageTable, directory: StageDir, man: dict, hashes: Mapping[str, str], settings: Any,
               inputs: Any, until: str | None = None, progress: bool = True,
               on_stage: Callable[[str], None] | None = None) -> dict:
    """Run the stages of ``table`` that are stale, up to and including ``until`` (default all);
    ``man`` is updated and rewritten after every stage. Returns the manifest."""
    wanted: Sequence[str] = table.until(until) if until else table.names
    recs = man.setdefault("stages", {})
    summary = man.setdefault("summary", {})
    todo = set(stale_stages(table, man, hashes, directory))
    for stage in table.stages:
        if stage.name not in wanted:
            continue
        if stage.name not in todo and not any(r in todo for r in stage.reads):
            continue
        todo.add(stage.name)  # its readers rerun too, whatever their own record says
        if on_stage is not None:
            on_stage(stage.name)
        t0 = time.time()
        arrays, summ = stage.run(StageRun(stage, directory, hashes[stage.name], settings, inputs, progress))
        release_freed_memory()  # the next stage's buffers start from a clean heap (``runtime``)
        write_npz(directory.file(stage.name), **arrays)
        for p in directory.path.glob(f"{stage.name}.partial.*.npz"):
            p.unlink(missing_ok=True)
        recs[stage.name] = {"hash": hashes[stage.name], "seconds": round(time.time() - t0, 2),
                            "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                            "sha256": file_sha256(directory.file(stage.name)),  # checked when opened
                            # the process's peak resident memory so far (Linux: KiB): the stage
                            # where it rises is the one that sets a build's memory
                            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
        if summ:
            summary[stage.name] = summ
        else:
            summary.pop(stage.name, None)
        directory.write_manifest(man)
        log.info("stage %s: %.1f s, peak resident %.0f MB", stage.name, recs[stage.name]["seconds"],
                 recs[stage.name]["peak_rss_mb"])
    return man


__all__ = ["MANIFEST", "Stage", "StageDir", "StageResult", "StageRun", "StageTable", "json_hash", "run_stages",
           "stale_stages"]
