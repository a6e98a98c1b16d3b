"""The evaluation report (``index.md``): the measured numbers next to the paper's.

The paper's results are data (``PAPER``: per experiment, where it is in the paper and its
numbers); the sentences comparing with them are built from it.
"""

from __future__ import annotations

__all__ = ["PAPER", "report_markdown"]

#: The paper's results (section 7) the report compares with, per experiment: ``where`` it is in
#: the paper, and the numbers or finding.
PAPER: dict[str, dict] = {
    "local_smoothness": {"where": "table 2", "title": "Local smoothness of Phi",
                         "mean_energy": {"ours": 1.071, "z_opt": 1.144, "z_linear": 1.267}},
    "energy": {"where": "figure 7", "title": "Energy over the space", "phi_below_baseline": True},
    "remapping": {"where": "table 3", "title": "Boundary remapping", "units": "its units",
                  "mean_chamfer": {"with_remapping": 262, "without_remapping": 285}},
    "shape_to_shape": {"where": "table 1", "title": "Shape-to-shape deformation",
                       "lowest_emd_and_fd": "ours"},
    "walks": {"where": "figure 10", "title": "Free-form walks"},
}

#: Rows of the local-smoothness table: metrics key -> label.
SMOOTHNESS_METHODS = {"ours": "ours (Phi)", "z_opt": "Z-opt", "z_linear": "Z-linear",
                      "barycentric": "barycentric latents (same 2D path)"}
#: The paper's names of the three methods it orders by energy.
_PAPER_NAMES = {"ours": "ours", "z_opt": "Z-opt", "z_linear": "Z-linear"}
#: Rows of the shape-to-shape table: metrics key -> label.
SHAPE_TO_SHAPE_METHODS = {"ours": "ours (through the space)", "z_linear": "straight latent path",
                          "generator_meshed": "generator cloud, marching cubes"}


def _heading(number: int, key: str) -> str:
    return f"## {number}. {PAPER[key]['title']} (paper {PAPER[key]['where']})"


def _smoothness(ls: dict) -> list[str]:
    L = [_heading(1, "local_smoothness"), "",
         f"{ls['paths']} random straight paths in the space (half the bounding-box diagonal of the facet they "
         "start in); Dirichlet energy of the path mapped through Phi, of the straight latent path between the "
         "same end latents, and of an optimised latent geodesic between them.", "",
         "| method | mean energy | max energy | mean ratio to Z-linear |", "|---|---|---|---|"]
    for k, name in SMOOTHNESS_METHODS.items():
        L.append(f"| {name} | {ls[k]['mean']:.5f} | {ls[k]['max']:.5f} | {ls[k]['mean_ratio_to_linear']:.3f} |")
    paper = PAPER["local_smoothness"]["mean_energy"]
    paper_order = sorted(paper, key=paper.get)
    if all(ls[a]["mean"] < ls[b]["mean"] for a, b in zip(paper_order, paper_order[1:])):
        verdict = f"Same order here ({' < '.join(_PAPER_NAMES[k] for k in paper_order)})."
    else:
        verdict = ("**Our order differs from the paper's**: mean "
                   + " < ".join(sorted(paper, key=lambda k: ls[k]["mean"])) + ".")
    L += ["", "The paper: mean " + " < ".join(f"{paper[k]:g} ({_PAPER_NAMES[k]})" for k in paper_order) + ". "
          + verdict
          + f" Ours is below Z-linear on {100 * ls['ours_below_linear']:.0f}% of the paths and below Z-opt on "
          f"{100 * ls['ours_below_opt']:.0f}%. Z-linear and Z-opt join the two end latents directly (the "
          "chord of the shape manifold); a path in the 2D space follows the surface G(Phi) through the "
          "landmarks, so when G is close to linear over the space (geodesic/linear energy near 1 on the "
          "edges) the chord is the shorter; the fair comparison for Phi is the barycentric baseline along "
          "the same 2D paths (last row).", ""]
    return L


