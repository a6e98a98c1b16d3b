"""Mesh files: reading real-world meshes into the working frame, and writing meshes.

``load_mesh`` / ``load_meshes`` read OBJ, PLY, OFF, STL, GLB and glTF through trimesh without
trimesh's processing, then clean the arrays themselves (out-of-range and zero-area faces
dropped, coincident vertices merged, unused vertices dropped) and otherwise keep the mesh as
made: disconnected parts, holes and normals are left alone. Anything unusable raises
``InputError("<file>: <problem>")``. ``save_mesh`` / ``mesh_bytes`` write them (atomically).
"""

from __future__ import annotations

import json
import os
import stat
import struct
from pathlib import Path

import numpy as np
import trimesh

from shapespace.errors import InputError
from shapespace.meshes.asset import read_asset
from shapespace.meshes.gltf import glb_document, scene_graph_problem
from shapespace.meshes.mesh import Mesh, check_axes, normalize_vertices
from shapespace.store.atomic import write_bytes

MESH_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")

# Relative tolerances, as fractions of the mesh's longest bounding-box side (or its square for
# areas). Vertices closer than _MERGE_TOL are one vertex; a face with less area is degenerate.
_MERGE_TOL = 1e-9
_AREA_TOL = 1e-12
# |x| up to 1e18: exports write frames back in the file's own frame, as float32 where the format
# stores floats (glTF positions), and square those coordinates for normals and areas; float32
# squares stay finite below 1.8e19 (its largest value is 3.4e38). No real mesh comes near it.
_MAX_COORD = 1e18


def _one_line(text: object, limit: int = 160) -> str:
    """Collapse an exception message onto one short line (InputError messages are one line)."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _suffix_list() -> str:
    return ", ".join(MESH_SUFFIXES)


# -- reading ---------------------------------------------------------------------------------


def _read_text_fallback(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Minimal OBJ / OFF reader (vertices and faces only) for files trimesh refuses.

    trimesh raises on a face index past the end of the vertex list; real files have such
    faces, and we would rather drop them (in ``_clean``) than refuse the whole mesh.
    Polygons are fan-triangulated. Returns (V, 3) float64 and (F, 3) int64 (maybe out of range).
    """
    # comments and names may be in any 8-bit encoding: the numbers we read are ASCII
    text = path.read_bytes().decode("utf-8", errors="replace")
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    if path.suffix.lower() == ".obj":
        for line in text.splitlines():
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                verts.append([float(t) for t in parts[1:4]])
            elif parts[0] == "f":
                idx = []
                for t in parts[1:]:
                    i = int(t.split("/")[0])
                    # OBJ indices are 1-based; negative ones count back from the latest vertex.
                    idx.append(i - 1 if i > 0 else len(verts) + i)
                tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    else:  # .off
        tokens = [ln.split("#")[0].split() for ln in text.splitlines()]
        tokens = [t for t in tokens if t]
        if not tokens or not tokens[0][0].upper().endswith("OFF"):
            raise ValueError("missing OFF header")
        head = tokens[0][1:] or tokens[1]
        rows = tokens[1:] if tokens[0][1:] else tokens[2:]
        nv, nf = int(head[0]), int(head[1])
        verts = [[float(t) for t in r[:3]] for r in rows[:nv]]
        for r in rows[nv : nv + nf]:
            k = int(r[0])
            idx = [int(t) for t in r[1 : 1 + k]]
            tris.extend((idx[0], idx[j], idx[j + 1]) for j in range(1, len(idx) - 1))
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    return v, f


