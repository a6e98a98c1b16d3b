"""The ``.space`` directory: the only code that knows its file names and manifest layout.

A ``.space`` is a stage directory (``store.stages``): ``manifest.json`` and one ``<stage>.npz``
per stage of ``space.build``. The manifest holds the format and version, the generator (id,
weight hash, point count, latent shape), the full config, the landmarks (name, source file,
mesh hash, sizes, normalization), provenance, a record per finished stage (hash, seconds,
time) and per-stage summaries (fit, embedding quality, geodesic ratios, energies).

Version history: 1 (shapespace 0.1, stage hashes listed by hand, the flow's ``centres`` and a
second flow inside the switch settings); 2 (hashes derived from the stage table). Version-1
spaces load unchanged and ``build`` upgrades them in place (``space.build.upgrade_manifest``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shapespace.errors import InputError
from shapespace.meshes import Mesh, Normalization
from shapespace.store.stages import StageDir, json_hash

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
            out.append(Mesh(norm.apply(v), f, info["name"], info["source"], norm))
        return out

    def arrays(self, stage: str) -> dict[str, np.ndarray]:
        """Every array a stage stored (see ``space.build`` for what each holds)."""
        return self.load(stage)


__all__ = ["FORMAT", "VERSION", "SpaceStore", "input_hash"]
