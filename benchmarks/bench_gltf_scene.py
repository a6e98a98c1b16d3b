"""What a glTF's scene graph costs the mesh loader, and why ``meshes.gltf.scene_graph_problem``
bounds it: trimesh's load (its transform lookups) of GLBs whose nodes nest, against our check
of the same JSON. Prints seconds per file; the limits are ``MAX_NODES``, ``MAX_DEPTH`` and
``MAX_DRAWN_DEPTH2`` (the sum over nodes drawing a mesh of their depth squared).

    python benchmarks/bench_gltf_scene.py
"""

from __future__ import annotations

import time

import trimesh

from shapespace.meshes.gltf import MAX_DRAWN_DEPTH2, glb_document, scene_graph_problem
from shapespace.testing.gltf import tetrahedron_glb


def glb(chains: int, depth: int, drawn: str) -> bytes:
    """``chains`` chains of ``depth`` nodes each; ``drawn``: "last" (the chain's last node draws
    a tetrahedron) or "all" (every node does)."""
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
    return tetrahedron_glb(nodes, roots)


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
