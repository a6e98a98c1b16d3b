"""The user's mesh file kept whole, so a deformed result can replace it in their own tools.

A landmark is worked on as a cleaned, merged, normalized triangle mesh (``meshes.io``), but the
file it came from has more: its own vertex order (seams split where UVs differ), UVs, normals,
materials and textures, scene nodes and names. An :class:`Asset` keeps the file's bytes and the
files it refers to (an OBJ's ``.mtl`` and textures, a glTF's buffers and images), and maps each of
the file's vertices to the working vertex at the same place. :func:`asset_files` writes a copy of
the file with only the positions changed: every file vertex takes its working vertex's new
position (vertices merged for the working mesh, like both sides of a UV seam, move together) and
normals are recomputed where the file had them. Everything else is the file's own.

OBJ is rewritten line by line (``v`` and ``vn`` lines replaced, nothing else touched); GLB and
glTF have their POSITION and NORMAL accessors rewritten in place (``meshes.gltf``: textures,
extensions, skins and animations stay byte for byte); PLY and OFF, and glTF files that cannot be
rewritten in place (quantized or sparse positions), go through trimesh's reader and writer,
geometry by geometry, which keep vertex order, UVs, materials, textures and node names. STL has
no shared vertices or materials to keep.

Shapes: N the file's vertices (OBJ: its ``v`` lines; a scene: its geometries' vertices, in file
order), V working vertices.
"""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path, PurePosixPath
from urllib.parse import unquote

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from shapespace.meshes.gltf import encode, read_gltf, read_vec3, world_vertices, write_vec3
from shapespace.meshes.mesh import Asset, vertex_normals

log = logging.getLogger(__name__)

ASSET_SUFFIXES = (".obj", ".glb", ".gltf", ".ply", ".off")
#: a file and what it refers to past this many bytes is not kept (the working mesh still is)
MAX_ASSET_BYTES = 256 * 2**20
# working-frame distance (the frame's longest side is 1) under which a file vertex is the working
# vertex: the working vertices are the file's own coordinates, merged within 1e-9 of the extent
_MATCH_TOL = 1e-6


# -- what a file refers to ----------------------------------------------------------------------


def safe_name(name: str) -> str | None:
    """A relative name inside the file's folder, or None (absolute, '..', URLs: not followed)."""
    name = unquote(name.strip().replace("\\", "/"))
    p = PurePosixPath(name)
    if not name or p.is_absolute() or ".." in p.parts or ":" in name:
        return None
    return str(p)


def _obj_references(text: str, folder: Path) -> list[str]:
    """The ``.mtl`` files an OBJ names and the texture files those name (existing ones only)."""
    out: list[str] = []
    for line in text.splitlines():
        if line.startswith("mtllib"):
            name = safe_name(line[6:])
            if name and (folder / name).is_file():
                out.append(name)
    for mtl in list(out):
        for line in (folder / mtl).read_text("utf-8", errors="replace").splitlines():
            parts = line.split()
            # map_Kd [-options ...] file: the file name is the last token
            if parts and (parts[0].lower().startswith("map_") or parts[0].lower() in ("bump", "disp", "decal", "norm")):
                name = safe_name(parts[-1])
                if name and name not in out and (folder / name).is_file():
                    out.append(name)
    return out


def _gltf_references(blob: bytes, folder: Path) -> list[str]:
    doc = json.loads(blob)
    out = []
    for item in doc.get("buffers", []) + doc.get("images", []):
        uri = item.get("uri")
        if isinstance(uri, str) and not uri.startswith("data:"):
            name = safe_name(uri)
            if name and name not in out and (folder / name).is_file():
                out.append(name)
    return out


# -- the file's vertices --------------------------------------------------------------------------


def _obj_vertices(text: str) -> np.ndarray:
    """(N, 3) positions of an OBJ's ``v`` lines, in order."""
    rows = [ln.split()[1:4] for ln in text.splitlines() if ln.startswith("v ") or ln.startswith("v\t")]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def _load_scene(asset_files: dict[str, bytes], main: str) -> trimesh.Scene:
    """The main file as a trimesh scene (unprocessed), its references served from ``asset_files``."""
    resolver = _DictResolver(asset_files)
    loaded = trimesh.load(io.BytesIO(asset_files[main]), file_type=PurePosixPath(main).suffix[1:].lower(),
                          resolver=resolver, process=False)
    if isinstance(loaded, trimesh.Scene):
        return loaded
    scene = trimesh.Scene()
    scene.add_geometry(loaded, geom_name=PurePosixPath(main).stem, node_name=PurePosixPath(main).stem)
    return scene


