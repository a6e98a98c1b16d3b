"""Checking a ``.space``'s arrays when it is opened: every array's shape, index range and
finiteness against the manifest (whose own fields ``Manifest.parse`` checked, and whose stage
files ``SpaceDir.check_finished`` checked against their hashes). A damaged, truncated or
tampered space is an InputError naming the file and what is wrong, never an IndexError later on.

Shapes: n landmarks, E edges, K+1 polyline nodes, V FEM nodes, N generator points, S latent shape.
"""

from __future__ import annotations

import numpy as np

from shapespace.space.storage.directory import SpaceDir
from shapespace.space.storage.manifest import Manifest, need


def _finite(a: np.ndarray, f: object, what: str) -> None:
    need(np.isfinite(a).all(), f, f"{what} has non-finite values")


def _shape(a: np.ndarray, want: tuple, f: object, what: str) -> None:
    ok = a.ndim == len(want) and all(w is None or s == w for s, w in zip(a.shape, want))
    need(ok, f, f"{what} has shape {a.shape}, expected {tuple('*' if w is None else w for w in want)}")


def _indices(a: np.ndarray, n: int, f: object, what: str) -> None:
    need(a.dtype.kind in "iu" and (a.size == 0 or (a.min() >= 0 and a.max() < n)), f,
         f"{what} holds indices outside 0..{n - 1}")


def check_arrays(man: Manifest, directory: SpaceDir, arrays: dict[str, dict[str, np.ndarray]]) -> None:
    """Shapes, index ranges and finiteness of the loaded stage arrays against the manifest."""
    lms, g = man.landmarks, man.generator
    n, S, N = len(lms), g.latent_shape, g.n_points
    f = directory.file("meshes")
    for i, m in enumerate(lms):
        v, fc = arrays["meshes"].get(f"vertices_{i}"), arrays["meshes"].get(f"faces_{i}")
        need(v is not None and fc is not None, f, f"no mesh for landmark {i} ({m.name})")
        _shape(v, (m.n_vertices, 3), f, f"vertices_{i}")
        _shape(fc, (m.n_faces, 3), f, f"faces_{i}")
        _finite(v, f, f"vertices_{i}")
        _indices(fc, m.n_vertices, f, f"faces_{i}")
        if m.asset is not None:
            vm = arrays["meshes"].get(f"asset_{i}_map")
            need(vm is not None and vm.ndim == 1 and vm.dtype.kind == "i"
                 and (vm.size == 0 or (vm.min() >= -1 and vm.max() < m.n_vertices)), f,
                 f"asset_{i}_map is missing or holds indices outside -1..{m.n_vertices - 1}")
            for k in range(len(m.asset["files"])):
                need(f"asset_{i}_file{k}" in arrays["meshes"], f, f"asset_{i}_file{k} is missing")
    p, f = arrays["projection"], directory.file("projection")
    need("latents" in p, f, "has no latents")
    _shape(p["latents"], (n, *S), f, "latents")
    _finite(p["latents"], f, "latents")
    e, f = arrays["embedding"], directory.file("embedding")
    for k in ("positions", "triangles", "edges"):
        need(k in e, f, f"has no {k}")
    _shape(e["positions"], (n, 2), f, "positions")
    _finite(e["positions"], f, "positions")
    _shape(e["triangles"], (None, 3), f, "triangles")
    _indices(e["triangles"], n, f, "triangles")
    _shape(e["edges"], (None, 2), f, "edges")
    _indices(e["edges"], n, f, "edges")
    E = len(e["edges"])
    sw, f = arrays["switch"], directory.file("switch")
    need("nodes" in sw, f, "has no nodes")
    _shape(sw["nodes"], (E, None, *S), f, "nodes")
    _finite(sw["nodes"], f, "nodes")
    fem, f = arrays["fem"], directory.file("fem")
    for k in ("nodes", "elements", "facet", "landmark", "edge", "edge_t", "edges"):
        need(k in fem, f, f"has no {k}")
    _shape(fem["nodes"], (None, 2), f, "nodes")
    _finite(fem["nodes"], f, "nodes")
    V = len(fem["nodes"])
    _shape(fem["elements"], (None, 3), f, "elements")
    _indices(fem["elements"], V, f, "elements")
    ph, f = arrays["phi"], directory.file("phi")
    need("latents" in ph, f, "has no latents")
    _shape(ph["latents"], (V, *S), f, "latents")
    _finite(ph["latents"], f, "latents")
    c, f = arrays["cache"], directory.file("cache")
    need("clouds" in c, f, "has no clouds")
    _shape(c["clouds"], (V, N, 3), f, "clouds")
    _finite(c["clouds"], f, "clouds")


__all__ = ["check_arrays"]
