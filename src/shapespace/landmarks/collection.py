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

Inputs come in different orientations (procedural chairs face -z, the working frame; scanned or
downloaded ones often +x): on the command line an input may be written ``PATH:AXIS``, AXIS its
forward axis (as ``--forward``: -z, +z, +x, -x), which overrides ``--forward`` for the files of
that input only. ``mesh_input`` parses one such input, ``find_mesh_inputs`` walks them into
(file, forward) pairs; the forward axis then travels with each file to where it is read
(``read_mesh``'s ``forward``, a collection's ``(path, forward)`` items).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from shapespace.errors import InputError
from shapespace.meshes.io import MESH_SUFFIXES, load_mesh
from shapespace.meshes.mesh import FORWARD_AXES, Mesh
from shapespace.store.schema import check_fields, option

__all__ = ["IngestConfig", "check_forward", "collection_name", "find_mesh_inputs", "find_meshes", "mesh_input",
           "read_mesh"]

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


def _files_of(p: Path, recursive: bool) -> list[Path]:
    """The mesh files of one input: a file as given, a folder's mesh files sorted by path."""
    if p.is_file():
        return [p]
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
    return sorted(here, key=lambda c: c.relative_to(p).as_posix())


def find_meshes(paths, recursive: bool = True) -> list[Path]:
    """Mesh files (``MESH_SUFFIXES``) under each folder of ``paths`` (one path or a list; files are
    taken as given), hidden files and folders left out, each folder's files sorted by path.
    Raises InputError for a missing path or when nothing is found."""
    return [f for f, _ in find_mesh_inputs([(p, "-z") for p in _as_list(paths)], recursive=recursive)]


def _as_list(paths) -> list:
    return [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)


#: an AXIS after the last ':' of an input that looks meant as one (a typo is an error, not a path)
_AXIS_LIKE = re.compile(r"^[+-]?[a-z]$", re.IGNORECASE)


def mesh_input(text: str | os.PathLike, forward: str = "-z") -> tuple[Path, str]:
    """One mesh input of the command line -> (path, its forward axis). ``PATH:AXIS`` gives the
    input its own forward axis (one of ``FORWARD_AXES``, spelled as ``--forward``); a bare PATH
    gets ``forward``. A path may hold ':' itself: a string that exists as a file or folder is
    always that path, whole; otherwise the text after its last ':' is the axis. Raises
    InputError naming the input for an axis that is not one (``chairs:+y``, ``chairs:``, or
    anything after the ':' of an existing PATH); a path that does not exist is left to the
    caller (``find_mesh_inputs``: "no such file or folder"). ``os.PathLike`` objects are paths."""
    if not isinstance(text, str):
        return Path(text), forward
    whole = Path(text)
    if whole.exists() or ":" not in text:
        return whole, forward
    head, _, axis = text.rpartition(":")
    if axis in FORWARD_AXES and head:
        return Path(head), axis
    if head and (Path(head).exists() or not axis or _AXIS_LIKE.match(axis)):
        raise InputError(text, f"{axis!r} is not a forward axis: write PATH:AXIS with AXIS one of "
                               f"{', '.join(FORWARD_AXES)} (as --forward)")
    return whole, forward  # a ':' inside a path that does not exist: "no such file or folder"


def check_forward(forward: str, where: object) -> str:
    """``forward`` if it is a forward axis (``FORWARD_AXES``), else InputError at ``where``."""
    if forward not in FORWARD_AXES:
        raise InputError(where, f"{forward!r} is not a forward axis (one of {', '.join(FORWARD_AXES)})")
    return forward


def find_mesh_inputs(inputs, forward: str = "-z", recursive: bool = True) -> list[tuple[Path, str]]:
    """(mesh file, forward axis) for every mesh file of ``inputs`` (one or a list of: command-line
    strings, ``PATH`` or ``PATH:AXIS`` (``mesh_input``); paths; ``(path, axis)`` pairs, taken as
    given): each file has its input's axis, else ``forward``. Folders are walked as by
    ``find_meshes``. Raises InputError for a bad axis, a missing path or when nothing is found."""
    items = _as_list(inputs)
    found: list[tuple[Path, str]] = []
    for item in items:
        if isinstance(item, tuple):
            p, fw = Path(item[0]), check_forward(item[1], item[0])
        else:
            p, fw = mesh_input(item, forward)
        found += [(f, fw) for f in _files_of(p, recursive)]
    if not found:
        first = items[0][0] if items and isinstance(items[0], tuple) else (items[0] if items else "collection")
        raise InputError(first if len(items) == 1 else "collection", f"no mesh files ({', '.join(MESH_SUFFIXES)})")
    return found


def collection_name(path: str | os.PathLike) -> str:
    """A mesh's name in a collection: ShapeNet's model id for its model files, else the stem."""
    p = Path(path)
    if p.name in _SHAPENET_FILES:
        model = p.parent.parent if p.parent.name == "models" else p.parent
        if model.name:
            return model.name
    return p.stem


def read_mesh(path: str | os.PathLike, config: IngestConfig | None = None, forward: str | None = None) -> Mesh:
    """Load one collection mesh (working frame), named by ``collection_name``; ``forward`` (the
    file's own axis, ``find_mesh_inputs``) overrides ``config.forward``. Raises InputError
    naming the file: unreadable, unsupported, empty, degenerate, or over a size limit."""
    cfg = config or IngestConfig()
    fw = cfg.forward if forward is None else forward
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as e:
        raise InputError(p, f"cannot read ({e.strerror or type(e).__name__})") from None
    if size > cfg.max_file_mb * 2**20:
        raise InputError(p, f"file of {size / 2**20:.0f} MB is over the limit of {cfg.max_file_mb:g} MB")
    if size == 0:
        raise InputError(p, "empty file")
    mesh = load_mesh(p, up=cfg.up, min_vertices=cfg.min_vertices, forward=fw)
    if len(mesh.faces) > cfg.max_faces:
        raise InputError(p, f"{len(mesh.faces)} faces, over the limit of {cfg.max_faces}")
    mesh.name = collection_name(p)
    return mesh
