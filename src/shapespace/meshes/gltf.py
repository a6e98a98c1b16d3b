"""glTF 2.0 files (GLB or .gltf) rewritten in place: new vertex positions and normals, every
other byte the file's own.

A deformed copy of a user's glTF needs nothing but its POSITION (and NORMAL) accessors changed.
Going through a general reader and writer would re-encode textures (a JPEG becomes a PNG), drop
extensions, skins and animations it does not know, and reorder buffers. Here the JSON and the
binary buffers are parsed just enough to find each triangle primitive's POSITION accessor and
the world transform of the first node that draws it, and the new values are written into the
same bytes. Files this cannot rewrite exactly (non-float or sparse positions, quantized meshes,
buffers that are neither in the GLB nor in the given files) report ``None`` from
:func:`read_gltf`, and the caller falls back to a general writer.

Shapes: N the file's vertices: the POSITION accessors drawn as triangles, in accessor order,
each once (an accessor several primitives share is one set of vertices).
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass
from pathlib import PurePosixPath

import numpy as np

_FLOAT = 5126
_GLB_MAGIC, _JSON, _BIN = 0x46546C67, 0x4E4F534A, 0x004E4942


@dataclass
class GltfFile:
    """A parsed glTF: ``doc`` its JSON, ``buffers`` each buffer's bytes (mutable copies),
    ``parts`` (accessor index, (4, 4) world transform, NORMAL accessor indices) per drawn POSITION
    accessor in accessor order, ``glb`` whether it came as GLB."""

    doc: dict
    buffers: list[bytearray]
    parts: list[tuple[int, np.ndarray, list[int]]]
    glb: bool


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T  # glTF is column-major
    t = np.eye(4)
    t[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    x, y, z, w = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
    r = np.eye(4)
    r[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    s = np.diag([*node.get("scale", [1.0, 1.0, 1.0]), 1.0])
    return t @ r @ s


def _split_glb(blob: bytes) -> tuple[dict, bytes | None]:
    magic, version, total = struct.unpack_from("<III", blob, 0)
    if magic != _GLB_MAGIC or version != 2:
        raise ValueError("not a glTF 2.0 binary")
    off, doc, binary = 12, None, None
    while off + 8 <= min(total, len(blob)):
        n, kind = struct.unpack_from("<II", blob, off)
        chunk = blob[off + 8:off + 8 + n]
        if kind == _JSON and doc is None:
            doc = json.loads(chunk)
        elif kind == _BIN and binary is None:
            binary = bytes(chunk)
        off += 8 + n + ((-n) % 4)
    if doc is None:
        raise ValueError("no JSON chunk")
    return doc, binary


#: bounds of a glTF scene graph checked before any reader builds it. trimesh's transform
#: lookup of a node drawing a mesh costs about its depth squared, while real files nest a few
#: dozen deep (benchmarks/bench_gltf_scene.py prints the load times)
MAX_NODES = 10_000
MAX_DEPTH = 64
MAX_DRAWN_DEPTH2 = 200_000  # the sum of depth^2 over the nodes that draw a mesh


def scene_graph_problem(doc: object) -> str | None:
    """What makes a glTF document's node graph unsafe to load ("nodes nest 800 deep, at most
    64"), or None: too many nodes, too deep, a cycle, a node with two parents or a child index
    that does not exist. Walked iteratively, each node once."""
    if not isinstance(doc, dict):
        return "not a glTF document"
    nodes = doc.get("nodes", [])
    if not isinstance(nodes, list):
        return "nodes is not a list"
    if len(nodes) > MAX_NODES:
        return f"{len(nodes)} scene nodes, at most {MAX_NODES}"
    parent: dict[int, int] = {}
    for i, node in enumerate(nodes):
        children = node.get("children", []) if isinstance(node, dict) else None
        if not isinstance(children, list):
            return f"node {i} is malformed"
        for c in children:
            if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < len(nodes):
                return f"node {i} has a child {c!r} that does not exist"
            if c in parent or c == i:
                return f"node {c} has two parents or is its own child (a node graph must be a tree)"
            parent[c] = i
    depth = [0] * len(nodes)
    for i in range(len(nodes)):  # each node's depth by its parent chain, memoised
        chain, j = [], i
        while j in parent and depth[j] == 0 and len(chain) <= MAX_DEPTH:
            chain.append(j)
            j = parent[j]
            if j == i:
                return "the node graph has a cycle"
        base = depth[j]
        for k in reversed(chain):
            base += 1
            depth[k] = base
        if len(chain) > MAX_DEPTH or base > MAX_DEPTH:
            return f"scene nodes nest more than {MAX_DEPTH} deep"
    cost = sum((depth[i] + 1) ** 2 for i, node in enumerate(nodes) if "mesh" in node)
    if cost > MAX_DRAWN_DEPTH2:
        return (f"its {sum('mesh' in n for n in nodes)} nodes drawing meshes nest too deep to load quickly "
                f"(sum of depth^2 {cost}, at most {MAX_DRAWN_DEPTH2})")
    return None


def glb_document(head: bytes) -> dict:
    """The JSON document of a GLB file from its first bytes (the header and the JSON chunk);
    ValueError if they are not a glTF 2.0 binary's."""
    if len(head) < 20:
        raise ValueError("not a glTF 2.0 binary")
    magic, version, _ = struct.unpack_from("<III", head, 0)
    n, kind = struct.unpack_from("<II", head, 12)
    if magic != _GLB_MAGIC or version != 2 or kind != _JSON or len(head) < 20 + n:
        raise ValueError("not a glTF 2.0 binary")
    return json.loads(head[20:20 + n])


