"""GLB files made to cost a glTF reader: scene graphs of many nested nodes drawing one
tetrahedron. The tests of the mesh loader's scene-graph bounds (``tests/test_reliability.py``,
``tests/test_explorer_security.py``) and ``benchmarks/bench_gltf_scene.py`` share them."""

from __future__ import annotations

import json
import struct

import numpy as np


def tetrahedron_glb(nodes: list[dict], roots: list[int]) -> bytes:
    """A binary glTF whose scene holds ``nodes`` (glTF node objects: ``children``, a
    ``translation``, ``"mesh": 0`` where the node draws) under ``roots``; mesh 0 is one
    tetrahedron, its positions and indices in the file's binary chunk."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]], np.uint32)
    blob = v.tobytes() + f.tobytes()
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": roots}], "nodes": nodes,
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
           "buffers": [{"byteLength": len(blob)}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                           {"buffer": 0, "byteOffset": 48, "byteLength": 48}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0],
                          "max": [1, 1, 1]}, {"bufferView": 1, "componentType": 5125, "count": 12, "type": "SCALAR"}]}
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    return (struct.pack("<III", 0x46546C67, 2, 28 + len(js) + len(blob)) + struct.pack("<II", len(js), 0x4E4F534A)
            + js + struct.pack("<II", len(blob), 0x004E4942) + blob)


def chain_glb(n: int) -> bytes:
    """A GLB of one tetrahedron drawn by the last of ``n`` nodes, each the child of the one before."""
    nodes = [{"translation": [0.001, 0, 0], "children": [i + 1]} for i in range(n - 1)] + [{"mesh": 0}]
    return tetrahedron_glb(nodes, [0])
