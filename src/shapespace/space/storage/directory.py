"""The ``.space`` directory: the only code that knows its file names.

A ``.space`` is a stage directory (``store.stages``) of the build's stage table: ``manifest.json``
(a ``space.manifest.Manifest``: ``SpaceDir.read_manifest`` reads, checks and upgrades it) and one
``<stage>.npz`` per stage of ``space.build``. The table is handed in (``space.build.space_dir``)
because ``space.build`` writes through this class.

An update (landmarks added or removed without a rebuild, ``space.update``) works in
``.update/`` inside the space: its request, and the stage directory ``.update/final/`` the
stage table runs in (resumable, as a build's); the marker ``.update/COMMIT`` makes its files
and manifest the space's, one rename at a time with the manifest last. A kill after the marker is finished by the next
writer or reader (``finish_update``); before it, the space is unchanged.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from shapespace.errors import InputError
from shapespace.meshes import Mesh
from shapespace.meshes.asset import asset_from_arrays
from shapespace.space.storage.manifest import FORMAT, VERSION, LandmarkRecord, Manifest
from shapespace.store.atomic import write_bytes, write_json
from shapespace.store.stages import MANIFEST, MISSING, STALE, UNFINISHED, StageDir, StageTable


class SpaceDir(StageDir):
    """A ``.space`` directory of the stage table ``table`` (see the module docstring);
    ``read_manifest`` gives its ``Manifest``."""

    def __init__(self, path: str | Path, table: StageTable):
        super().__init__(path, FORMAT, VERSION, ".space directory")
        self.table = table

    def parse_manifest(self, man: dict) -> Manifest:
        return Manifest.parse(man, self.manifest_path, self.table)

    def hashes(self, man: Manifest) -> dict[str, str]:
        """Each stage's hash under ``man``'s settings, generator and landmarks."""
        return man.stage_hashes(self.table)

    def check_finished(self, man: Manifest) -> None:
        """InputError unless every stage is finished, up to date with ``man``'s settings and
        its file the one recorded (``StageDir.problems``; a build would rerun what it names)."""
        problems = self.problems(self.table.names, man, self.hashes(man))
        for kind, say in ((UNFINISHED, "unfinished space ({} missing); run build to finish it"),
                          (STALE, "stages out of date with the manifest's settings ({}); rerun build to update")):
            names = [s for s, p in problems.items() if p == kind]
            if names:
                raise InputError(self.path, say.format(", ".join(names)))
        for name, p in problems.items():
            raise InputError(self.file(name), "missing; rerun build to recompute it" if p == MISSING else
                             "does not match the manifest (changed or damaged since it was written); rerun build "
                             "to recompute it")

    def meshes(self, landmarks: list[LandmarkRecord], arrays: dict[str, np.ndarray] | None = None) -> list[Mesh]:
        """The landmark meshes in the working frame, from their stored file-frame vertices
        (``arrays``: the meshes stage's arrays, if already loaded)."""
        ms = arrays if arrays is not None else self.load("meshes")
        out = []
        for i, info in enumerate(landmarks):
            try:
                v, f = ms[f"vertices_{i}"], ms[f"faces_{i}"]
            except KeyError:
                raise InputError(self.file("meshes"), f"no mesh for landmark {i} ({info.name})") from None
            asset = None
            if info.asset is not None and f"asset_{i}_map" in ms:
                asset = asset_from_arrays(ms, f"asset_{i}", info.asset)
            norm = info.normalization
            out.append(Mesh(norm.apply(v), f, info.name, info.source, norm, asset=asset))
        return out

    def arrays(self, stage: str) -> dict[str, np.ndarray]:
        """Every array a stage stored (see ``space.build`` for what each holds)."""
        return self.load(stage)

    # -- updates (see the module docstring) -----------------------------------------------------

    @property
    def update_dir(self) -> Path:
        return self.path / ".update"

    def staging(self) -> SpaceDir:
        """The stage directory an update runs the stage table in (``.update/final/``): its files
        and manifest become the space's at the commit."""
        return SpaceDir(self.update_dir / "final", self.table)

    def commit_update(self, man: Manifest) -> None:
        """Make the files under ``.update/final/`` and ``man`` the space's (see the module
        docstring); the caller holds the lock."""
        (self.update_dir / "final").mkdir(parents=True, exist_ok=True)
        write_json(self.update_dir / "final" / MANIFEST, man.to_dict())
        write_bytes(self.update_dir / "COMMIT", b"commit\n")
        self.finish_update()

    def update_pending(self) -> bool:
        """Whether a committed update still has files to move into place."""
        return (self.update_dir / "COMMIT").exists()

    def finish_update(self) -> None:
        """Move a committed update's files into place, the manifest last, then drop
        ``.update/``; an uncommitted one is left to resume. The caller holds the lock."""
        if not self.update_pending():
            return
        final = self.update_dir / "final"
        for f in sorted(final.glob("*.npz")):
            os.replace(f, self.path / f.name)
        if (final / MANIFEST).exists():
            os.replace(final / MANIFEST, self.manifest_path)
        shutil.rmtree(self.update_dir, ignore_errors=True)

    def discard_update(self) -> None:
        """Forget an uncommitted update's work (another request replaces it)."""
        if not self.update_pending():
            shutil.rmtree(self.update_dir, ignore_errors=True)


__all__ = ["SpaceDir"]
