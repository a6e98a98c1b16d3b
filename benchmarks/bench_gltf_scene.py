"""What a glTF's scene graph costs the mesh loader, and why ``meshes.gltf.scene_graph_problem``
bounds it: trimesh's load (its transform lookups) of GLBs whose nodes nest, against our check
of the same JSON. Prints seconds per file; the limits are ``MAX_NODES``, ``MAX_DEPTH`` and
``MAX_DRAWN_DEPTH2`` (the sum over nodes drawing a mesh of their depth squared).

    python benchmarks/bench_gltf_scene.py
"""

from __future__ import annotations

import json
import struct
import time

import numpy as np
import trimesh

from shapespace.meshes.gltf import MAX_DRAWN_DEPTH2, glb_document, scene_graph_problem


def glb(chains: int, depth: int, drawn: str) -> bytes:
    """``chains`` chains of ``depth`` nodes each; ``drawn``: "last" (the chain's last node draws
    a tetrahedron) or "all" (every node does)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]], np.uint32)
    blob = v.tobytes() + f.tobytes()
    nodes, roots = [], []
    for _ in range(chains):
        roots.append(len(nodes))
        for i in range(depth):
            node = {"translation": [0.001, 0, 0]}
            if i < depth - 1:
                node["children"] = [len(nodes) + 1]
            if drawn == "all" or i == depth - 1:
                node["mesh"] = 0
            nodes.append(node)
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": roots}], "nodes": nodes,
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
           "buffers": [{"byteLength": len(blob)}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48}, {"buffer": 0, "byteOffset": 48, "byteLength": 48}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0],
                          "max": [1, 1, 1]}, {"bufferView": 1, "componentType": 5125, "count": 12, "type": "SCALAR"}]}
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    return (struct.pack("<III", 0x46546C67, 2, 28 + len(js) + len(blob)) + struct.pack("<II", len(js), 0x4E4F534A)
            + js + struct.pack("<II", len(blob), 0x004E4942) + blob)


def trimesh_load(blob: bytes) -> float:
    """Seconds to load the GLB and place every drawn node (what meshes.io does after the check)."""
    t = time.perf_counter()
    scene = trimesh.load(trimesh.util.wrap_as_stream(blob), file_type="glb", process=False)
    for node in scene.graph.nodes_geometry:
        scene.graph[node]
    return time.perf_counter() - t


def main() -> None:
    cases = [(1, 64, "last"), (1, 128, "last"), (1, 256, "last"), (30, 64, "all"), (1000, 10, "all"),
             (5000, 1, "all")]
    for chains, depth, drawn in cases:
        blob = glb(chains, depth, drawn)
        t = time.perf_counter()
        problem = scene_graph_problem(glb_document(blob))
        check = time.perf_counter() - t
        drawn_n = chains * (depth if drawn == "all" else 1)
        cost = chains * (sum((d + 1) ** 2 for d in range(depth)) if drawn == "all" else depth ** 2)
        print(f"{chains} x {depth} nodes, {drawn_n} drawn (depth^2 sum {cost}, limit {MAX_DRAWN_DEPTH2}): "
              f"trimesh {trimesh_load(blob):.3f} s; our check {1000 * check:.2f} ms: "
              f"{'refused (' + problem + ')' if problem else 'loads'}")
    blob = glb(1, 5000, "last")
    t = time.perf_counter()
    problem = scene_graph_problem(glb_document(blob))
    print(f"1 x 5000 nodes ({len(blob) // 1024} KB): our check {1000 * (time.perf_counter() - t):.2f} ms: {problem} "
          "(trimesh not run: minutes)")


if __name__ == "__main__":
    main()
