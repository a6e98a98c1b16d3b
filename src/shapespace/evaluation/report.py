"""The evaluation report (``index.md``): the measured numbers next to the paper's.

The paper's results are data (``PAPER``: per experiment, where it is in the paper, the space it
was measured on and its numbers, exactly as printed); every sentence comparing with them is
built from that data and from the measured ``evaluation.result.Evaluation`` (what metrics.json
holds), so the report claims nothing a number does not show.
"""

from __future__ import annotations

import math

from shapespace.evaluation.result import (
    Control,
    EnergyTotals,
    Evaluation,
    LambdaSweep,
    LocalSmoothness,
    Remapping,
    ShapeFlowTraining,
    ShapeToShape,
    SwitchBlend,
)
from shapespace.space.storage.summary import PhiSummary

__all__ = ["PAPER", "report_markdown"]

#: The paper's results (section 7 and the implementation section) the report compares with.
PAPER: dict[str, dict] = {
    "shape_to_shape": {
        "where": "table 1", "title": "Shape-to-shape deformation", "space": "chairs",
        "note": "FD over the shapes at t = 0.5 and 1.0 (one number); EMD between the terminal shape and the target",
        "rows": {"ours": {"fd": 31.6, "emd": 0.082}, "shapeflow": {"fd": 78.4, "emd": 0.069},
                 "generator_meshed": {"fd": 79.2, "emd": None}},
    },
    "local_smoothness": {
        "where": "table 2", "title": "Local smoothness of Phi", "space": "chairs-100",
        "mean_energy": {"ours": 1.071, "z_linear": 1.267, "z_opt": 1.144},
        "max_energy": {"ours": 3.741, "z_linear": 2.796, "z_opt": 2.415},
    },
    "energy": {"where": "figure 7", "title": "Energy over the space", "phi_below_baseline": True},
    "remapping": {
        "where": "table 3", "title": "Boundary remapping", "space": "tables-50", "units": "the paper's units",
        "mean_chamfer": {"with": 262, "without": 285}, "max_chamfer": {"with": 493, "without": 488},
    },
    "walks": {"where": "figure 10", "title": "Free-form walks"},
    "smoothing": {"where": "section 6 (deformation module)", "title": "The flow's smoothing lambda",
                  "lambda": {"airplanes-25": 15, "tables-50": 50, "chairs-100": 15}},
}

#: Rows of the local-smoothness table: method (``LocalSmoothness`` field) -> label.
SMOOTHNESS_METHODS = {"ours": "ours (Phi)", "harmonic": "harmonic extension (same boundary)",
                      "barycentric": "barycentric latents", "z_linear": "Z-linear", "z_opt": "Z-opt"}
_PAPER_NAMES = {"ours": "ours", "z_opt": "Z-opt", "z_linear": "Z-linear"}
#: Rows of the shape-to-shape table: method (``ShapeToShape`` field) -> label.
SHAPE_TO_SHAPE_METHODS = {"source": "source, undeformed (t = 0)", "ours": "ours (through the space)",
                          "z_linear": "straight latent path", "generator_meshed": "generator cloud, marching cubes",
                          "shapeflow": "ShapeFlow (trained on the landmarks)",
                          "generator_target": "generator cloud itself (t = 1: the target's projection)"}
_PAPER_S2S = {"ours": "ours", "shapeflow": "ShapeFlow", "generator_meshed": "SP-GAN (meshed)"}


def _heading(number: int | str, key: str) -> str:
    return f"## {number}. {PAPER[key]['title']} (paper {PAPER[key]['where']})"


def _order(values: dict[str, float], names: dict[str, str]) -> str:
    return " < ".join(f"{names[k]} {values[k]:.4g}" for k in sorted(values, key=values.get))


def _same_order(a: dict[str, float], b: dict[str, float]) -> bool:
    return sorted(a, key=a.get) == sorted(b, key=b.get)


