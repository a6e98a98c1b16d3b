"""Our facet mesher (``space.mesher``) against Shewchuk's Triangle, the one it replaced, on a
built space's stored layout: the FEM of each and Phi fitted on each.

For each mesher it builds the FEM of the space's landmark embedding with the space's settings
(``fem.triangulate``: the same edge nodes, only the per-facet mesher differs; the coarse level
of Phi's fit uses the same mesher), fits Phi (``fit_phi``, the space's Phi settings, its
landmark latents and remapped edges) and prints: nodes and elements, the smallest angle and the
share of elements below ``min_angle``, the FEM's and Phi's fit seconds, and the Dirichlet energy
of G(Phi) over the space relative to the barycentric baseline's on the same FEM ("Phi /
barycentric", as the cache stage computes it: G decoded at every node, every point) and the
harmonic extension's. Ratios are against Triangle, measured in the same run. ``--matched`` also
runs our mesher with its element target raised to Triangle's element count (Triangle keeps every
element under the nominal area, so at the same setting it makes about 1.5x more elements).

Triangle is not a dependency (its licence forbids commercial redistribution): ``pip install
triangle`` to run the comparison; without it only our mesher runs.

    python benchmarks/bench_fem_mesher.py runs/bench_add/s22.space
    python benchmarks/bench_fem_mesher.py runs/bench_add/s22.space --matched --json runs/fem_mesher.json

Phi fits take minutes on a 2-core CPU; take timings alone on the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import torch

import shapespace.mapping.fem as fem_module
from shapespace.generators import load_generator
from shapespace.generators.base import decode
from shapespace.mapping.dirichlet import cloud_energy
from shapespace.mapping.fem import element_area, harmonic_extension, triangulate
from shapespace.mapping.mesher import min_angles
from shapespace.mapping.phi import barycentric_latents, boundary_values, fit_phi
from shapespace.space import Space


def triangle_facet(ring: np.ndarray, max_area: float, min_elements: int = 1, min_angle: float = 30.0):
    """The facet mesher ``fem.triangulate`` used until 2026-12-21: Triangle with quality
    ``q min_angle``, area bound ``a max_area``, no Steiner point on the boundary (``Y``). It keeps
    the ring first; min_elements holds through the area bound (the caller's max_area)."""
    import triangle as tr

    seg = np.column_stack([np.arange(len(ring)), np.roll(np.arange(len(ring)), -1)])
    out = tr.triangulate({"vertices": ring, "segments": seg}, f"pq{min_angle:g}a{max_area:.17g}YQ")
    return np.asarray(out["vertices"], dtype=np.float64), np.asarray(out["triangles"], dtype=np.int64)


@contextmanager
def facet_mesher(fn):
    """``fem.triangulate`` (and so Phi's coarse level) meshing its facets with ``fn``."""
    if fn is None:
        yield
        return
    old = fem_module.mesh_convex_polygon
    fem_module.mesh_convex_polygon = fn
    try:
        yield
    finally:
        fem_module.mesh_convex_polygon = old


def energy(G, fem, z: torch.Tensor) -> float:
    with torch.no_grad():
        # 16 at a time, like the cache stage
        clouds = decode(G, z.float(), 16).cpu().numpy()
    return float((cloud_energy(fem, clouds) * fem.area).sum())


def run(name: str, mesher, space: Space, G, fem_cfg, area: float) -> dict:
    with facet_mesher(mesher):
        t0 = time.time()
        fem = triangulate(space.positions, space.triangles, fem_cfg, area=area)
        t_fem = time.time() - t0
        r = fit_phi(G, fem, space.positions, space.triangles, space.latents, space.edge_nodes, space.config.phi,
                    fem_cfg, progress=False)
    ang = min_angles(fem.nodes[fem.elements])
    base = barycentric_latents(fem, space.positions, space.triangles, space.latents)
    harm = torch.from_numpy(harmonic_extension(fem, boundary_values(fem, space.latents, space.edge_nodes).numpy()))
    e_phi, e_base, e_harm = energy(G, fem, r.latents), energy(G, fem, base), energy(G, fem, harm)
    out = {"mesher": name, "elements_setting": fem_cfg.elements, "nodes": fem.n_nodes,
           "elements": int(len(fem.elements)), "min_angle": float(ang.min()),
           "below_min_angle_percent": float(100 * (ang < fem_cfg.min_angle).mean()),
           "mean_min_angle": float(ang.mean()), "fem_seconds": t_fem, "phi_seconds": r.seconds,
           "phi_energy": e_phi, "barycentric_energy": e_base, "harmonic_energy": e_harm,
           "phi_over_barycentric": e_phi / e_base, "harmonic_over_barycentric": e_harm / e_base,
           "levels": [{k: lv.get(k) for k in ("level", "iterations", "stopped")} for lv in r.convergence]}
    print(f"{name:>22}: {out['nodes']} nodes, {out['elements']} elements (setting {fem_cfg.elements}); "
          f"min angle {out['min_angle']:.2f} deg, {out['below_min_angle_percent']:.2f}% below "
          f"{fem_cfg.min_angle:g}, mean min angle {out['mean_min_angle']:.1f}; FEM {t_fem:.3f} s, "
          f"Phi fit {r.seconds:.1f} s; Phi / barycentric {out['phi_over_barycentric']:.4f}, "
          f"harmonic / barycentric {out['harmonic_over_barycentric']:.4f}; "
          + ", ".join(f"{lv['level']} {lv['iterations']} it ({lv['stopped']})" for lv in out["levels"]), flush=True)
    return out


def _ratios(r: dict, t: dict) -> None:
    """One row against Triangle's (printed as soon as it is measured: a long run killed later
    keeps it)."""
    print(f"{r['mesher']} / Triangle: elements {r['elements'] / t['elements']:.3f}, FEM seconds "
          f"{r['fem_seconds'] / t['fem_seconds']:.2f}, Phi fit seconds {r['phi_seconds'] / t['phi_seconds']:.3f}, "
          f"Phi / barycentric {r['phi_over_barycentric']:.4f} vs {t['phi_over_barycentric']:.4f}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("space", help="a built .space directory")
    ap.add_argument("--generator", help="default: the space's")
    ap.add_argument("--matched", action="store_true",
                    help="also run our mesher at Triangle's element count")
    ap.add_argument("--json", help="also write the figures here")
    a = ap.parse_args()
    space = Space.load(a.space)
    G = load_generator(a.generator or space.manifest.generator.id)
    cfg = space.config.fem
    # the space's nominal element area, as its fem stage used it
    area = float(space.arrays("fem").get("element_area", element_area(space.positions, space.triangles, cfg)))
    print(f"space {a.space}: {len(space.positions)} landmarks, {len(space.triangles)} facets; FEM settings "
          f"{cfg}; Phi {space.config.phi.method}; load average at start {os.getloadavg()[0]:.2f}", flush=True)
    try:
        import triangle  # noqa: F401
        have_triangle = True
    except ImportError:
        have_triangle = False
        print("triangle is not installed (pip install triangle): running our mesher only", flush=True)
    rows = []
    if have_triangle:
        rows.append(run("Triangle (pq30 -Y)", triangle_facet, space, G, cfg, area))
    rows.append(run("ours", None, space, G, cfg, area))
    if have_triangle:
        _ratios(rows[-1], rows[0])
    if a.matched and have_triangle:
        # the element target (and so the area) scaled so that ours makes Triangle's element count
        k = rows[0]["elements"] / rows[-1]["elements"]
        m_cfg = replace(cfg, elements=int(round(cfg.elements * k)))
        rows.append(run("ours, matched count", None, space, G, m_cfg, area / k))
        _ratios(rows[-1], rows[0])
    print(f"load average at end {os.getloadavg()[0]:.2f}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"space": a.space, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
