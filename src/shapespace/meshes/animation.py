"""Animated meshes as one glTF 2.0 binary (GLB) file that any glTF viewer plays.

A walk shows, frame after frame, one deformed mesh, or two fading into each other around a
switch. glTF has no per-frame vertex arrays of varying topology, so the file is a flipbook:
one node per (frame, mesh) with its own positions and normals, the faces of each distinct
mesh stored once, and a single animation that shows each node during its frame only (a STEP
scale channel: 1 in its frame, 0 outside). A node's opacity is its material's base-colour alpha
(``alphaMode`` BLEND below 1), so a cross-fade plays in viewers that are not ours: three.js's
GLTFLoader, Blender, model-viewer.

Shapes: V vertices, F faces of a mesh; a frame is a list of layers (vertices (V, 3), face-set
key, opacity).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Hashable, Sequence

import numpy as np

#: one mesh shown in a frame: (vertices (V, 3), key of its faces in ``faces``, opacity in (0, 1])
AnimationLayer = tuple[np.ndarray, Hashable, float]

_FLOAT, _UINT = 5126, 5125  # glTF component types
_ARRAY, _ELEMENTS = 34962, 34963  # buffer view targets


def _normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (V, 3), unit length (0 for isolated vertices)."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for c in range(3):
        np.add.at(n, f[:, c], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


class _Buffer:
    """The GLB's binary chunk, its buffer views and accessors."""

    def __init__(self):
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, component: int, kind: str, target: int | None = None,
            bounds: bool = False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(data)) % 4
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        acc = {"bufferView": len(self.views) - 1, "componentType": component,
               "count": int(array.shape[0]), "type": kind}
        if bounds:
            a = array.reshape(len(array), -1)
            acc["min"], acc["max"] = a.min(0).tolist(), a.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def flipbook_glb(frames: Sequence[Sequence[AnimationLayer]], faces: dict[Hashable, np.ndarray], fps: float = 30.0,
                 color: Sequence[float] = (0.75, 0.78, 0.85), names: dict[Hashable, str] | None = None) -> bytes:
    """The GLB bytes of an animation of ``len(frames)`` frames at ``fps``: frame t shows its
    layers (vertices (V, 3) float, faces key, opacity), the faces (F, 3) of each key looked up
    in ``faces``. ``names``: a node name prefix per faces key (default: the key)."""
    if not frames or any(not layers for layers in frames):
        raise ValueError("every frame needs at least one mesh")
    buf = _Buffer()
    index_of = {k: buf.add(np.asarray(f, dtype=np.uint32).reshape(-1), _UINT, "SCALAR", _ELEMENTS)
                for k, f in faces.items()}
    materials: list[dict] = []
    material_of: dict[int, int] = {}
    nodes, channels, samplers = [], [], []
    times = np.arange(len(frames) + 1, dtype=np.float32) / float(fps)
    for t, layers in enumerate(frames):
        for v, key, opacity in layers:
            v = np.asarray(v, dtype=np.float32).reshape(-1, 3)
            alpha = int(round(255 * min(max(float(opacity), 0.0), 1.0)))
            if alpha not in material_of:
                material_of[alpha] = len(materials)
                m = {"pbrMetallicRoughness": {"baseColorFactor": [*map(float, color), alpha / 255],
                                              "metallicFactor": 0.0, "roughnessFactor": 0.8},
                     "doubleSided": True}
                if alpha < 255:
                    m["alphaMode"] = "BLEND"
                materials.append(m)
            pos = buf.add(v, _FLOAT, "VEC3", _ARRAY, bounds=True)
            nrm = buf.add(_normals(v.astype(np.float64), np.asarray(faces[key])).astype(np.float32), _FLOAT, "VEC3", _ARRAY)
            mesh = {"primitives": [{"attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": index_of[key],
                                    "material": material_of[alpha]}]}
            node = len(nodes)
            # hidden outside its frame; a viewer without animation shows the first frame
            nodes.append({"name": f"{(names or {}).get(key, key)}_frame{t:04d}", "mesh": node,
                          "scale": [1.0, 1.0, 1.0] if t == 0 else [0.0, 0.0, 0.0], "_mesh": mesh})
            if len(frames) > 1:
                key_t = np.array([0.0, times[t], times[t + 1]] if t > 0 else [0.0, times[1]], dtype=np.float32)
                vals = np.zeros((len(key_t), 3), dtype=np.float32)
                vals[-2 if t > 0 else 0] = 1.0
                if t == len(frames) - 1:
                    vals[-1] = 1.0  # the last frame stays after the clip's end
                inp = buf.add(key_t, _FLOAT, "SCALAR", bounds=True)
                out = buf.add(vals, _FLOAT, "VEC3")
                samplers.append({"input": inp, "output": out, "interpolation": "STEP"})
                channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": "scale"}})
    meshes = [n.pop("_mesh") for n in nodes]
    doc = {"asset": {"version": "2.0", "generator": "shapespace"}, "scene": 0,
           "scenes": [{"nodes": list(range(len(nodes)))}], "nodes": nodes, "meshes": meshes,
           "materials": materials, "accessors": buf.accessors, "bufferViews": buf.views,
           "buffers": [{"byteLength": buf.size}]}
    if channels:
        doc["animations"] = [{"name": "walk", "channels": channels, "samplers": samplers}]
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)
    binary = b"".join(buf.chunks)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(js), 0x4E4F534A) + js
            + struct.pack("<II", len(binary), 0x004E4942) + binary)


def read_glb_json(blob: bytes) -> dict:
    """The JSON chunk of GLB bytes (for checks and tests)."""
    magic, version, total = struct.unpack_from("<III", blob, 0)
    if magic != 0x46546C67 or version != 2 or total != len(blob):
        raise ValueError("not a glTF 2.0 binary")
    n, kind = struct.unpack_from("<II", blob, 12)
    if kind != 0x4E4F534A:
        raise ValueError("the first GLB chunk is not JSON")
    return json.loads(blob[20:20 + n])


__all__ = ["AnimationLayer", "flipbook_glb", "read_glb_json"]
