"""What the CLI prints: sentences made from the library's results (the library returns data)."""

from __future__ import annotations

from pathlib import Path

from shapespace.evaluation.result import Evaluation, LocalSmoothness
from shapespace.space.build import STAGE_NAMES
from shapespace.space.export import Export
from shapespace.space.space import Space, SpaceInfo
from shapespace.space.storage.manifest import Manifest, UpdateRecord
from shapespace.space.storage.summary import SpaceSummary

#: landmark names ``info`` lists on its line; past it, the first and last few and a count
SHOWN_NAMES = 12


def names_phrase(names: list[str]) -> str:
    """The landmarks' names on one line: all of them up to ``SHOWN_NAMES``, else the first and
    last few and how many are left out (``info --json`` lists every one)."""
    if len(names) <= SHOWN_NAMES:
        return ", ".join(names)
    head, tail = names[:SHOWN_NAMES - 4], names[-2:]
    return (f"{', '.join(head)}, ... ({len(names) - len(head) - len(tail)} more), {', '.join(tail)} "
            f"({len(names)} in all; info --json lists them)")


def frames_phrase(n: int, fmt: str) -> str:
    """'12 OBJ frames', or for the asset format '12 frame files (each mesh's own file format)'."""
    return f"{n} frame files (each mesh's own file format)" if fmt == "asset" else f"{n} {fmt.upper()} frames"


def export_text(ex: Export, what: str, fmt: str) -> str:
    """One line: what an export wrote."""
    files = ", ".join(str(p) for k, p in ex.files.items() if k != "walk")
    folder = ex.frames[0].parent if ex.frames else "(none)"
    text = f"{what} in {ex.steps} steps: {frames_phrase(len(ex.frames), fmt)} in {folder}, {files}"
    if "walk" in ex.files:
        text += f"; replay with {ex.files['walk']}"
    return text


def deformation_text(ex: Export, target: str, fmt: str) -> str:
    return export_text(ex, f"deformed {ex.landmarks[0]} towards {target}", fmt)


def walk_text(ex: Export, n_points: int, fmt: str) -> str:
    cells = " -> ".join(ex.landmarks)
    return export_text(ex, f"walked {n_points} points through {len(ex.landmarks)} landmark cells ({cells})", fmt)


def summary_lines(s: SpaceSummary) -> list[str]:
    """The per-stage summaries of a manifest (finished stages only)."""
    lines = []
    if s.projection is not None:
        lines.append(f"  projection fit mean {s.projection.fit_mean:.4f} (max {s.projection.fit_max:.4f}) "
                     "of the bbox diagonal")
    if s.embedding is not None:
        lines.append(f"  embedding: minimum facet angle {s.embedding.min_angle_deg:.1f} deg")
    if s.geodesics is not None:
        g = s.geodesics
        lines.append(f"  {g.edges} edges; geodesic/linear energy mean {g.ratio_mean:.3f} "
                     f"(min {g.ratio_min:.3f}, max {g.ratio_max:.3f})")
    if s.phi is not None:
        for lv in s.phi.levels:
            if lv.energy_end is None:
                lines.append(f"  Phi ({s.phi.method}, {lv.level}): {lv.stopped}")
                continue
            rel = lv.relative_decrease
            lines.append(f"  Phi ({s.phi.method}, {lv.level} level, {lv.free_nodes} free nodes): "
                         f"{lv.stopped} after {lv.iterations} of {lv.max_iterations} iterations "
                         f"({lv.seconds or 0:.0f} s), energy {lv.energy_start:.5g} -> {lv.energy_end:.5g}"
                         + (f", last decrease {rel:.1e} over {lv.patience} iterations (tol {lv.tol:g})"
                            if rel is not None else ""))
    if s.cache is not None:
        c = s.cache
        parts = [f"Phi {c.energy:.5g}"]
        if c.harmonic_energy is not None:
            parts.append(f"harmonic extension {c.harmonic_energy:.5g}")
        parts.append(f"barycentric baseline {c.baseline_energy:.5g}")
        ratios = f"Phi / barycentric {c.energy_ratio:.3f}"
        if c.harmonic_energy is not None:
            ratios += (f", harmonic / barycentric {c.harmonic_ratio:.3f}, Phi / harmonic "
                       f"{c.energy / max(c.harmonic_energy, 1e-30):.3f}")
        lines.append(f"  Dirichlet energy: {', '.join(parts)} ({ratios})")
    return lines


def info_text(i: SpaceInfo) -> str:
    """``shapespace info``: a space at a glance (``Space.info``)."""
    lines = [f"{i.path}: {i.landmarks} landmarks, generator {i.generator.id}, "
             f"{i.triangles} facets, {i.edges} edges, FEM {i.fem_nodes} nodes / {i.fem_elements} elements",
             f"  space x in [{i.bounds[0][0]:.3f}, {i.bounds[1][0]:.3f}], "
             f"y in [{i.bounds[0][1]:.3f}, {i.bounds[1][1]:.3f}]",
             f"  landmarks: {names_phrase(list(i.names))}"]
    lines += summary_lines(i.summary)
    secs = ", ".join(f"{k} {v:.0f}s" for k, v in i.stage_seconds.items() if v is not None)
    lines.append(f"  stage times: {secs}")
    for rec in i.history:  # landmarks added or removed since the build
        lines.append(f"  {rec.at}: {'added' if rec.op == 'add' else 'removed'} {', '.join(rec.names)} "
                     f"({rec.seconds:.0f} s, {rec.facets_solved} facets solved, {rec.facets_kept} kept)")
    return "\n".join(lines)


def space_text(space: Space) -> str:
    return info_text(space.info())