def _energy(en: dict) -> list[str]:
    as_paper = (en["ratio"] < 1) == PAPER["energy"]["phi_below_baseline"]
    return [_heading(2, "energy"), "",
            f"Total Dirichlet energy: Phi {en['phi']:.5f}, barycentric latents {en['baseline']:.5f} "
            f"(ratio {en['ratio']:.3f}" + (", lower as in the paper)." if as_paper else
                                           "; **higher than the baseline, unlike the paper**)."), "",
            "![energy maps](energy_maps.png)", ""]


def _remapping(rm: dict) -> list[str]:
    paper = PAPER["remapping"]
    pm = paper["mean_chamfer"]
    return [_heading(3, "remapping"), "",
            f"Chamfer distance between the two deforming meshes at the switch, on {rm['edges']} random edges.", "",
            "| | mean | max |", "|---|---|---|",
            f"| with remapping (switch at t*) | {rm['with_remapping']['mean']:.6f} | "
            f"{rm['with_remapping']['max']:.6f} |",
            f"| without (switch at t = 0.5) | {rm['without_remapping']['mean']:.6f} | "
            f"{rm['without_remapping']['max']:.6f} |", "",
            f"The paper: mean {pm['with_remapping']:g} with, {pm['without_remapping']:g} without ({paper['units']}). "
            + ("Same direction here." if rm["with_remapping"]["mean"] <= rm["without_remapping"]["mean"]
               else "**Remapping does not lower the jump here, unlike the paper.**")
            + f" Remapping lowers it on {100 * rm['edges_improved']:.0f}% of the edges.", ""]


def _shape_to_shape(s2: dict) -> list[str]:
    names = SHAPE_TO_SHAPE_METHODS
    L = [_heading(4, "shape_to_shape"), "",
         f"{len(s2['pairs'])} random landmark pairs. EMD: deformed source at t = 1 vs the target mesh (surface "
         "samples). FD: Frechet distance between PointNet features of the deformed shapes and of the landmark "
         "collection (the shipped procedural-shape classifier).", "",
         "| method | EMD mean | EMD max | FD t=0.5 | FD t=1 |", "|---|---|---|---|---|"]
    for k, name in names.items():
        L.append(f"| {name} | {s2['emd'][k]['mean']:.4f} | {s2['emd'][k]['max']:.4f} | "
                 f"{s2['frechet'][k]['0.5']:.3f} | {s2['frechet'][k]['1.0']:.3f} |")
    paper_best = PAPER["shape_to_shape"]["lowest_emd_and_fd"]
    best_emd = min(names, key=lambda k: s2["emd"][k]["mean"])
    if best_emd == paper_best:
        verdict = "Here too for EMD."
    elif s2["emd"][paper_best]["mean"] <= 1.01 * s2["emd"][best_emd]["mean"]:
        verdict = f"Here ours and the {names[best_emd]} tie on EMD (within 1%)."
    else:
        verdict = f"**Here the lowest mean EMD is the {names[best_emd]}'s, not ours.**"
    L += ["", f"In the paper {paper_best} has the lowest EMD and FD. " + verdict,
          "", "![shape to shape](shape_to_shape.png)", ""]
    return L


def report_markdown(m: dict) -> str:
    """The report of the metrics ``m`` that ``evaluate`` measured (its metrics.json)."""
    L = [f"# Evaluation of `{m['space']}`", "",
         f"{m['landmarks']} landmarks; seeds fixed (seed {m['config']['seed']}); every number recomputed by "
         "`shapespace eval`. Time per experiment (s): "
         + ", ".join(f"{k} {v}" for k, v in m["seconds"].items()) + ".", ""]
    L += _smoothness(m["local_smoothness"])
    L += _energy(m["energy"])
    L += _remapping(m["remapping"])
    L += _shape_to_shape(m["shape_to_shape"])
    L += [_heading(5, "walks"), "", "![walks](walks.png)", "",
          "## Pictures", "", "The exploration map with landmark thumbnails:", "", "![teaser](teaser.png)", "",
          "Generated clouds at landmarks, colored by template index (correspondence):", "",
          "![point clouds](point_clouds.png)", ""]
    return "\n".join(L)
