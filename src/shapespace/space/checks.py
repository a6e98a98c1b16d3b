"""Checking a ``.space`` completely when it is opened: the manifest's structure and types, every
stage file against the hash recorded when it was written, and every array's shape, index
range and finiteness against the manifest. A damaged, truncated or tampered space is an
InputError naming the file and what is wrong, never an IndexError later on.

Shapes: n landmarks, E edges, K+1 polyline nodes, V FEM nodes, N generator points, S latent shape.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shapespace.errors import InputError
from shapespace.meshes.asset import safe_name
from shapespace.meshes.mesh import Normalization
from shapespace.store.files import file_sha256


def _need(ok: bool, where: object, problem: str) -> None:
    if not ok:
        raise InputError(where, problem)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_manifest(man: dict, where: Path) -> None:
    """The manifest's fields have the types the space needs (format and version are checked
    by ``StageDir.read_manifest``)."""
    g = man.get("generator")
    _need(isinstance(g, dict), where, "damaged manifest (generator is not an object)")
    _need(isinstance(g.get("hash"), str), where, "damaged manifest (generator.hash is not a string)")
    _need(_is_int(g.get("n_points")) and g["n_points"] > 0, where, "damaged manifest (generator.n_points)")
    ls = g.get("latent_shape")
    _need(isinstance(ls, list) and ls and all(_is_int(x) and x > 0 for x in ls), where,
          "damaged manifest (generator.latent_shape is not a list of sizes)")
    _need(isinstance(man.get("config"), dict), where, "damaged manifest (config is not an object)")
    lms = man.get("landmarks")
    _need(isinstance(lms, list) and len(lms) >= 4, where, "damaged manifest (landmarks is not a list of >= 4)")
    for i, m in enumerate(lms):
        at = f"damaged manifest (landmark {i}"
        _need(isinstance(m, dict), where, f"{at} is not an object)")
        for key, ok in (("name", isinstance(m.get("name"), str)), ("source", isinstance(m.get("source"), str)),
                        ("hash", isinstance(m.get("hash"), str)),
                        ("n_vertices", _is_int(m.get("n_vertices")) and m["n_vertices"] > 0),
                        ("n_faces", _is_int(m.get("n_faces")) and m["n_faces"] > 0),
                        ("normalization", isinstance(m.get("normalization"), dict))):
            _need(ok, where, f"{at} has no valid {key})")
        try:
            n = Normalization.from_dict(m["normalization"])
            ok = n.rotation.shape == (3, 3) and n.offset.shape == (3,) and np.isfinite(n.rotation).all() \
                and np.isfinite(n.offset).all() and np.isfinite(n.scale) and n.scale > 0
        except (KeyError, TypeError, ValueError):
            ok = False
        _need(ok, where, f"{at} has a damaged normalization)")
    for name, rec in man.get("stages", {}).items():
        _need(isinstance(rec, dict) and isinstance(rec.get("hash"), str), where,
              f"damaged manifest (stage record {name!r})")


def check_files(man: dict, path: Path, stages: tuple[str, ...]) -> None:
    """Every stage file is the one its record names (sha256 recorded at write; spaces written
    before file hashes were recorded are not checked)."""
    for name in stages:
        want = man["stages"][name].get("sha256")
        f = path / f"{name}.npz"
        _need(f.is_file(), f, "missing; rerun build to recompute it")
        if want is not None:
            _need(file_sha256(f) == want, f, "does not match the manifest (changed or damaged since it was "
                                             "written); rerun build to recompute it")


def _finite(a: np.ndarray, f: object, what: str) -> None:
    _need(np.isfinite(a).all(), f, f"{what} has non-finite values")


def _shape(a: np.ndarray, want: tuple, f: object, what: str) -> None:
    ok = a.ndim == len(want) and all(w is None or s == w for s, w in zip(a.shape, want))
    _need(ok, f, f"{what} has shape {a.shape}, expected {tuple('*' if w is None else w for w in want)}")


def _indices(a: np.ndarray, n: int, f: object, what: str) -> None:
    _need(a.dtype.kind in "iu" and (a.size == 0 or (a.min() >= 0 and a.max() < n)), f,
          f"{what} holds indices outside 0..{n - 1}")


def check_arrays(man: dict, path: Path, arrays: dict[str, dict[str, np.ndarray]]) -> None:
    """Shapes, index ranges and finiteness of the loaded stage arrays against the manifest."""
    lms, g = man["landmarks"], man["generator"]
    n, S, N = len(lms), tuple(g["latent_shape"]), g["n_points"]
    f = path / "meshes.npz"
    for i, m in enumerate(lms):
        v, fc = arrays["meshes"].get(f"vertices_{i}"), arrays["meshes"].get(f"faces_{i}")
        _need(v is not None and fc is not None, f, f"no mesh for landmark {i} ({m['name']})")
        _shape(v, (m["n_vertices"], 3), f, f"vertices_{i}")
        _shape(fc, (m["n_faces"], 3), f, f"faces_{i}")
        _finite(v, f, f"vertices_{i}")
        _indices(fc, m["n_vertices"], f, f"faces_{i}")
        if "asset" in m:  # the file as made; its names are written into export folders: relative only
            a = m["asset"]
            names = a.get("files") if isinstance(a, dict) else None
            _need(isinstance(names, list) and names and all(isinstance(x, str) and safe_name(x) == x for x in names)
                  and a.get("main") == names[0], path / "manifest.json", f"damaged manifest (landmark {i} asset)")
            vm = arrays["meshes"].get(f"asset_{i}_map")
            _need(vm is not None and vm.ndim == 1 and vm.dtype.kind == "i"
                  and (vm.size == 0 or (vm.min() >= -1 and vm.max() < m["n_vertices"])), f,
                  f"asset_{i}_map is missing or holds indices outside -1..{m['n_vertices'] - 1}")
            for k in range(len(names)):
                _need(f"asset_{i}_file{k}" in arrays["meshes"], f, f"asset_{i}_file{k} is missing")
    p = arrays["projection"]
    _need("latents" in p, path / "projection.npz", "has no latents")
    _shape(p["latents"], (n, *S), path / "projection.npz", "latents")
    _finite(p["latents"], path / "projection.npz", "latents")
    e, f = arrays["embedding"], path / "embedding.npz"
    for k in ("positions", "triangles", "edges"):
        _need(k in e, f, f"has no {k}")
    _shape(e["positions"], (n, 2), f, "positions")
    _finite(e["positions"], f, "positions")
    _shape(e["triangles"], (None, 3), f, "triangles")
    _indices(e["triangles"], n, f, "triangles")
    _shape(e["edges"], (None, 2), f, "edges")
    _indices(e["edges"], n, f, "edges")
    E = len(e["edges"])
    sw, f = arrays["switch"], path / "switch.npz"
    _need("nodes" in sw, f, "has no nodes")
    _shape(sw["nodes"], (E, None, *S), f, "nodes")
    _finite(sw["nodes"], f, "nodes")
    fem, f = arrays["fem"], path / "fem.npz"
    for k in ("nodes", "elements", "facet", "landmark", "edge", "edge_t", "edges"):
        _need(k in fem, f, f"has no {k}")
    _shape(fem["nodes"], (None, 2), f, "nodes")
    _finite(fem["nodes"], f, "nodes")
    V = len(fem["nodes"])
    _shape(fem["elements"], (None, 3), f, "elements")
    _indices(fem["elements"], V, f, "elements")
    ph, f = arrays["phi"], path / "phi.npz"
    _need("latents" in ph, f, "has no latents")
    _shape(ph["latents"], (V, *S), f, "latents")
    _finite(ph["latents"], f, "latents")
    c, f = arrays["cache"], path / "cache.npz"
    _need("clouds" in c, f, "has no clouds")
    _shape(c["clouds"], (V, N, 3), f, "clouds")
    _finite(c["clouds"], f, "clouds")


__all__ = ["check_arrays", "check_files", "check_manifest"]
