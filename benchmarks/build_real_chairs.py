"""Build the exploration space of the 22 real chairs, stage by stage, and compare Phi solvers.

Prints the build time of every stage (target: under 30 minutes end to end on the 2-core CPU
with the default chair generator), the Dirichlet energy of G(Phi) against the barycentric-latent
baseline (target: at most 0.8 of it), and, on the built space's FEM and boundary values:
- the harmonic extension alone, the nodal solver (the default) and the paper's MLP solver (cold,
  as in the paper, and warm-started on the harmonic extension), each with its time and energy;
- the nodal solver with the geodesics' own parametrisation (no switch-point remapping).
Pictures (--images): log-energy heat maps of Phi and the baseline on one color scale (the
paper's figure 7), the map of the space, a shape-to-shape filmstrip and a free-form walk.

The .space directory resumes (delete --out to time the build from scratch; the stage times of
the last full run stay in its manifest).

    python benchmarks/build_real_chairs.py [--out runs/chairs22.space] [--images docs/images] [--json F]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from shapespace.evaluation import energy_maps
from shapespace.generators import load_generator
from shapespace.generators.base import decode
from shapespace.mapping.dirichlet import cloud_energy
from shapespace.mapping.fem import harmonic_extension
from shapespace.mapping.phi import PhiConfig, boundary_values, fit_phi
from shapespace.meshes import load_meshes
from shapespace.render import save_png, space_map
from shapespace.space import Space, SpaceConfig

REAL_CHAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "chairs"


def energy_of(G, space, latents: torch.Tensor) -> float:
    with torch.no_grad():
        clouds = decode(G, latents.float(), 64).numpy()
    return float((cloud_energy(space.fem, clouds) * space.fem.area).sum())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("runs/chairs22.space"))
    ap.add_argument("--images", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--mlp-iterations", type=int, default=600)
    args = ap.parse_args()
    torch.set_num_threads(2)

    meshes = load_meshes(REAL_CHAIRS, forward="+x")
    G = load_generator("chair")
    t0 = time.time()
    space = Space.build(meshes, G, args.out, SpaceConfig(), generator_id="chair")
    wall = time.time() - t0
    st = space.manifest.seconds()
    total = sum(st.values())
    print(f"build of {len(meshes)} chairs ({wall:.0f} s in this run; stage times from the manifest):")
    for k, v in st.items():
        print(f"  {k:<11} {v:8.1f} s")
    print(f"  {'total':<11} {total:8.1f} s ({total / 60:.1f} min; target < 30 min)")
    s = space.manifest.summary
    c = s.cache
    print(f"FEM: {space.fem.n_nodes} nodes, {len(space.fem.elements)} elements, {int(space.fem.boundary.sum())} on "
          f"edges/landmarks; switch points at a range end on {s.switch.at_range_end} of {len(space.edges)} edges")
    print(f"energy: Phi {c.energy:.5f}, barycentric baseline {c.baseline_energy:.5f}, "
          f"ratio {c.energy_ratio:.3f} (target <= 0.8)")

    # Phi solvers on the same FEM and boundary values
    res: dict = {"stages": {k: v["seconds"] for k, v in st.items()}, "total_seconds": total,
                 "energy": c.energy, "baseline_energy": c.baseline_energy, "ratio": c.energy_ratio}
    fem, pos, tri = space.fem, space.positions, space.triangles
    base = c.baseline_energy
    bnd = boundary_values(fem, space.latents, space.edge_nodes)
    t = time.time()
    harm = torch.from_numpy(harmonic_extension(fem, bnd.numpy()))
    t_h = time.time() - t  # the solve only (the energies below decode every node: not timed)
    rows = [("harmonic extension only", t_h, energy_of(G, space, harm))]
    r = fit_phi(G, fem, pos, tri, space.latents, space.edge_nodes, PhiConfig(), progress=False)
    rows.append(("nodal (default)", r.seconds, energy_of(G, space, r.latents)))
    r = fit_phi(G, fem, pos, tri, space.latents, space.edge_nodes,
                PhiConfig(method="mlp", mlp_iterations=args.mlp_iterations), progress=False)
    rows.append((f"mlp (paper, {args.mlp_iterations} steps)", r.seconds, energy_of(G, space, r.latents)))
    r = fit_phi(G, fem, pos, tri, space.latents, space.edge_nodes,
                PhiConfig(method="mlp", mlp_iterations=args.mlp_iterations, mlp_init="harmonic"), progress=False)
    rows.append(("mlp, harmonic warm start", r.seconds, energy_of(G, space, r.latents)))
    geo = torch.from_numpy(space.geodesics()["nodes"])
    r = fit_phi(G, fem, pos, tri, space.latents, geo, PhiConfig(), progress=False)
    e_nr = energy_of(G, space, r.latents)
    rows.append(("nodal, edges not remapped", r.seconds, e_nr))
    print("Phi solvers (same FEM; energy / barycentric baseline):")
    for name, sec, e in rows:
        print(f"  {name:<28} {sec:7.1f} s  energy {e:.5f}  ratio {e / base:.3f}")
    res["solvers"] = [{"name": n, "seconds": s_, "energy": e, "ratio": e / base} for n, s_, e in rows]

    if args.images:
        img, _ = energy_maps(space, size=512)  # the report's figure: one color scale, a color bar
        save_png(args.images / "space_chairs_energy.png", img)
        save_png(args.images / "space_chairs_map.png", space_map(space, size=720))
        from shapespace.space.export import export_deformation, export_walk

        outd = args.out.parent / "chairs22_exports"
        t = time.time()
        export_deformation(space, 0, int(np.argmax(((pos - pos[0]) ** 2).sum(1))), outd / "deform", every=60)
        pts = np.stack([pos[0], pos.mean(0), pos[int(np.argmin(pos[:, 1]))]])
        export_walk(space, pts, outd / "walk", every=60)
        print(f"exports (deformation + walk, 180 steps each, with pictures): {time.time() - t:.1f} s")
        for name in ("deform", "walk"):
            shutil.copyfile(outd / name / "filmstrip.png", args.images / f"space_chairs_{name}.png")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