def _geometry_arrays(loaded: object, path: Path) -> tuple[np.ndarray, np.ndarray, bool]:
    """(V, 3) vertices, (F, 3) faces from what ``trimesh.load`` returned; scenes are merged.

    Each scene node's transform is applied to its geometry (an instanced geometry appears once
    per node). Returns (vertices, faces, had_geometry): had_geometry is False when the file
    contained nothing at all. Without any triangle geometry, vertices is (P, 3) zeros, P
    counting the points and line vertices found (only its length is used, for the message).
    """
    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[node]
            parts.append((loaded.geometry[geom_name], np.asarray(transform, dtype=np.float64)))
        had_geometry = len(loaded.geometry) > 0
    elif isinstance(loaded, (list, tuple)):
        parts = [(g, np.eye(4)) for g in loaded]
        had_geometry = len(parts) > 0
    else:
        parts = [(loaded, np.eye(4))]
        had_geometry = True

    vs, fs, offset, n_points = [], [], 0, 0
    for geom, transform in parts:
        if not isinstance(geom, trimesh.Trimesh):
            n_points += len(getattr(geom, "vertices", ()))  # points, lines: no surface
            continue
        v = np.asarray(geom.vertices, dtype=np.float64)
        if v.size and (v.ndim != 2 or v.shape[1] != 3):  # e.g. OBJ "v 0 0": trimesh keeps 2 columns
            raise InputError(path, f"vertices have {v.shape[-1] if v.ndim == 2 else v.shape} coordinates, "
                                   "expected 3 (x y z)")
        v = v.reshape(-1, 3)
        f = np.asarray(geom.faces, dtype=np.int64)
        if f.size % 3:
            raise InputError(path, f"faces of {f.shape[-1] if f.ndim == 2 else f.size} vertices after "
                                   "triangulation, expected 3")
        f = f.reshape(-1, 3)
        if not np.allclose(transform, np.eye(4)):
            v = v @ transform[:3, :3].T + transform[:3, 3]
        vs.append(v)
        fs.append(f + offset)
        offset += len(v)
    if not vs or offset == 0:
        return np.zeros((n_points, 3)), np.zeros((0, 3), dtype=np.int64), had_geometry
    return np.concatenate(vs), np.concatenate(fs), had_geometry


def _check_scene_graph(path: Path, suffix: str, size: int) -> None:
    """Refuse a glTF whose node graph would stall the scene reader (``gltf.scene_graph_problem``),
    reading only its JSON (a GLB's header and JSON chunk)."""
    try:
        with open(path, "rb") as fh:
            if suffix == ".glb":
                head = fh.read(20)
                n = struct.unpack_from("<I", head, 12)[0] if len(head) == 20 else 0
                doc = glb_document(head + fh.read(min(n, size)))
            else:
                doc = json.loads(fh.read())
    except (OSError, ValueError, UnicodeDecodeError, RecursionError, struct.error):
        return  # not readable as glTF: the reader below says why
    problem = scene_graph_problem(doc)
    if problem:
        raise InputError(path, f"cannot load this {suffix[1:].upper()} scene: {problem}")


