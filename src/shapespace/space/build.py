"""Building a space: the stage table of ``space.stages`` run into a ``.space`` directory.

``build_space(..., until="geodesics")`` stops after the landmark graph; a later build finishes
the directory without redoing a finished stage. ``derive_space`` writes a sibling:
the same landmarks under other settings or another generator, reusing the stages that stay valid.
Both hold the directory's lock while they write.

"""

from __future__ import annotations

import contextlib
import logging
import platform
import shutil
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from shapespace import __version__
from shapespace.errors import InputError
from shapespace.generators.base import Generator
from shapespace.meshes import Mesh
from shapespace.space.config import SpaceConfig, identity_config
from shapespace.space.stages import STAGE_NAMES, STAGES, BuildInputs
from shapespace.space.storage.directory import SpaceDir
from shapespace.space.storage.inputs import check_meshes, generator_record, landmark_record
from shapespace.space.storage.manifest import FORMAT, VERSION, Manifest
from shapespace.store.executors import Executor
from shapespace.store.files import read_manifest
from shapespace.store.stages import MANIFEST, StageResult, StageRun, StageTable, due_stages, run_stages

log = logging.getLogger(__name__)


# -- the build ----------------------------------------------------------------------------------


def space_dir(path: str | Path) -> SpaceDir:
    """The ``.space`` directory at ``path``, of the build's stage table."""
    return SpaceDir(path, STAGES)


@contextlib.contextmanager
def _writing(out: str | Path, table: StageTable) -> Iterator[tuple[SpaceDir, Manifest | None]]:
    """The directory ``out`` made and locked (a second writer stops with a clear message), an
    update killed after its commit began finished (``space.update``), a killed writer's
    temporary files removed: the directory and its manifest (None if it has none yet)."""
    store = SpaceDir(out, table)
    if store.path.exists() and not store.path.is_dir():
        raise InputError(store.path, "exists and is not a directory")
    store.path.mkdir(parents=True, exist_ok=True)
    with store.lock():
        store.finish_update()
        man = store.read_manifest() if store.exists() else None
        store.clean()
        yield store, man


def build_space(meshes: list[Mesh], generator: Generator, out: str | Path, config: SpaceConfig | None = None,
                generator_id: str | None = None, progress: bool = True, provenance: dict | None = None,
                until: str | None = None, executor: Executor | None = None, other_inputs: bool = True,
                starts: np.ndarray | None = None) -> Manifest:
    """Run the stages of ``out`` that are missing or out of date, up to ``until`` (a stage
    name; default: all); returns the manifest. An existing space in an older format is upgraded
    in place (its finished stages are kept). ``executor``: where the work of the projection,
    geodesics, switch, Phi and cache stages runs (``store.executors``, e.g. a ``RayExecutor``; default here); the
    results are the same, only this process writes. On a finished space, the stages new settings
    rerun are logged (a warning) before they run; ``other_inputs=False`` (the command line's)
    refuses to rebuild a finished space from other landmark meshes or another generator.
    ``starts``: (n, C) a start latent per mesh (``landmarks.selection.selection_starts``): each
    projection refines its start (``ProjectionConfig.seeded``) instead of starting afresh."""
    cfg = config or SpaceConfig()
    if starts is not None and len(starts) != len(meshes):
        raise ValueError(f"build_space: {len(starts)} start latents for {len(meshes)} meshes")
    if until is not None and until not in STAGE_NAMES:
        raise InputError("--until", f"unknown stage {until!r} (stages: {', '.join(STAGE_NAMES)})")
    check_meshes(meshes)
    check_space_out(out)
    with _writing(out, STAGES) as (store, man):
        if man is not None and man.upgraded:
            log.warning("%s: upgraded from manifest version %s to %s (finished stages kept)", store.path,
                        man.upgraded_from, VERSION)
        return _build_locked(store, man, BuildInputs(meshes, generator, executor, starts), cfg, generator_id, progress,
                             provenance, until, other_inputs)


def check_space_out(out: str | Path) -> None:
    """A new space's folder does not lie inside another ``.space`` (whose updates replace and
    delete its files): InputError naming it."""
    for q in Path(out).resolve().parents:
        f = q / MANIFEST
        if not f.is_file():
            continue
        try:
            found = read_manifest(f, FORMAT, VERSION, "space") is not None
        except InputError:  # another directory's manifest (another format), or a damaged one
            found = False
        if found:
            raise InputError(out, f"lies inside the space {q}: give the new space a folder of its own")