def _fmt(x: float | None, spec: str = ".5f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _or(x: object, dash: str = "-") -> object:
    return dash if x is None else x


def _phi(ph: PhiSummary | None) -> list[str]:
    L = ["## Phi: convergence (from the space's manifest)", ""]
    levels = ph.levels if ph is not None else ()
    if not levels:
        return L + ["The manifest of this space records no convergence (built before it was recorded).", ""]
    L += ["| level | free nodes | iterations (budget) | energy start -> end | relative decrease over the last "
          "iterations | stopped | seconds |", "|---|---|---|---|---|---|---|"]
    for lv in levels:
        L.append(f"| {lv.level} | {_or(lv.free_nodes)} | {lv.iterations} "
                 f"({_or(lv.max_iterations)}) | {_fmt(lv.energy_start)} -> {_fmt(lv.energy_end)} "
                 f"| {_fmt(lv.relative_decrease, '.2e')} (tol {_or(lv.tol)}, over {_or(lv.patience)}) "
                 f"| {lv.stopped} | {_or(lv.seconds)} |")
    L += ["", "(the energy of the elements that touch a free node, the part Phi can change)", ""]
    return L


def _smoothness(ls: LocalSmoothness, title_number: int | str = 1) -> list[str]:
    paper = PAPER["local_smoothness"]
    L = [_heading(title_number, "local_smoothness"), "",
         f"{ls.paths} random straight paths in the space (half the bounding-box diagonal of the facet they "
         f"start in), every method scored on the same {ls.path_nodes} nodes ({ls.path_nodes - 1} segments; "
         f"Z-opt: {ls.z_opt_nodes} nodes). Dirichlet energy of the path through each 2D map (clouds interpolated "
         "from the FEM nodes, as inference does), of the straight latent path between Phi's end latents "
         "(Z-linear) and of an optimised latent geodesic between them (Z-opt). *Own chord*: the straight latent "
         "path between the method's own end latents.", "",
         "| method | mean energy | max energy | mean ratio to Z-linear | mean ratio to own chord | paper mean | "
         "paper max |", "|---|---|---|---|---|---|---|"]
    for k, name in SMOOTHNESS_METHODS.items():
        pm, px = paper["mean_energy"].get(k), paper["max_energy"].get(k)
        r = ls.method(k)
        L.append(f"| {name} | {r.mean:.5f} | {r.max:.5f} | {r.mean_ratio_to_linear:.3f} | "
                 f"{r.mean_ratio_to_own_chord:.3f} | {_fmt(pm, 'g')} | {_fmt(px, 'g')} |")
    here_mean = {k: ls.method(k).mean for k in _PAPER_NAMES}
    here_max = {k: ls.method(k).max for k in _PAPER_NAMES}
    L += ["", f"The paper ({paper['space']}), mean: {_order(paper['mean_energy'], _PAPER_NAMES)}; max: "
          f"{_order(paper['max_energy'], _PAPER_NAMES)}. Here, mean: {_order(here_mean, _PAPER_NAMES)}"
          + (" (**the paper's order**)" if _same_order(here_mean, paper["mean_energy"]) else " (not the paper's order)")
          + f"; max: {_order(here_max, _PAPER_NAMES)}"
          + (" (the paper's order)." if _same_order(here_max, paper["max_energy"]) else " (not the paper's order).")
          + f" Ours is below Z-linear on {100 * ls.ours_below_linear:.0f}% of the paths and below Z-opt on "
          f"{100 * ls.ours_below_opt:.0f}%.", ""]
    d = ls.diagnosis
    if d:
        L += ["Why a straight 2D path costs more than the chord between its end latents: the ratio to the own "
              "chord is (length ratio)^2 x (speed factor / the chord's speed factor), the speed factor being "
              "energy / length^2 (1 at constant speed).", "",
              "| method | (length / chord length)^2 | speed factor | chord's speed factor |", "|---|---|---|---|"]
        for k, c in (("ours", d.ours), ("harmonic", d.harmonic), ("barycentric", d.barycentric)):
            L.append(f"| {SMOOTHNESS_METHODS[k]} | {c.length_ratio_squared:.3f} | {c.speed_factor:.3f} | "
                     f"{c.chord_speed_factor:.3f} |")
        L += ["", "Other candidates, as the ratio of the variant's mean energy to ours on the same paths:", "",
              "| variant | mean energy | mean ratio to ours |", "|---|---|---|"]
        variants = ((d.ours_decoded, "ours, G decoded at the path points (no cloud interpolation)"),
                    (d.ours_fine_path, "ours, 4x more path nodes"),
                    (d.barycentric_decoded, "barycentric, G decoded at the path points"),
                    (d.ours_unremapped, "ours in the space built without remapping"))
        for v, lab in variants:
            if v is not None:
                L.append(f"| {lab} | {v.mean:.5f} | {v.mean_ratio_to_ours:.3f} |")
        L.append("")
    return L


def _energy(en: EnergyTotals, title_number: int | str = 2) -> list[str]:
    as_paper = (en.ratio < 1) == PAPER["energy"]["phi_below_baseline"]
    L = [_heading(title_number, "energy"), "", "| map | Dirichlet energy of G over the space | / barycentric |",
         "|---|---|---|", f"| Phi (ours) | {en.phi:.5f} | {en.ratio:.3f} |"]
    if en.harmonic is not None:
        L.append(f"| harmonic extension | {en.harmonic:.5f} | {en.harmonic_over_barycentric:.3f} |")
    L += [f"| barycentric latents | {en.barycentric:.5f} | 1 |", "",
          f"Phi / barycentric {en.ratio:.3f}: " + ("lower, as in the paper" if as_paper else
                                                   "**higher than the baseline, unlike the paper**")
          + (f"; Phi / harmonic extension {en.phi_over_harmonic:.3f}." if en.harmonic is not None else "."), ""]
    return L


def _remapping(rm: Remapping) -> list[str]:
    p = PAPER["remapping"]
    w, wo = rm.with_, rm.without
    L = [_heading(3, "remapping"), "",
         f"The same landmarks built with and without remapping (`{rm.spaces.with_}`, "
         f"`{rm.spaces.without}`), the same {w.walks} random 2D walks in both; at every frame where the "
         "shown mesh switches, the Chamfer distance (squared, both directions summed) between the outgoing mesh "
         "and the incoming one, both deformed to that frame.", "",
         "| | mean | max | switches | paper mean | paper max |", "|---|---|---|---|---|---|",
         f"| with remapping | {_fmt(w.mean, '.6f')} | {_fmt(w.max, '.6f')} | {w.switches} | "
         f"{p['mean_chamfer']['with']} | {p['max_chamfer']['with']} |",
         f"| without | {_fmt(wo.mean, '.6f')} | {_fmt(wo.max, '.6f')} | {wo.switches} | "
         f"{p['mean_chamfer']['without']} | {p['max_chamfer']['without']} |", ""]
    if w.switches and wo.switches:
        mean_dir = "lower" if w.mean < wo.mean else "not lower"
        max_dir = "higher" if w.max > wo.max else "not higher"
        L.append(f"The paper ({p['space']}, {p['units']}): remapping lowers the mean (262 vs 285) and raises the "
                 f"max (493 vs 488). Here the mean with remapping is {mean_dir} "
                 f"({100 * (w.mean / wo.mean - 1):+.1f}%) and the max is {max_dir} "
                 f"({100 * (w.max / wo.max - 1):+.1f}%)."
                 + (f" Switch by switch (same frames in both), lower with remapping at "
                    f"{100 * rm.switches_lower_with:.0f}% of them." if rm.switches_lower_with is not None
                    else ""))
    else:
        L.append("No walk crossed a Voronoi boundary: nothing to compare.")
    ts = rm.t_star
    L.append(f" The switch points t* sit at an end of the allowed range on {ts.at_range_end} of "
             f"{ts.edges} edges (mean t* {ts.mean:.3f}).")
    return L + [""]


def _switch_blend(sb: SwitchBlend) -> list[str]:
    """Beside table 3: how visible a switch is, with and without the cross-fade."""
    w, wo = sb.with_, sb.without
    L = ["## 3b. Switches with a cross-fade (beyond the paper)", "",
         f"The same {sb.walks} random walks ({sb.steps} steps) without and with a cross-fade of "
         f"{w.blend_frames} frames at every switch (`shapespace deform --blend`, the explorer's switch blend). "
         "A switch's jump: the largest difference between consecutive frames around it; image: mean absolute "
         f"pixel difference of {sb.size[0]} x {sb.size[1]} renderings (0..1; a blended frame dissolves its two "
         "meshes' renderings by opacity); Chamfer: opacity-weighted, squared, both directions summed. Motion: the "
         "median consecutive-frame difference away from switches (what any frame changes).", "",
         "| | switches | image jump mean | max | image motion | Chamfer jump mean | max | Chamfer motion |",
         "|---|---|---|---|---|---|---|---|"]
    for label, r in (("without blend", wo), (f"with a {w.blend_frames}-frame blend", w)):
        L.append(f"| {label} | {r.switches} | {_fmt(r.image.mean)} | {_fmt(r.image.max)} | "
                 f"{_fmt(r.image.motion)} | {_fmt(r.chamfer.mean, '.6f')} | "
                 f"{_fmt(r.chamfer.max, '.6f')} | {_fmt(r.chamfer.motion, '.6f')} |")
    if wo.switches:
        L += ["", f"With the blend the mean jump is {sb.ratio.image:.2f}x the unblended one in the image and "
              f"{sb.ratio.chamfer:.2f}x in Chamfer distance."]
        if w.image.predicted is not None:
            r = {k: j.mean / j.predicted if j.predicted > 0 else float("nan")
                 for k, j in (("image", w.image), ("chamfer", w.chamfer))}
            L.append(f" A linear dissolve alone spreads each switch's unblended jump over its window (jump / "
                     f"(window + 1)): {_fmt(w.image.predicted)} in the image and "
                     f"{_fmt(w.chamfer.predicted, '.6f')} in Chamfer distance, by construction. Measured / that: "
                     f"{r['image']:.2f} in the image (above 1: the fading meshes' own change and motion show), "
                     f"{r['chamfer']:.2f} in Chamfer distance (a nearest-neighbour measure is not linear in the "
                     "opacity weights).")
    return L + [""]


def _interval(ci: tuple[float, ...] | None, spec: str = ".4f") -> str:
    return "-" if ci is None else f"[{ci[0]:{spec}}, {ci[1]:{spec}}]"


def _shape_to_shape(s2: ShapeToShape, sflow: ShapeFlowTraining | None = None) -> list[str]:
    p = PAPER["shape_to_shape"]
    rows = s2.rows()
    methods = list(rows)
    dist = s2.distribution
    fd_note = (f"FD on the first {dist.fd_dim} principal axes of the reference features (every set is larger "
               "than that), its interval from resamples of the pairs only" if dist.fd_defined else
               f"no FD: a fold has no more shapes than the {s2.feature_dim}-d features (or the reduced axes) "
               "need")
    L = [_heading(4, "shape_to_shape"), "",
         f"{len(s2.pairs)} ordered landmark pairs, drawn within two random folds of the landmarks "
         f"({' and '.join(str(len(f)) for f in s2.folds)}); each fold's shapes are scored against the other "
         f"fold's landmarks ({' and '.join(map(str, s2.reference))}), so no reference contains a scored "
         "shape's source or target. EMD: the shape at t = 1 against the target mesh (surface samples). "
         "Coverage: 1 - EMD / EMD(source, target), the share of the distance a method covers (0: it leaves the "
         f"mesh in place). KID: unbiased, features of the shipped PointNet classifier (trained on the procedural "
         f"families only), the {s2.shapes_scored} shapes at t = 0.5 and 1; 95% intervals from "
         f"{dist.resamples} bootstrap resamples of the pairs and the references; {fd_note}.",
         "", "| row | EMD mean | EMD max | coverage | KID [95%] | KID - ours [95%] | FD [95%] |",
         "|---|---|---|---|---|---|---|"]
    for k, r in rows.items():
        diff = r.kid_minus_ours
        dtxt = "-" if diff is None else (f"{diff.value:+.4f} {_interval(diff.ci, '+.4f')}"
                                         + (" *" if diff.excludes_zero else ""))
        fd = "-" if r.fd is None else f"{r.fd:.3f} {_interval(r.fd_ci, '.3f')}"
        L.append(f"| {SHAPE_TO_SHAPE_METHODS[k]} | {r.emd_mean:.4f} | {r.emd_max:.4f} | {r.coverage:.3f} | "
                 f"{r.kid:.4f} {_interval(r.kid_ci)} | {dtxt} | {fd} |")
    L += ["", "(* the interval of the difference from ours excludes 0)", ""]
    movers = [k for k in methods if k not in ("source", "generator_target")]
    best_emd = min(movers, key=lambda k: rows[k].emd_mean)
    best_kid = min(movers, key=lambda k: rows[k].kid)
    apart_of = {k: rows[k].kid_minus_ours is not None and rows[k].kid_minus_ours.excludes_zero for k in movers}
    apart = [SHAPE_TO_SHAPE_METHODS[k] for k in movers if k != "ours" and apart_of[k]]
    same = [SHAPE_TO_SHAPE_METHODS[k] for k in movers if k != "ours" and not apart_of[k]]
    L.append(f"Of the methods that deform: lowest mean EMD {SHAPE_TO_SHAPE_METHODS[best_emd]}, lowest KID "
             f"{SHAPE_TO_SHAPE_METHODS[best_kid]}. KID differs from ours beyond its interval for: "
             f"{', '.join(apart) or 'none'}; within it for: {', '.join(same) or 'none'}.")
    if "shapeflow" not in methods:
        L.append("ShapeFlow was not trained for this report (`--shapeflow-steps 0`).")
    elif sflow is not None:
        c = sflow.config  # ShapeFlowConfig's fields
        L.append(f"ShapeFlow: {sflow.steps} steps of {c.get('batch')} pairs x {c.get('points')} points "
                 f"(Chamfer {_fmt(sflow.loss_start, '.5f')} -> {_fmt(sflow.loss_end, '.5f')}; "
                 f"{c.get('code_dim')}-d codes, a {c.get('layers')}-layer velocity MLP of width {c.get('width')}, "
                 f"RK4 {c.get('ode_steps')} steps per leg), cached in `{sflow.path}`"
                 + (f", resumed at step {sflow.resumed_at}" if sflow.resumed_at else "") + ".")
    paper_fd = {k: v["fd"] for k, v in p["rows"].items()}
    paper_emd = {k: v["emd"] for k, v in p["rows"].items() if v["emd"] is not None}
    L += ["", f"The paper's table 1 ({p['space']}, its own classifier, data and frame; its values are not comparable "
          f"with these, only its orders are): FD {_order(paper_fd, _PAPER_S2S)}; EMD {_order(paper_emd, _PAPER_S2S)} "
          "(SP-GAN meshed has no EMD).", "", "![shape to shape](shape_to_shape.png)", ""]
    return L


def _lambda(sw: LambdaSweep) -> list[str]:
    p = PAPER["smoothing"]
    L = [_heading(6, "smoothing"), "",
         f"The paper's lambda: {', '.join(f'{v:g} ({k})' for k, v in p['lambda'].items())}, applied in SP-GAN's "
         "frame (assumed: shapes in the unit sphere; the paper does not state the frame). Ours applies in the "
         f"working frame ({sw.frame}), where scaling coordinates by s is exactly lambda / s^2; here r^2 = "
         f"{sw.r2:.4f} (median over the landmarks), so lambda_spgan = lambda / {sw.r2:.4f}. Switch jump: "
         f"along {sw.walks} random walks (the switch points stay those of the space's own lambda); EMD and the "
         f"Chamfer distance left at t = 1 (deformed source vs target, over source vs target): {len(sw.pairs)} "
         "pairs.", "",
         "| lambda (working frame) | lambda (SP-GAN frame) | switch jump mean | max | switches | EMD at t = 1 | "
         "Chamfer left at t = 1 |", "|---|---|---|---|---|---|---|"]
    for r in sw.rows:
        own = " (the space's)" if r.is_space_default else ""
        L.append(f"| {r.lambda_:.3g}{own} | {r.lambda_spgan:.3g} | {_fmt(r.switch_mean, '.6f')} | "
                 f"{_fmt(r.switch_max, '.6f')} | {r.switches} | {r.emd_mean:.4f} | {r.chamfer_left:.3f} |")
    return L + [""]


def _control(c: Control, base: Evaluation) -> list[str]:
    w = c.warp
    ls, lb = w.local_smoothness, base.local_smoothness
    en, eb = w.energy, base.energy
    paper = PAPER["local_smoothness"]["mean_energy"]
    L = ["## Control: the same landmarks under a warped generator G o f", "",
         f"`{w.space}`: G o f with f a smooth invertible nonlinear map of the latent space "
         f"(`generators.warp`, {w.warp}); the same shapes, curved latent paths. Geodesics and Phi are defined "
         "by the shapes, so ours should barely change; straight latent paths should get worse.", "",
         "| | this space | warped | warped / this |", "|---|---|---|---|",
         f"| geodesic / straight-line energy on the edges (mean) | {base.geodesics.ratio_mean:.3f} | "
         f"{w.geodesics.ratio_mean:.3f} | |"]
    for k, name in SMOOTHNESS_METHODS.items():
        here_k, base_k = ls.method(k).mean, lb.method(k).mean
        L.append(f"| local smoothness, {name}, mean | {base_k:.5f} | {here_k:.5f} | {here_k / base_k:.3f} |")
    for k, name in (("phi", "Phi"), ("harmonic", "harmonic extension"), ("barycentric", "barycentric latents")):
        e, b = en.part(k), eb.part(k)
        if e is not None and b is not None:
            L.append(f"| energy over the space, {name} | {b:.5f} | {e:.5f} | {e / b:.3f} |")
    L.append(f"| energy, Phi / barycentric | {eb.ratio:.3f} | {en.ratio:.3f} | |")
    here = {k: ls.method(k).mean for k in _PAPER_NAMES}
    L += ["", f"On the warped space, mean: {_order(here, _PAPER_NAMES)}"
          + (" (**the paper's order**)." if _same_order(here, paper) else
             (" (ours below Z-linear, not the paper's full order)." if here["ours"] < here["z_linear"]
              else " (**not the paper's order**).")),
          f" Ours changes by {100 * (ls.ours.mean / lb.ours.mean - 1):+.1f}% under the warp, Z-linear by "
          f"{100 * (ls.z_linear.mean / lb.z_linear.mean - 1):+.1f}%; Phi's energy by "
          f"{100 * (en.phi / eb.phi - 1):+.1f}%, the barycentric baseline's by "
          f"{100 * (en.barycentric / eb.barycentric - 1):+.1f}%.", ""]
    return L


def report_markdown(ev: Evaluation) -> str:
    """The report of what ``evaluate`` measured (``Evaluation.read`` of a metrics.json gives it too)."""
    secs = ev.seconds
    L = [f"# Evaluation of `{ev.space}`", "",
         f"{ev.landmarks} landmarks; seeds fixed (seed {ev.config['seed']}); every number recomputed by "
         "`shapespace eval`. Time per experiment (s): " + ", ".join(f"{k} {v}" for k, v in secs.items())
         + f" (total {sum(secs.values()):.0f} s).", ""]
    L += _phi(ev.phi)
    L += _smoothness(ev.local_smoothness)
    L += _energy(ev.energy)
    L += ["![energy maps](energy_maps.png)", ""]
    L += _remapping(ev.remapping)
    if ev.switch_blend is not None:
        L += _switch_blend(ev.switch_blend)
    L += _shape_to_shape(ev.shape_to_shape, ev.shapeflow)
    L += [_heading(5, "walks"), "", "![walks](walks.png)", ""]
    if ev.lambda_sweep is not None:
        L += _lambda(ev.lambda_sweep)
    if ev.control is not None and ev.control.warp is not None:
        L += _control(ev.control, ev)
    L += ["## Pictures", "", "The exploration map with landmark thumbnails:", "", "![teaser](teaser.png)", "",
          "Generated clouds at landmarks, colored by template index (correspondence):", "",
          "![point clouds](point_clouds.png)", ""]
    return "\n".join(L)