def _read_arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Raw (V, 3) float64 vertices and (F, 3) int64 faces of a mesh file, or InputError."""
    if not path.exists():
        raise InputError(path, "file not found")
    if path.is_dir():
        raise InputError(path, "is a folder, not a mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(path, f"unsupported format {path.suffix or '(no suffix)'!r} "
                               f"(expected one of {_suffix_list()})")
    try:
        st = path.stat()
    except OSError as e:
        raise InputError(path, f"cannot read file ({_one_line(e.strerror or e)})") from None
    if not stat.S_ISREG(st.st_mode):  # a FIFO would block the reader, a device never end
        raise InputError(path, "is not a regular file")
    size = st.st_size
    if size == 0:
        raise InputError(path, "file is empty")

    fmt = suffix[1:].upper()
    if suffix in (".glb", ".gltf"):
        _check_scene_graph(path, suffix, size)
    try:
        # process=False: no merging, no NaN removal, no normal fixing -- _clean decides.
        loaded = trimesh.load(str(path), force=None, process=False)
    except Exception as e:  # trimesh raises anything from IndexError to ImportError
        if suffix in (".obj", ".off"):
            try:
                return _read_text_fallback(path)
            except Exception:
                pass
        if isinstance(e, (ImportError, UnicodeDecodeError)):
            reason = "not valid text or a known binary layout (corrupt file?)"
        else:
            reason = _one_line(e) or type(e).__name__
        raise InputError(path, f"cannot parse {fmt} file: {reason}") from None

    vertices, faces, had_geometry = _geometry_arrays(loaded, path)
    if not had_geometry:
        raise InputError(path, f"no geometry found (empty or unparsable {fmt} file)")
    if len(faces) == 0:
        what = f"{len(vertices)} points" if len(vertices) else "no vertices"
        raise InputError(path, f"mesh has no faces ({what}; a point cloud is not a mesh)")
    return vertices, faces


# -- cleaning --------------------------------------------------------------------------------


def _clean(vertices: np.ndarray, faces: np.ndarray, source: object, min_vertices: int):
    """Repair what is unambiguous, refuse what is not; returns (V', 3) and (F', 3).

    Drops faces that index out of range, merges coincident vertices (first occurrence kept,
    exact coordinates kept, original order kept), drops faces that became degenerate (a repeated
    vertex or zero area) and vertices no face uses. Nothing else changes: holes, normals,
    orientation and separate parts stay as they are.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(source, f"vertices must have shape (V, 3), got {v.shape}")
    if f.size and f.ndim == 2 and f.shape[1] == 3 and not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise InputError(source, "face indices must be integers")
    if f.ndim != 2 or f.shape[1] != 3:
        if f.size == 0:
            raise InputError(source, "mesh has no faces")
        raise InputError(source, f"faces must have shape (F, 3), got {f.shape}")
    f = f.astype(np.int64)
    if len(f) == 0:
        raise InputError(source, "mesh has no faces")
    # Before anything else: a NaN would otherwise be hidden by merging or dropping.
    bad = ~np.all(np.isfinite(v), axis=1)
    if bad.any():
        raise InputError(source, f"{int(bad.sum())} of {len(v)} vertices have NaN or infinite "
                                 f"coordinates (first at index {int(np.argmax(bad))})")

    # past _MAX_COORD a file is broken or in units no mesh tool handles (see its comment)
    big = float(np.abs(v).max()) if v.size else 0.0
    if big > _MAX_COORD:
        raise InputError(source, f"coordinates too large to process (max |x| = {big:.3g}, limit {_MAX_COORD:.0e})")

    in_range = np.all((f >= 0) & (f < len(v)), axis=1)
    f = f[in_range]
    if len(f) == 0:
        raise InputError(source, f"every face refers to a vertex that does not exist "
                                 f"(the mesh has {len(v)} vertices)")

    used = np.unique(f)
    lo = v[used].min(axis=0)
    extent = float((v[used].max(axis=0) - lo).max())
    if extent > 0:
        v, f = _merge_vertices(v, f, lo, extent)
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        double_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
        keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        keep &= double_area > 2.0 * _AREA_TOL * extent**2
        f = f[keep]
    else:
        f = f[:0]
    if len(f) == 0:
        raise InputError(source, "degenerate mesh: total surface area is zero "
                                 "(every face is collinear or repeats a vertex)")

    # Drop unreferenced vertices, keeping the survivors' order.
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    v, f = v[used], remap[f]
    if len(v) < min_vertices:
        raise InputError(source, f"too few vertices: {len(v)} after cleaning "
                                 f"(need at least {min_vertices})")
    return v, f


def _merge_vertices(v: np.ndarray, f: np.ndarray, lo: np.ndarray, extent: float):
    """Merge vertices on the same cell of a grid of size _MERGE_TOL * extent."""
    key = np.round((v - lo) * (1.0 / (_MERGE_TOL * extent)))
    # Unreferenced vertices may lie far outside the referenced box; clip them onto its edge
    # rather than overflow (they are dropped later anyway).
    key = np.clip(key, -2**52, 2**52).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if len(first) == len(v):
        return v, f
    order = np.argsort(first)  # keep the artist's vertex order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return v[first[order]], rank[inverse][f]


# -- public API ------------------------------------------------------------------------------


def _finish(vertices, faces, name, source, up, min_vertices, err_source, forward="-z") -> Mesh:
    v, f = _clean(vertices, faces, err_source, min_vertices)
    try:
        v_work, norm = normalize_vertices(v, up, forward)
    except ValueError as e:  # bad `up`; zero extent is impossible after _clean
        raise InputError(err_source, _one_line(e)) from None
    return Mesh(vertices=v_work, faces=f, name=name, source=source, normalization=norm)