def update_text(path: str | Path, rec: UpdateRecord) -> str:
    """One update of a space (an entry of its manifest's history)."""
    verb = "added" if rec.op == "add" else "removed"
    return (f"{path}: {verb} {', '.join(rec.names)} in {rec.seconds:.0f} s ({rec.landmarks} landmarks now); "
            f"{rec.edges_new} new edges ({rec.edges_kept} kept), {rec.facets_solved} facets solved "
            f"({rec.facets_kept} kept as they were)")


def location_text(mesh: str | Path, loc) -> str:
    """Where a mesh sits in a space (``space.locate.Location``)."""
    where = "in the space" if loc.inside else "FAR from the space"
    own = "" if loc.projection_fit is None else f"; its own projection fits {loc.projection_fit:.4f}"
    return (f"{mesh}: at ({loc.point[0]:.4f}, {loc.point[1]:.4f}), in the cell of {loc.name}; fit {loc.fit:.4f} of "
            f"the bbox diagonal, {loc.ratio:.2f} x the landmarks' own ({loc.landmark_fit:.4f}): {where}{own}")


def partial_text(path: str | Path, manifest: Manifest) -> str:
    """A space whose build stopped early (``--until``), from its manifest."""
    done = [s for s in STAGE_NAMES if s in manifest.stages]
    todo = [s for s in STAGE_NAMES if s not in done]
    lines = [f"{path}: {len(manifest.landmarks)} landmarks, generator {manifest.generator.id}; "
             f"stages done: {', '.join(done) or 'none'}"
             + (f"; to do: {', '.join(todo)} (run build to finish)" if todo else "")]
    return "\n".join(lines + summary_lines(manifest.summary))


def demo_lines(r: dict) -> list[str]:
    """The demo's results (``demo.run_demo``) as the lines it prints."""
    lines = []
    for cat, c in r["categories"].items():
        lines.append(f"{cat}: {c['meshes']} meshes in {c['folder']} (faces {min(c['faces'])}-{max(c['faces'])}, "
                     f"parts {min(c['parts'])}-{max(c['parts'])}), picture {c['picture']}")
        if "samples" in c:
            lines.append(f"{cat}: samples of the shipped generator in {c['samples']}")
    s = r["space"]
    lines.append(f"{s['category']} space: {s['path']} ({s['landmarks']} landmarks, {s['triangles']} facets, "
                 f"FEM {s['fem_nodes']} nodes; built in {s['build_seconds']:.0f} s); projection fit "
                 f"{s['projection_fit']:.4f} of the bbox diagonal; energy of Phi / barycentric "
                 f"baseline {s['energy_ratio']:.3f}")
    lines.append(f"{s['category']} space: map {s['map']}")
    lines.append(deformation_text(r["deformation"], r["deformation_target"], "obj"))
    lines.append(walk_text(r["walk"], r["walk_points"], "obj"))
    lines.append(f"summary: {r['summary_file']} (demo finished in {r['seconds']:.0f} s)")
    return lines


__all__ = ["SHOWN_NAMES", "deformation_text", "demo_lines", "export_text", "frames_phrase", "info_text", "names_phrase", "partial_text", "space_text", "summary_lines",
           "walk_text"]


def selection_text(n: int, total: int, skipped: list[dict], meshes: Path, out: Path) -> str:
    """What ``select`` wrote, and what it skipped."""
    lines = [f"selected {n} of {total - len(skipped)} usable meshes -> {meshes} (list in {out / 'selection.json'})"]
    if skipped:
        lines.append(f"skipped {len(skipped)} of {total} (reasons in {out / 'cache' / 'skipped.json'}), e.g. "
                     f"{skipped[0]['source']}: {skipped[0]['reason']}")
    return "\n".join(lines)


#: the local-smoothness methods ``eval`` prints, in its order
SMOOTHNESS_PRINTED = ("ours", "harmonic", "barycentric", "z_linear", "z_opt")


def _smoothness_phrase(ls: LocalSmoothness) -> str:
    return ", ".join(f"{k} {ls.method(k).mean:.5f}" for k in SMOOTHNESS_PRINTED)


def evaluation_text(ev: Evaluation, space: str | Path, out: str | Path) -> str:
    """What ``eval`` prints: where the report of ``space`` went (the folder ``out``) and the
    headline numbers of every experiment (the report and metrics.json hold the rest)."""
    en, rm, s2 = ev.energy, ev.remapping, ev.shape_to_shape
    w, wo = rm.with_, rm.without
    lines = [f"evaluated {space} -> {Path(out) / 'index.md'}, {Path(out) / 'metrics.json'}",
             f"  local smoothness (mean path energy): {_smoothness_phrase(ev.local_smoothness)}",
             f"  energy over the space: Phi {en.phi:.5f}, harmonic {en.harmonic:.5f}, barycentric "
             f"{en.barycentric:.5f} (Phi / barycentric {en.ratio:.3f})",
             f"  switch jump (Chamfer) along walks: with remapping mean {w.mean:.6f} max {w.max:.6f} "
             f"({w.switches} switches); without mean {wo.mean:.6f} max {wo.max:.6f} ({wo.switches})",
             "  shape to shape (EMD mean / coverage / KID [95% interval]): " + ", ".join(
                 f"{k} {r.emd_mean:.4f} / {r.coverage:.2f} / {r.kid:.4f} [{r.kid_ci[0]:.4f}, {r.kid_ci[1]:.4f}]"
                 for k, r in s2.rows().items())]
    if ev.warp is not None:
        lines.append(f"  control warp ({ev.warp.space}): local smoothness {_smoothness_phrase(ev.warp.local_smoothness)}"
                     f"; energy Phi / barycentric {ev.warp.energy.ratio:.3f}")
    lines.append(f"  seconds per experiment: {ev.seconds} (total {sum(ev.seconds.values()):.0f} s)")
    return "\n".join(lines)