class _DictResolver(trimesh.resolvers.Resolver):
    """trimesh's reader asks for referenced files by name: answer from memory."""

    def __init__(self, files: dict[str, bytes]):
        self.files = files

    def get(self, name: str) -> bytes:
        key = safe_name(name)
        if key is None or key not in self.files:
            raise KeyError(name)
        return self.files[key]

    def write(self, name, data):  # pragma: no cover - reading only
        raise NotImplementedError

    def namespaced(self, namespace):  # pragma: no cover - flat names only
        return self

    def keys(self):
        return self.files.keys()


def _scene_parts(scene: trimesh.Scene) -> list[tuple[str, np.ndarray]]:
    """(geometry name, (4, 4) transform of its first node) of each triangle geometry, file order."""
    first: dict[str, np.ndarray] = {}
    for node in scene.graph.nodes_geometry:
        transform, geom = scene.graph[node]
        first.setdefault(geom, np.asarray(transform, dtype=np.float64))
    return [(name, first.get(name, np.eye(4))) for name, g in scene.geometry.items()
            if isinstance(g, trimesh.Trimesh)]


def _scene_vertices(scene: trimesh.Scene) -> np.ndarray:
    parts = []
    for name, transform in _scene_parts(scene):
        v = np.asarray(scene.geometry[name].vertices, dtype=np.float64).reshape(-1, 3)
        parts.append(v @ transform[:3, :3].T + transform[:3, 3])
    return np.concatenate(parts) if parts else np.zeros((0, 3))


# -- reading ----------------------------------------------------------------------------------------


def read_asset(path: str | Path, working_vertices: np.ndarray, normalization) -> Asset | None:
    """The asset of the mesh file ``path`` whose working mesh has ``working_vertices`` (V, 3) under
    ``normalization`` (file frame -> working frame). None for formats with nothing to keep (STL),
    files past ``MAX_ASSET_BYTES`` with their references, or a file our reader of the format cannot
    re-read (logged: the working mesh is still used, exports are plain meshes)."""
    path = Path(path)
    if path.suffix.lower() not in ASSET_SUFFIXES:
        return None
    main = path.name
    blob = path.read_bytes()
    files = {main: blob}
    try:
        if path.suffix.lower() == ".obj":
            text = blob.decode("utf-8", errors="replace")
            refs = _obj_references(text, path.parent)
        elif path.suffix.lower() == ".gltf":
            refs = _gltf_references(blob, path.parent)
        else:
            refs = []
        total = len(blob) + sum((path.parent / r).stat().st_size for r in refs)
        if total > MAX_ASSET_BYTES:
            log.warning("%s: %d MiB with its references, more than the %d MiB kept: exports are plain meshes",
                        path, total >> 20, MAX_ASSET_BYTES >> 20)
            return None
        files.update({r: (path.parent / r).read_bytes() for r in refs})
        if path.suffix.lower() == ".obj":
            file_v = _obj_vertices(text)
        elif (g := read_gltf(files, main) if path.suffix.lower() in (".glb", ".gltf") else None) is not None:
            file_v = world_vertices(g)
        else:
            file_v = _scene_vertices(_load_scene(files, main))
    except Exception as e:  # a file trimesh read once but our second look cannot: keep the mesh only
        log.warning("%s: its materials and vertex order cannot be kept (%s): exports are plain meshes", path, e)
        return None
    return Asset(main, files, match_vertices(normalization.apply(file_v), working_vertices))


def match_vertices(file_vertices: np.ndarray, working_vertices: np.ndarray, tol: float = _MATCH_TOL) -> np.ndarray:
    """(N,) index of the working vertex (V, 3) at each file vertex (N, 3), both in the working
    frame; -1 where none lies within ``tol``."""
    if len(file_vertices) == 0:
        return np.zeros(0, dtype=np.int64)
    dist, idx = cKDTree(working_vertices).query(file_vertices, k=1)
    return np.where(dist <= tol, idx, -1).astype(np.int64)


