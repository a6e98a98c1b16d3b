"""A mesh file turned into the working frame's axes (y up, -z forward), all else its own.

``select`` copies the meshes it chose into one folder for a later ``build``; where they came in
other orientations (``PATH:AXIS`` inputs, ``--up`` / ``--forward``), the copies are written
turned, so that folder is read with no flags. The axes' turn (``mesh.axes_rotation``) is a
signed permutation, so it is made exactly: a file's units, position and every number are kept,
only moved between axes (and negated).

- OBJ: the three numbers of each ``v`` and ``vn`` line are swapped (and their signs flipped) as
  text, every digit kept; every other line byte for byte (``mtllib``, UVs, groups, faces).
- GLB and glTF: each scene's root nodes are hung under one new node holding the turn; buffers,
  textures, extensions byte for byte.
- PLY, OFF, STL (and a glTF whose scenes share nodes): the loaded mesh's positions, turned,
  written back through ``meshes.asset`` (PLY: vertex order, UVs, colours kept) or as a plain
  mesh of the same format (STL, OFF, such a glTF).
"""

from __future__ import annotations

import json
import logging
import os
import struct
from pathlib import Path

import numpy as np

from shapespace.meshes.asset import asset_files
from shapespace.meshes.gltf import scene_graph_problem
from shapespace.meshes.io import load_mesh, mesh_bytes
from shapespace.meshes.mesh import axes_rotation

__all__ = ["oriented_bytes"]

log = logging.getLogger(__name__)

_GLB_MAGIC, _JSON = 0x46546C67, 0x4E4F534A


def oriented_bytes(path: str | os.PathLike, up: str = "y", forward: str = "-z") -> bytes:
    """The bytes of the mesh file ``path`` (of up axis ``up``, facing ``forward``) with its
    geometry turned to the working frame's axes, units and position kept: loading them with
    the default axes gives the working mesh that loading ``path`` with ``up``/``forward`` gives.
    A file already in those axes comes back as it is. InputError (naming the file) where the
    file cannot be read."""
    rot = axes_rotation(up, forward)
    p = Path(path)
    blob = p.read_bytes()
    if np.array_equal(rot, np.eye(3)):
        return blob
    suffix = p.suffix.lower()
    if suffix == ".obj":
        return _turn_obj(blob, rot)
    if suffix in (".glb", ".gltf"):
        try:
            out = _turn_gltf(blob, rot, suffix == ".glb")
        except (ValueError, KeyError, TypeError, AttributeError, struct.error):
            out = None  # not one this can edit: the general path reads it (or names the problem)
        if out is not None:
            return out
    return _turn_loaded(p, up, forward)


def _negated(token: str) -> str:
    if token.startswith("-"):
        return token[1:]
    return "-" + (token[1:] if token.startswith("+") else token)


def _turn_obj(blob: bytes, rot: np.ndarray) -> bytes:
    perm = np.argmax(np.abs(rot), axis=1)
    flip = rot[np.arange(3), perm] < 0
    text = blob.decode("utf-8", errors="surrogateescape")  # any bytes come back as they were
    lines = text.splitlines(keepends=True)
    for i, ln in enumerate(lines):
        tok = ln.split()
        if len(tok) < 4 or tok[0] not in ("v", "vn"):
            continue
        xyz = tok[1:4]
        new = [_negated(xyz[perm[k]]) if flip[k] else xyz[perm[k]] for k in range(3)]
        body = ln.rstrip("\r\n")
        lines[i] = " ".join([tok[0], *new, *tok[4:]]) + ln[len(body):]
    return "".join(lines).encode("utf-8", errors="surrogateescape")


def _turn_gltf(blob: bytes, rot: np.ndarray, glb: bool) -> bytes | None:
    """The glTF with each scene's roots under a new node turning them; None where that would
    not load as the same scene (no scenes, roots shared between scenes, past the graph's bounds)."""
    chunks = _glb_chunks(blob) if glb else None
    doc = json.loads(chunks[0][1] if chunks else blob)
    scenes = doc.get("scenes")
    if not isinstance(scenes, list) or not scenes or not all(isinstance(s, dict) for s in scenes):
        return None
    roots = [list(s.get("nodes", [])) for s in scenes]
    flat = [r for rs in roots for r in rs]
    if len(set(flat)) != len(flat):  # one new node per scene would give a shared root two parents
        return None
    m = np.eye(4)
    m[:3, :3] = rot
    nodes = doc.setdefault("nodes", [])
    for s, rs in zip(scenes, roots):
        nodes.append({"name": "shapespace_orientation", "matrix": (m.T.ravel() + 0.0).tolist(), "children": rs})
        s["nodes"] = [len(nodes) - 1]
    if scene_graph_problem(doc) is not None:
        return None
    if not glb:
        return json.dumps(doc, indent=1).encode()
    js = json.dumps(doc, separators=(",", ":")).encode()
    chunks[0] = (_JSON, js + b" " * ((-len(js)) % 4))
    out = b"".join(struct.pack("<II", len(data), kind) + data + b"\0" * ((-len(data)) % 4) for kind, data in chunks)
    return struct.pack("<III", _GLB_MAGIC, 2, 12 + len(out)) + out


def _glb_chunks(blob: bytes) -> list[tuple[int, bytes]]:
    """A GLB's chunks (kind, bytes) in order, the JSON chunk first (ValueError otherwise)."""
    magic, version, total = struct.unpack_from("<III", blob, 0)
    if magic != _GLB_MAGIC or version != 2:
        raise ValueError("not a glTF 2.0 binary")
    off, chunks = 12, []
    while off + 8 <= min(total, len(blob)):
        n, kind = struct.unpack_from("<II", blob, off)
        chunks.append((kind, bytes(blob[off + 8:off + 8 + n])))
        off += 8 + n + ((-n) % 4)
    if not chunks or chunks[0][0] != _JSON:
        raise ValueError("no JSON chunk first")
    return chunks


def _turn_loaded(p: Path, up: str, forward: str) -> bytes:
    mesh = load_mesh(p, up=up, forward=forward)
    norm = mesh.normalization
    turned = (mesh.vertices + norm.offset) / norm.scale  # the file's vertices, turned: R @ x
    if mesh.asset is not None and p.suffix.lower() != ".gltf":
        try:
            return asset_files(mesh.asset, turned, mesh.faces)[mesh.asset.main]
        except Exception as e:  # a format trimesh reads as a scene but cannot write as one (OFF)
            log.info("%s: written as a plain mesh (%s)", p, e)
    return mesh_bytes(turned, mesh.faces, p.suffix.lower().lstrip("."), source=p)  # one self-contained file
