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

The manifest is typed: a :class:`StageManifest` (format, version, a :class:`StageRecord` and a
summary per finished stage); a directory kind with more to record subclasses it and
``StageDir.parse_manifest`` (the ``.space``'s ``space.manifest.Manifest``). Whether a stage's
result can be used as recorded is decided in one place, ``StageDir.problems``: by the runner
(what to rerun) and by readers (what to refuse).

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
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from shapespace.errors import InputError
from shapespace.runtime import release_freed_memory
from shapespace.store.atomic import write_json, write_npz
from shapespace.store.files import file_sha256, load_npz, read_manifest, resumable_chunks

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"

#: what a stage function returns: its arrays, and its summary for the manifest (a JSON dict, or a
#: typed record with ``to_dict`` where the directory's manifest types its summaries; None: nothing)
StageResult = tuple[dict[str, np.ndarray], Any]

#: why a stage's result cannot be used as recorded (``StageDir.problems``)
UNFINISHED, STALE, MISSING, CHANGED = "unfinished", "stale", "missing", "changed"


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


@dataclass(frozen=True)
class StageRecord:
    """A finished stage in the manifest: the hash it was computed under, when and how long it
    took, the sha256 of its file when written (None: written before file hashes were recorded,
    not checked), the process's peak resident memory by then (MB), whether an update wrote it
    (the runner reusing a replaced directory's results, ``space.update``), and the CPU seconds of this process in it (all
    its threads: above ``seconds`` when they kept several cores busy; work sent to Ray is not in it)."""

    hash: str
    seconds: float | None = None
    finished: str | None = None
    sha256: str | None = None
    peak_rss_mb: float | None = None
    update: bool = False
    cpu_seconds: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None and not (k == "update" and not v)}

    @classmethod
    def from_dict(cls, d: object, where: object, name: str) -> StageRecord:
        """A stored record; InputError at ``where`` if it is not one."""
        ok = isinstance(d, dict) and isinstance(d.get("hash"), str) and set(d) <= set(cls.__dataclass_fields__) \
            and all(isinstance(d.get(k), (str, type(None))) for k in ("finished", "sha256")) \
            and all(isinstance(d.get(k), (int, float, type(None))) for k in ("seconds", "peak_rss_mb", "cpu_seconds"))
        if not ok:
            raise InputError(where, f"damaged manifest (stage record {name!r})")
        return cls(**d)


@dataclass(kw_only=True)
class StageManifest:
    """What every stage directory's manifest holds: its format and version, and per finished
    stage its record and its summary (the stage function's JSON)."""

    format: str
    version: int
    stages: dict[str, StageRecord] = field(default_factory=dict)
    summary: dict[str, dict[str, Any]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"format": self.format, "version": self.version,
                "stages": {k: r.to_dict() for k, r in self.stages.items()}, "summary": self.summary_dict()}

    def summary_dict(self) -> dict[str, dict[str, Any]]:
        """The summaries as stored (JSON)."""
        return self.summary

    def set_summary(self, stage: str, value: Any) -> None:
        """Record what ``stage`` summarised (None or empty: it said nothing)."""
        if value:
            self.summary[stage] = value
        else:
            self.summary.pop(stage, None)

    @staticmethod
    def parse_stages(man: dict, where: object) -> dict[str, Any]:
        """The keyword arguments of the fields above from a stored manifest (checked)."""
        recs, summ = man.get("stages", {}), man.get("summary", {})
        if not isinstance(recs, dict):
            raise InputError(where, "damaged manifest (stages is not an object)")
        if not isinstance(summ, dict) or not all(isinstance(v, dict) for v in summ.values()):
            raise InputError(where, "damaged manifest (summary is not an object of objects)")
        return {"format": man["format"], "version": man["version"], "summary": summ,
                "stages": {k: StageRecord.from_dict(r, where, k) for k, r in recs.items()}}

    def seconds(self) -> dict[str, float | None]:
        """Seconds each finished stage took (None where not recorded)."""
        return {k: r.seconds for k, r in self.stages.items()}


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

    def read_manifest(self) -> StageManifest:
        """The manifest, checked for format and version and parsed (``parse_manifest``);
        InputError naming the file."""
        man = read_manifest(self.manifest_path, self.fmt, self.version, self.what)
        if man is None:
            raise InputError(self.path, f"not a {self.what} (no {MANIFEST})")
        return self.parse_manifest(man)

    def parse_manifest(self, man: dict) -> StageManifest:
        """The typed manifest of a stored one (format and version already checked)."""
        return StageManifest(**StageManifest.parse_stages(man, self.manifest_path))

    def write_manifest(self, man: StageManifest) -> None:
        write_json(self.manifest_path, man.to_dict())

    def problems(self, names: Sequence[str], man: StageManifest, hashes: Mapping[str, str]) -> dict[str, str]:
        """Why each stage of ``names`` whose result cannot be used as recorded cannot, in the order
        given: UNFINISHED (no record), STALE (recorded under another hash than ``hashes``),
        MISSING (no file) or CHANGED (its file is not the one recorded); usable stages are absent."""
        out = {}
        for name in names:
            rec, f = man.stages.get(name), self.file(name)
            if rec is None:
                out[name] = UNFINISHED
            elif rec.hash != hashes[name]:
                out[name] = STALE
            elif not f.is_file():
                out[name] = MISSING
            elif rec.sha256 is not None and file_sha256(f) != rec.sha256:  # changed since it was written
                out[name] = CHANGED
        return out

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