# -- writing ----------------------------------------------------------------------------------------


def _fmt(x: np.ndarray) -> str:
    return " ".join(f"{c:.9g}" for c in x)


def _rewrite_obj(text: str, positions: np.ndarray) -> str:
    """The OBJ ``text`` with its ``v`` lines at ``positions`` (N, 3) (extra columns such as vertex
    colours kept) and its ``vn`` lines recomputed: each normal slot the area-weighted mean of the
    faces whose corners use it, in the new positions."""
    lines = text.splitlines(keepends=True)
    n_vn = sum(1 for ln in lines if ln.startswith("vn "))
    normals = np.zeros((n_vn, 3))
    if n_vn:
        nv = nvn = 0
        for ln in lines:
            if ln.startswith("v "):
                nv += 1
            elif ln.startswith("vn "):
                nvn += 1
            elif ln.startswith("f "):
                corners = []
                try:
                    for tok in ln.split()[1:]:
                        parts = tok.split("/")
                        vi = int(parts[0])
                        vi = vi - 1 if vi > 0 else nv + vi
                        ni = int(parts[2]) if len(parts) > 2 and parts[2] else 0
                        ni = ni - 1 if ni > 0 else (nvn + ni if ni < 0 else -1)
                        corners.append((vi, ni))
                except ValueError:  # a face the loader skipped too: it adds to no normal
                    continue
                for k in range(1, len(corners) - 1):
                    tri = (corners[0], corners[k], corners[k + 1])
                    if any(not 0 <= vi < len(positions) for vi, _ in tri):
                        continue
                    a, b, c = (positions[vi] for vi, _ in tri)
                    fn = np.cross(b - a, c - a)
                    for _, ni in tri:
                        if 0 <= ni < n_vn:
                            normals[ni] += fn
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    out, iv, ivn = [], 0, 0
    for ln in lines:
        if (ln.startswith("v ") or ln.startswith("v\t")) and iv < len(positions):
            extra = ln.split()[4:]
            end = "\r\n" if ln.endswith("\r\n") else "\n"
            out.append("v " + _fmt(positions[iv]) + (" " + " ".join(extra) if extra else "") + end)
            iv += 1
        elif ln.startswith("vn "):
            if np.any(normals[ivn]):
                end = "\r\n" if ln.endswith("\r\n") else "\n"
                out.append("vn " + _fmt(normals[ivn]) + end)
            else:  # a slot no face uses: left as the artist wrote it
                out.append(ln)
            ivn += 1
        else:
            out.append(ln)
    return "".join(out)


