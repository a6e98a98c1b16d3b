"""Collections of meshes as users have them: nested folders, ShapeNet's layout, bad files.

``find_meshes`` walks a folder tree (or takes files and folders) and returns every mesh file,
sorted by path so a collection's order never depends on the file system. ``read_mesh`` loads
one file for a collection and refuses, with a reason, what cannot be used: unreadable or
unsupported, empty, degenerate, or over the size limits of ``IngestConfig``. Callers stream a
collection: they keep the paths and load a few meshes at a time (``selection.project_collection``
loads one chunk, projects it and drops the meshes).

ShapeNet (``<synset>/<model id>/models/model_normalized.obj``, v1: ``<synset>/<model id>/model.obj``)
names a model by its folder: ``collection_name`` returns the model id there, the file's stem
elsewhere.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from shapespace.errors import InputError
from shapespace.meshes.io import MESH_SUFFIXES, load_mesh
from shapespace.meshes.mesh import Mesh
from shapespace.store.schema import check_fields, option

__all__ = ["IngestConfig", "collection_name", "find_meshes", "read_mesh"]

#: ShapeNet's file names inside a model folder (v2, v1)
_SHAPENET_FILES = ("model_normalized.obj", "model.obj")


@dataclass
class IngestConfig:
    """What a collection mesh may be. Files over ``max_file_mb`` are skipped before they are
    read (a 2 GB scan would stall the run); meshes over ``max_faces`` after (their projection
    samples the surface, so more faces only cost reading time)."""

    max_file_mb: float = option(256.0, lo=0, hi=1e6, above=True, help="skip files larger than this, unread (MB)")
    max_faces: int = option(2_000_000, lo=1, hi=1_000_000_000, help="skip meshes with more faces")
    min_vertices: int = option(4, lo=3, hi=1_000_000, help="skip meshes with fewer vertices")
    up: str = option("y", choices=("y", "z"), help="up axis of the input meshes")
    forward: str = option("-z", choices=("-z", "+z", "+x", "-x"), help="the way the input meshes face once y is up")

    def __post_init__(self):
        check_fields(self)


def find_meshes(paths, recursive: bool = True) -> list[Path]:
    """Mesh files (``MESH_SUFFIXES``) under each folder of ``paths`` (one path or a list; files are
    taken as given), hidden files and folders left out, each folder's files sorted by path.
    Raises InputError for a missing path or when nothing is found."""
    items = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    found: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_file():
            found.append(p)
            continue
        if not p.is_dir():
            raise InputError(p, "no such file or folder")
        here: list[Path] = []
        if recursive:
            for root, dirs, files in os.walk(p):
                dirs[:] = [d for d in dirs if not d.startswith(".")]  # pruned in place: os.walk skips them
                here += [Path(root) / f for f in files
                         if not f.startswith(".") and Path(f).suffix.lower() in MESH_SUFFIXES]
        else:
            here = [c for c in p.iterdir() if c.is_file() and not c.name.startswith(".")
                    and c.suffix.lower() in MESH_SUFFIXES]
        found += sorted(here, key=lambda c: c.relative_to(p).as_posix())
    if not found:
        raise InputError(items[0] if len(items) == 1 else "collection",
                         f"no mesh files ({', '.join(MESH_SUFFIXES)})")
    return found


def collection_name(path: str | os.PathLike) -> str:
    """A mesh's name in a collection: ShapeNet's model id for its model files, else the stem."""
    p = Path(path)
    if p.name in _SHAPENET_FILES:
        model = p.parent.parent if p.parent.name == "models" else p.parent
        if model.name:
            return model.name
    return p.stem


def read_mesh(path: str | os.PathLike, config: IngestConfig | None = None) -> Mesh:
    """Load one collection mesh (working frame), named by ``collection_name``. Raises InputError
    naming the file: unreadable, unsupported, empty, degenerate, or over a size limit."""
    cfg = config or IngestConfig()
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as e:
        raise InputError(p, f"cannot read ({e.strerror or type(e).__name__})") from None
    if size > cfg.max_file_mb * 2**20:
        raise InputError(p, f"file of {size / 2**20:.0f} MB is over the limit of {cfg.max_file_mb:g} MB")
    if size == 0:
        raise InputError(p, "empty file")
    mesh = load_mesh(p, up=cfg.up, min_vertices=cfg.min_vertices, forward=cfg.forward)
    if len(mesh.faces) > cfg.max_faces:
        raise InputError(p, f"{len(mesh.faces)} faces, over the limit of {cfg.max_faces}")
    mesh.name = collection_name(p)
    return mesh