def due_stages(table: StageTable, stale: Collection[str], until: str | None = None) -> list[str]:
    """The stages a run does, in table order, up to and including ``until`` (default all): the
    ``stale`` ones (``StageDir.problems``) and every stage that reads one that runs, whatever
    its own record says."""
    wanted, todo = table.until(until) if until else table.names, set(stale)
    for stage in table.stages:
        if stage.name in todo or any(r in todo for r in stage.reads):
            todo.add(stage.name)
    return [n for n in table.names if n in todo and n in wanted]


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process so far (every thread)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run_stages(table: StageTable, directory: StageDir, man: StageManifest, hashes: Mapping[str, str],
               settings: Any, inputs: Any, until: str | None = None, progress: bool = True,
               on_stage: Callable[[str], None] | None = None, update: bool = False) -> StageManifest:
    """Run the stages of ``table`` that are stale, up to and including ``until`` (default all);
    ``man`` is updated and rewritten after every stage. Returns the manifest. ``update``: the
    stages replace a directory's by reusing what it holds (recorded in each ``StageRecord``)."""
    recs = man.stages
    stale = set(directory.problems(table.names, man, hashes))
    unhashed = [n for n in table.names if n not in stale and recs[n].sha256 is None]
    for name in unhashed:  # written before file hashes were recorded: checked from now on
        recs[name] = replace(recs[name], sha256=file_sha256(directory.file(name)))
    if unhashed:
        directory.write_manifest(man)
    due = due_stages(table, stale, until)
    for stage in table.stages:
        if stage.name not in due:
            continue
        if on_stage is not None:
            on_stage(stage.name)
        t0, cpu0 = time.time(), _cpu_seconds()
        arrays, summ = stage.run(StageRun(stage, directory, hashes[stage.name], settings, inputs, progress))
        release_freed_memory()  # the next stage's buffers start from a clean heap (``runtime``)
        write_npz(directory.file(stage.name), **arrays)
        for p in directory.path.glob(f"{stage.name}.partial.*.npz"):
            p.unlink(missing_ok=True)
        recs[stage.name] = StageRecord(hashes[stage.name], round(time.time() - t0, 2),
                                       datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                       file_sha256(directory.file(stage.name)),  # checked when opened
                                       # the process's peak resident memory so far (Linux: KiB): the
                                       # stage where it rises is the one that sets a build's memory
                                       round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                                       update=update, cpu_seconds=round(_cpu_seconds() - cpu0, 2))
        man.set_summary(stage.name, summ)
        directory.write_manifest(man)
        log.info("stage %s: %.1f s, peak resident %.0f MB", stage.name, recs[stage.name].seconds,
                 recs[stage.name].peak_rss_mb)
    return man


__all__ = ["CHANGED", "MANIFEST", "MISSING", "STALE", "UNFINISHED", "Stage", "StageDir", "StageManifest",
           "StageRecord", "StageResult", "StageRun", "StageTable", "due_stages", "json_hash", "run_stages"]