def _file_positions(asset: Asset, original: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N, 3): the file's vertices at the working vertices' new places (``vertices`` (V, 3), file
    frame); vertices with no working vertex keep their ``original`` (N, 3) place."""
    out = np.array(original, dtype=np.float64, copy=True)
    hit = asset.vertex_map >= 0
    out[hit] = np.asarray(vertices, dtype=np.float64)[asset.vertex_map[hit]]
    return out


def asset_files(asset: Asset, vertices: np.ndarray, faces: np.ndarray, main: str | None = None) -> dict[str, bytes]:
    """The asset with its positions moved: ``vertices`` (V, 3) are the working mesh's new vertices
    in the file's frame, ``faces`` (F, 3) the working faces (for normals of glTF/PLY files that
    had them, computed on the welded mesh so seams do not show). Returns name -> bytes: the mesh
    file under ``main`` (default: its own name) first, then its references unchanged."""
    main_out = main or asset.main
    refs = {k: b for k, b in asset.files.items() if k != asset.main}
    if asset.suffix == ".obj":
        text = asset.files[asset.main].decode("utf-8", errors="replace")
        pos = _file_positions(asset, _obj_vertices(text), vertices)
        return {main_out: _rewrite_obj(text, pos).encode("utf-8"), **refs}
    welded_n = vertex_normals(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64))
    g = read_gltf(asset.files, asset.main) if asset.suffix in (".glb", ".gltf") else None
    if g is not None:
        return _rewrite_gltf(asset, g, vertices, welded_n, main_out)
    scene = _load_scene(asset.files, asset.main)
    pos = _file_positions(asset, _scene_vertices(scene), vertices)
    start = 0
    for name, transform in _scene_parts(scene):
        g = scene.geometry[name]
        n = len(g.vertices)
        had_normals = "vertex_normals" in g._cache.cache
        inv = np.linalg.inv(transform)
        local = pos[start:start + n] @ inv[:3, :3].T + inv[:3, 3]
        m = asset.vertex_map[start:start + n]
        normals = np.asarray(g.vertex_normals, dtype=np.float64).copy() if had_normals else None
        g.vertices = local
        if normals is not None:
            # the welded mesh's normal where the vertex is one of its own, in the node's frame
            normals[m >= 0] = _to_local(welded_n[m[m >= 0]], transform)
            g.vertex_normals = normals
        start += n
    fmt = asset.suffix[1:]
    if fmt == "gltf":
        # one self-contained file: buffers and images embedded (no second name to rename into place)
        blob = next(iter(scene.export(file_type="gltf", embed_buffers=True).values()))
        return {main_out: blob if isinstance(blob, bytes) else blob.encode("utf-8")}
    blob = scene.export(file_type=fmt, include_normals=True) if fmt == "glb" else scene.export(file_type=fmt)
    return {main_out: blob if isinstance(blob, bytes) else blob.encode("utf-8"), **refs}


def _to_local(normals: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """World-frame unit normals (K, 3) in a node's frame: normals map by the inverse transpose,
    so world -> local is ``n @ A`` for the node's linear part A; renormalized."""
    nl = normals @ transform[:3, :3]
    return nl / np.maximum(np.linalg.norm(nl, axis=1, keepdims=True), 1e-300)


def _rewrite_gltf(asset: Asset, g, vertices: np.ndarray, welded_n: np.ndarray, main_out: str) -> dict[str, bytes]:
    """A glTF/GLB with its POSITION (and NORMAL) accessors rewritten in place (``meshes.gltf``)."""
    pos = _file_positions(asset, world_vertices(g), vertices)
    start = 0
    for acc, transform, normal_accs in g.parts:
        n = g.doc["accessors"][acc]["count"]
        inv = np.linalg.inv(transform)
        write_vec3(g, acc, pos[start:start + n] @ inv[:3, :3].T + inv[:3, 3], bounds=True)
        m = asset.vertex_map[start:start + n]
        for na in normal_accs:
            if g.doc["accessors"][na]["count"] != n:
                continue
            normals = read_vec3(g, na)
            normals[m >= 0] = _to_local(welded_n[m[m >= 0]], transform)
            write_vec3(g, na, normals)
        start += n
    out = encode(g, main_out)
    buffers = {b.get("uri") for b in g.doc.get("buffers", [])}
    # the images (and other references) stay shared; the buffers are this frame's own
    return {**out, **{k: b for k, b in asset.files.items() if k != asset.main and k not in buffers}}


# -- storing in a space ---------------------------------------------------------------------------


def asset_arrays(asset: Asset, prefix: str) -> tuple[dict[str, np.ndarray], dict]:
    """Arrays (uint8 bytes of each file, the vertex map) and a JSON record of the file names, to
    store an asset without pickle; ``asset_from_arrays`` reads them back."""
    names = list(asset.files)
    arrays = {f"{prefix}_file{k}": np.frombuffer(asset.files[n], dtype=np.uint8) for k, n in enumerate(names)}
    arrays[f"{prefix}_map"] = asset.vertex_map.astype(np.int64)
    return arrays, {"main": asset.main, "files": names}


def asset_from_arrays(arrays, prefix: str, record: dict) -> Asset:
    files = {n: np.asarray(arrays[f"{prefix}_file{k}"], dtype=np.uint8).tobytes()
             for k, n in enumerate(record["files"])}
    return Asset(str(record["main"]), files, np.asarray(arrays[f"{prefix}_map"], dtype=np.int64))


__all__ = ["ASSET_SUFFIXES", "Asset", "MAX_ASSET_BYTES", "asset_arrays", "asset_files", "asset_from_arrays",
           "match_vertices", "read_asset", "safe_name"]