def load_mesh(path: str | os.PathLike, up: str = "y", min_vertices: int = 4,
              forward: str = "-z") -> Mesh:
    """Load one mesh file (OBJ, PLY, OFF, STL, GLB, glTF) into the working frame.

    Scenes are merged into one mesh with each node's transform applied; the file itself (vertex
    order, UVs, materials, textures, nodes) is kept as ``mesh.asset`` for exports. ``up`` is the file's up
    axis (``"y"`` or ``"z"``), ``forward`` the way it faces once y is up (turned to -z). Raises InputError naming the file for anything unusable: missing,
    unreadable or unsupported, no faces, NaN/inf vertices, zero area, < min_vertices vertices.
    """
    check_axes(up, forward)
    p = Path(path)
    vertices, faces = _read_arrays(p)
    mesh = _finish(vertices, faces, p.stem, str(p), up, min_vertices, p, forward)
    mesh.asset = read_asset(p, mesh.vertices, mesh.normalization)
    return mesh


def _mesh_files(folder: Path) -> list[Path]:
    files = [
        p for p in folder.iterdir()
        if p.is_file() and p.suffix.lower() in MESH_SUFFIXES and not p.name.startswith(".")
    ]
    return sorted(files, key=lambda p: p.name)


def load_meshes(path_or_paths, up: str = "y", min_vertices: int = 4,
                forward: str = "-z") -> list[Mesh]:
    """Load a mesh file, every mesh file in a folder (sorted by name, not recursive, only
    ``MESH_SUFFIXES``), or a list of files and folders; returns the meshes in that order.

    Raises InputError for a folder with no mesh files, and for the first unusable file.
    """
    items = [path_or_paths] if isinstance(path_or_paths, (str, os.PathLike)) else list(path_or_paths)
    if not items:
        raise InputError("meshes", "no paths given")
    files: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = _mesh_files(p)
            if not found:
                raise InputError(p, f"no mesh files ({_suffix_list()})")
            files.extend(found)
        else:
            files.append(p)
    check_axes(up, forward)
    return [load_mesh(p, up=up, min_vertices=min_vertices, forward=forward) for p in files]


def from_arrays(vertices, faces, name: str = "mesh", up: str = "y", min_vertices: int = 4,
                forward: str = "-z") -> Mesh:
    """Validate, clean and normalize in-memory arrays: (V, 3) vertices, (F, 3) faces.

    Same cleaning and errors as ``load_mesh`` (InputError names ``name``); source is ``""``.
    """
    check_axes(up, forward)
    try:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
    except (TypeError, ValueError) as e:
        raise InputError(name, f"cannot convert to arrays ({_one_line(e)})") from None
    return _finish(v, f, name, "", up, min_vertices, name, forward)


_SAVE_TYPES = {".obj": "obj", ".ply": "ply", ".off": "off", ".stl": "stl", ".glb": "glb",
               ".gltf": "gltf"}


def mesh_bytes(vertices, faces, fmt: str, source: object = "mesh") -> bytes:
    """(V, 3) vertices and (F, 3) faces encoded as a file of format ``fmt`` (obj, ply, off,
    stl, glb, gltf), in memory. InputError (naming ``source``) for bad arrays or formats."""
    file_type = _SAVE_TYPES.get("." + fmt.lower().lstrip("."))
    if file_type is None:
        raise InputError(source, f"cannot save format {fmt!r} (expected one of {_suffix_list()})")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(source, f"need (V, 3) vertices and (F, 3) faces, got {v.shape} and {f.shape}")
    try:
        mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
        if file_type == "obj":
            blob = mesh.export(file_type="obj", digits=12, include_normals=False)
        elif file_type == "gltf":
            # One self-contained file (buffers embedded) so the write stays a single rename.
            blob = next(iter(mesh.export(file_type="gltf", embed_buffers=True).values()))
        else:
            blob = mesh.export(file_type=file_type)
    except Exception as e:
        raise InputError(source, f"could not export mesh ({_one_line(e)})") from None
    return blob.encode("utf-8") if isinstance(blob, str) else blob


def save_mesh(path: str | os.PathLike, vertices, faces) -> None:
    """Write (V, 3) vertices and (F, 3) faces to ``path``, format by suffix, atomically.

    Vertices are written as given (pass ``mesh.original_vertices()`` for the file's frame).
    An existing file is replaced only once the new one is complete. Raises InputError for an
    unsupported suffix or bad arrays, and when the exporter fails.
    """
    p = Path(path)
    if p.suffix.lower() not in _SAVE_TYPES:
        raise InputError(p, f"cannot save format {p.suffix or '(no suffix)'!r} "
                            f"(expected one of {_suffix_list()})")
    write_bytes(p, mesh_bytes(vertices, faces, p.suffix, source=p))
