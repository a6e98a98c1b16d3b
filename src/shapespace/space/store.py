"""The ``.space`` directory: the only code that knows its file names and manifest layout.

A ``.space`` is a stage directory (``store.stages``): ``manifest.json`` and one ``<stage>.npz``
per stage of ``space.build``. The manifest holds the format and version, the generator (id,
weight hash, point count, latent shape), the full config, the landmarks (name, source file,
mesh hash, sizes, normalization), provenance, a record per finished stage (hash, seconds,
time) and per-stage summaries (fit, embedding quality, geodesic ratios, energies).

An update (landmarks added or removed without a rebuild, ``space.update``) works in
``.update/`` inside the space: its finished steps (resumable), then the new stage files and
manifest under ``.update/final/``; the marker ``.update/COMMIT`` makes them the space's, one
rename at a time with the manifest last. A kill after the marker is finished by the next
writer or reader (``finish_update``); before it, the space is unchanged.

Version history: 1 (shapespace 0.1, stage hashes listed by hand, the flow's ``centres`` and a
second flow inside the switch settings); 2 (hashes derived from the stage table). Version-1
spaces load unchanged and ``build`` upgrades them in place (``space.build.upgrade_manifest``).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from shapespace.errors import InputError
from shapespace.meshes import Mesh, Normalization
from shapespace.meshes.asset import asset_from_arrays
from shapespace.store.atomic import write_bytes, write_json
from shapespace.store.stages import MANIFEST, StageDir, json_hash

FORMAT = "shapespace-space"
VERSION = 2


def input_hash(landmarks: list[dict]) -> str:
    """The hash of a space's inputs: its landmark meshes' hashes, in order."""
    return json_hash([m["hash"] for m in landmarks])


class SpaceStore(StageDir):
    """A ``.space`` directory (see the module docstring)."""

    def __init__(self, path: str | Path):
        super().__init__(path, FORMAT, VERSION, ".space directory")

    def meshes(self, landmarks: list[dict], arrays: dict[str, np.ndarray] | None = None) -> list[Mesh]:
        """The landmark meshes in the working frame, from their stored file-frame vertices
        (``arrays``: the meshes stage's arrays, if already loaded)."""
        ms = arrays if arrays is not None else self.load("meshes")
        out = []
        for i, info in enumerate(landmarks):
            norm = Normalization.from_dict(info["normalization"])
            try:
                v, f = ms[f"vertices_{i}"], ms[f"faces_{i}"]
            except KeyError:
                raise InputError(self.file("meshes"), f"no mesh for landmark {i} ({info['name']})") from None
            asset = None
            if isinstance(info.get("asset"), dict) and f"asset_{i}_map" in ms:
                asset = asset_from_arrays(ms, f"asset_{i}", info["asset"])
            out.append(Mesh(norm.apply(v), f, info["name"], info["source"], norm, asset=asset))
        return out

    def arrays(self, stage: str) -> dict[str, np.ndarray]:
        """Every array a stage stored (see ``space.build`` for what each holds)."""
        return self.load(stage)

    # -- updates (see the module docstring) -----------------------------------------------------

    @property
    def update_dir(self) -> Path:
        return self.path / ".update"

    def update_step(self, step: str) -> Path:
        """The checkpoint file of one step of an update in progress."""
        return self.update_dir / f"{step}.npz"

    def final_file(self, stage: str) -> Path:
        """Where an update writes a stage's new file before its commit."""
        return self.update_dir / "final" / f"{stage}.npz"

    def commit_update(self, man: dict) -> None:
        """Make the files under ``.update/final/`` and ``man`` the space's (see the module
        docstring); the caller holds the lock."""
        (self.update_dir / "final").mkdir(parents=True, exist_ok=True)
        write_json(self.update_dir / "final" / MANIFEST, man)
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


__all__ = ["FORMAT", "VERSION", "SpaceStore", "input_hash"]