def read_gltf(files: dict[str, bytes], main: str) -> GltfFile | None:
    """Parse ``files[main]`` (GLB or .gltf; external buffers looked up in ``files`` by name);
    None where an exact in-place rewrite is not possible (see the module docstring)."""
    glb = PurePosixPath(main).suffix.lower() == ".glb"
    if glb:
        doc, binary = _split_glb(files[main])
    else:
        doc, binary = json.loads(files[main]), None
    if doc.get("extensionsRequired"):
        return None  # compressed or quantized geometry: not plain float positions
    buffers: list[bytearray] = []
    for k, b in enumerate(doc.get("buffers", [])):
        uri = b.get("uri")
        if uri is None:
            if not glb or k != 0 or binary is None:
                return None
            buffers.append(bytearray(binary))
        elif uri.startswith("data:"):
            buffers.append(bytearray(base64.b64decode(uri.split(",", 1)[1])))
        elif uri in files:
            buffers.append(bytearray(files[uri]))
        else:
            return None
    acc = doc.get("accessors", [])
    first: dict[int, np.ndarray] = {}
    normals: dict[int, list[int]] = {}

    def visit(i: int, parent: np.ndarray, depth: int) -> None:
        if depth > MAX_DEPTH:  # a cycle or an absurd hierarchy
            raise ValueError("node hierarchy too deep")
        node = doc["nodes"][i]
        m = parent @ _node_matrix(node)
        if "mesh" in node:
            for prim in doc["meshes"][node["mesh"]].get("primitives", []):
                if prim.get("mode", 4) != 4 or "POSITION" not in prim.get("attributes", {}):
                    continue
                p = prim["attributes"]["POSITION"]
                first.setdefault(p, m)
                if "NORMAL" in prim["attributes"]:
                    normals.setdefault(p, [])
                    if prim["attributes"]["NORMAL"] not in normals[p]:
                        normals[p].append(prim["attributes"]["NORMAL"])
        for c in node.get("children", []):
            visit(c, m, depth + 1)

    scenes = doc.get("scenes", [])
    roots = scenes[doc.get("scene", 0)].get("nodes", []) if scenes else []
    for r in roots:
        visit(r, np.eye(4), 0)
    for p in list(first) + [n for ns in normals.values() for n in ns]:
        a = acc[p]
        if a.get("componentType") != _FLOAT or a.get("type") != "VEC3" or "sparse" in a or "bufferView" not in a:
            return None
    parts = [(p, first[p], normals.get(p, [])) for p in sorted(first)]
    return GltfFile(doc, buffers, parts, glb)


def _view(g: GltfFile, accessor: int) -> tuple[bytearray, int, int, int]:
    a = g.doc["accessors"][accessor]
    bv = g.doc["bufferViews"][a["bufferView"]]
    stride = bv.get("byteStride") or 12
    return g.buffers[bv["buffer"]], bv.get("byteOffset", 0) + a.get("byteOffset", 0), stride, a["count"]


def read_vec3(g: GltfFile, accessor: int) -> np.ndarray:
    """(count, 3) float64 values of a float VEC3 accessor."""
    buf, off, stride, n = _view(g, accessor)
    if n == 0:
        return np.zeros((0, 3))
    raw = np.ndarray((n, 3), dtype="<f4", buffer=bytes(buf), offset=off, strides=(stride, 4))
    return raw.astype(np.float64)


def write_vec3(g: GltfFile, accessor: int, values: np.ndarray, bounds: bool = False) -> None:
    buf, off, stride, n = _view(g, accessor)
    v = np.asarray(values, dtype="<f4").reshape(n, 3)
    view = np.ndarray((n, 3), dtype="<f4", buffer=buf, offset=off, strides=(stride, 4))
    view[:] = v
    if bounds and n:
        a = g.doc["accessors"][accessor]
        a["min"], a["max"] = v.min(0).astype(float).tolist(), v.max(0).astype(float).tolist()


def world_vertices(g: GltfFile) -> np.ndarray:
    """(N, 3) the file's vertices placed by their first node (the file's frame)."""
    parts = [read_vec3(g, p) @ m[:3, :3].T + m[:3, 3] for p, m, _ in g.parts]
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def encode(g: GltfFile, main: str) -> dict[str, bytes]:
    """The file's bytes with its buffers as they are now: a GLB, or a .gltf under ``main`` whose
    external buffers are written beside it as ``<main stem>_<k>.bin`` (its images stay shared)."""
    doc = json.loads(json.dumps(g.doc))  # the caller's document is left as it was
    if g.glb:
        for k, b in enumerate(doc.get("buffers", [])):
            if b.get("uri", "").startswith("data:"):
                b["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(g.buffers[k])).decode()
        js = json.dumps(doc, separators=(",", ":")).encode()
        js += b" " * ((-len(js)) % 4)
        out = bytes(g.buffers[0]) if doc.get("buffers") and "uri" not in doc["buffers"][0] else b""
        out += b"\0" * ((-len(out)) % 4)
        total = 12 + 8 + len(js) + (8 + len(out) if out else 0)
        blob = struct.pack("<III", _GLB_MAGIC, 2, total) + struct.pack("<II", len(js), _JSON) + js
        if out:
            blob += struct.pack("<II", len(out), _BIN) + out
        return {main: blob}
    files: dict[str, bytes] = {}
    stem = PurePosixPath(main).stem
    for k, b in enumerate(doc.get("buffers", [])):
        if b.get("uri", "").startswith("data:"):
            b["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(g.buffers[k])).decode()
        else:
            b["uri"] = f"{stem}_{k}.bin"
            files[b["uri"]] = bytes(g.buffers[k])
    return {main: json.dumps(doc, indent=1).encode(), **files}


__all__ = ["GltfFile", "encode", "read_gltf", "read_vec3", "world_vertices", "write_vec3"]