def _settings_changed(old: dict, new: dict, prefix: str = "") -> list[str]:
    """The settings (dotted paths) that differ between two stored configs, as the stage hashes
    see them (``identity_config``)."""
    if prefix == "":
        old, new = identity_config(old), identity_config(new)
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _settings_changed(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(prefix + k)
    return out


def _before_rebuild(store: SpaceDir, old: Manifest, new: Manifest, hashes: Mapping[str, str], until: str | None,
                    other_inputs: bool) -> None:
    """On a finished space: refuse other inputs unless ``other_inputs``, and say which stages
    the new settings rerun before they run (until they have, the space does not load)."""
    if not set(STAGE_NAMES) <= set(old.stages):
        return
    other = [what for what, same in (("landmark meshes", old.input_hash == new.input_hash),
                                     ("generator", old.generator.hash == new.generator.hash)) if not same]
    if other and not other_inputs:
        raise InputError(store.path, f"is a finished space of other {' and '.join(other)}: build into another "
                                     "--out (landmarks are added or removed by `shapespace add` / `remove`)")
    rerun = due_stages(STAGES, [n for n in STAGE_NAMES if old.stages[n].hash != hashes[n]], until)
    if rerun:
        why = other or _settings_changed(old.config, new.config) or ["the stage definitions"]
        log.warning("%s: %s changed: rerunning %s (the space loads again once they are done)", store.path,
                    ", ".join(why[:6]) + (", ..." if len(why) > 6 else ""), ", ".join(rerun))


def _build_locked(store: SpaceDir, man: Manifest | None, inputs: BuildInputs, cfg: SpaceConfig,
                  generator_id: str | None, progress: bool, provenance: dict | None, until: str | None,
                  other_inputs: bool = True) -> Manifest:
    meshes, generator = inputs.meshes, inputs.generator
    before = man.provenance.get("threads") if man is not None else None
    if man is not None and man.stages and before not in (None, torch.get_num_threads()):
        log.warning("%s: earlier stages ran with %s torch threads, this build with %s: stages that rerun may "
                    "differ in the last digits (pass --threads %s to match)", store.path, before,
                    torch.get_num_threads(), before)
    now = {
        "version": VERSION,
        "generator": generator_record(generator, generator_id or getattr(generator, "kind", "generator")),
        "config": cfg.to_dict(),
        "landmarks": [landmark_record(m, None if inputs.starts is None else inputs.starts[i])
                      for i, m in enumerate(meshes)],
        "provenance": {"shapespace": __version__, "python": platform.python_version(), "torch": torch.__version__,
                       "numpy": np.__version__, "platform": platform.platform(), "argv": sys.argv,
                       # results are bitwise reproducible for the same inputs, config and thread count
                       # (torch's reductions are split by thread): recorded so a rerun can match it
                       "threads": torch.get_num_threads(),
                       "updated": datetime.now(timezone.utc).isoformat(timespec="seconds"), **(provenance or {})},
    }
    new = replace(man, **now) if man is not None else Manifest(format=FORMAT, **now)
    hashes = store.hashes(new)
    if man is not None:
        _before_rebuild(store, man, new, hashes, until, other_inputs)
    man = new
    store.write_manifest(man)
    for p in generator.parameters():  # only latents are optimised from here on
        p.requires_grad_(False)
    # the stages see the display settings at their defaults, as their hashes do
    return run_stages(STAGES, store, man, hashes, cfg.identity(), inputs, until, progress)


def derive_space(source: SpaceDir, man: Manifest, meshes: list[Mesh], generator: Generator, out: str | Path,
                 config: SpaceConfig, keep: tuple[str, ...],
                 runs: Mapping[str, Callable[[StageRun], StageResult]] | None = None,
                 generator_id: str | None = None, progress: bool = True) -> Manifest:
    """A sibling of the space in ``source`` (``man`` its manifest, ``meshes`` its landmark
    meshes): the same landmarks under ``generator`` and ``config``, written into ``out`` under
    its lock as a build writes. The stages in ``keep`` are copied from ``source`` (they must be
    up to date under the new settings: checked through their hashes); the others run where
    missing or stale, ``runs`` replacing the functions of some (their rows, hence their hashes,
    stay the build's, so ``Space.load`` checks the sibling as any space). A sibling already in
    ``out`` with the same landmarks is resumed. Returns its manifest; ``generator_id``: its
    generator's (default ``man``'s)."""
    unknown = sorted(set(runs or {}) - set(STAGE_NAMES))
    if unknown:
        raise ValueError(f"derive_space: no stages {unknown}")
    table = StageTable(tuple(replace(s, run=(runs or {}).get(s.name, s.run)) for s in STAGES.stages))
    new = man.derive(config, generator_record(generator, generator_id or man.generator.id), str(source.path), keep)
    want = new.stage_hashes(table)
    invalid = [k for k in keep if man.stages[k].hash != want[k]]
    if invalid:
        raise ValueError(f"derive_space: stages {invalid} of {source.path} are not valid under the new settings")
    with _writing(out, table) as (store, old):
        copy = list(keep)
        if old is not None and old.input_hash == new.input_hash:  # the same landmarks: resume it
            copy = list(store.problems(keep, old, want))
            stages, summary = dict(old.stages), old.summary
            for name in copy:
                stages[name] = new.stages[name]
                summary = summary.with_stage(name, getattr(new.summary, name, None))
            new.stages, new.summary = stages, summary
        for name in copy:
            shutil.copyfile(source.file(name), store.file(name))
        store.write_manifest(new)
        for p in generator.parameters():
            p.requires_grad_(False)
        return run_stages(table, store, new, want, config.identity(), BuildInputs(meshes, generator), progress=progress)


__all__ = ["STAGES", "STAGE_NAMES", "BuildInputs", "build_space", "check_space_out", "derive_space", "space_dir"]
