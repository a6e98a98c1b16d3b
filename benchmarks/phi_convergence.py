"""Does Phi converge? Refit it on a built space's FEM and boundary values, then again with
twice the iterations the first fit used on each level and the stopping test off.

Prints each level's record (iterations, where and why it stopped, seconds), the total Dirichlet
energy of G(Phi) for both fits (and the relative gain of the doubled budget: the target is
< 0.5%), and the harmonic extension's and the barycentric baseline's energies beside them.

    python benchmarks/phi_convergence.py SPACE [--generator chair] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import torch

from shapespace.generators import load_generator
from shapespace.generators.base import decode
from shapespace.mapping.dirichlet import cloud_energy
from shapespace.mapping.fem import harmonic_extension
from shapespace.mapping.phi import boundary_values, fit_phi
from shapespace.space import Space


def energy(G, space: Space, z: torch.Tensor) -> float:
    with torch.no_grad():
        clouds = decode(G, z.float(), 64).cpu().numpy()
    return float((cloud_energy(space.fem, clouds) * space.fem.area).sum())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("space")
    ap.add_argument("--generator", default=None)
    ap.add_argument("--json")
    args = ap.parse_args()
    torch.set_num_threads(2)
    space = Space.load(args.space)
    G = load_generator(args.generator or space.manifest.generator.id)
    cfg = space.config.phi
    fit = lambda c: fit_phi(G, space.fem, space.positions, space.triangles, space.latents, space.edge_nodes, c,  # noqa: E731
                            space.config.fem, progress=False)
    r = fit(cfg)
    its = {lv["level"]: lv["iterations"] for lv in r.convergence}
    doubled = replace(cfg, tol=0.0, coarse_iterations=2 * its.get("coarse", 0) or cfg.coarse_iterations,
                      iterations=2 * its.get("fine", cfg.iterations))
    r2 = fit(doubled)
    e1, e2 = energy(G, space, r.latents), energy(G, space, r2.latents)
    harm = torch.from_numpy(harmonic_extension(space.fem, boundary_values(space.fem, space.latents,
                                                                          space.edge_nodes).numpy()))
    e_h, e_b = energy(G, space, harm), energy(G, space, space.baseline_latents())
    for name, res in (("default", r), ("doubled budget, no stopping test", r2)):
        for lv in res.convergence:
            print(f"{name:>32}: {lv['level']:<6} {lv['iterations']:4d} of {lv['max_iterations']:4d} iterations, "
                  f"{lv['stopped']}, energy {lv['energy_start']:.6f} -> {lv['energy_end']:.6f} "
                  f"({lv['seconds']:.0f} s)")
    print(f"energy of G(Phi) over the space: default {e1:.6f}, doubled budget {e2:.6f} "
          f"(doubling lowers it by {100 * (e1 - e2) / e1:.3f}%; target < 0.5%)")
    print(f"harmonic extension {e_h:.6f} (Phi / harmonic {e1 / e_h:.3f}), barycentric {e_b:.6f} "
          f"(Phi / barycentric {e1 / e_b:.3f})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"space": args.space, "default": r.convergence, "doubled": r2.convergence, "energy": e1,
                       "energy_doubled": e2, "gain_percent": 100 * (e1 - e2) / e1, "harmonic": e_h,
                       "barycentric": e_b}, f, indent=2)


if __name__ == "__main__":
    main()
