"""Detail-preserving flow against the plain RBF flow, shape to shape on real chairs.

Each pair (A, B) of real chairs (../shared/data/real/chairs, several with thin legs and
spindles) is deformed A -> B with ``deform_between`` (short projection and geodesic); the same
clouds then drive the flow with ``FlowConfig(preserve_detail=True)``. Measured against A's own
mesh at t = 1/3, 2/3, 1 (pooled over pairs):

- edge strain: mean and 95th percentile of |edge length ratio - 1|;
- face stretch: mean and 95th percentile of |F - R| (each face's deformation gradient against
  the nearest rotation, ``detail.face_stretch``);
- face flips (normals turned over against the undeformed mesh), at t = 1;
- stretch and flips are taken over well-shaped faces: real meshes carry needles (height under
  a thousandth of the longest edge, ``detail.face_quality`` < 1e-3; 4 of ChairNoArms1's 1383
  faces, 157 of ChairNoArms10's 11 156) whose deformation gradient and normal are rounding: four
  needles made ChairNoArms1's mean stretch 0.57 where its other faces average 0.04. Needle
  flips are counted in a column of their own, the mean stretch over all faces beside it;
- fidelity at t = 1: Chamfer (mean NN distance, both ways averaged) of 2048 surface samples of
  the deformed mesh to the target cloud G(z_B), and EMD of 1024 samples to 1024 of mesh B;
- speed: steps/s of ``advect`` over 180 steps on the 20 960-vertex mesh of bench_deform.py.

A sweep over the detail scale and iterations is printed first (the trade-off that chose the
defaults), then the table for the defaults. Self-intersections are not counted.

With ``--space SPACE`` (a built space of real chairs) the runs are instead random Delaunay
edges of the space, each landmark's mesh deformed to its neighbour along the straight 2D path
(the space's own clouds, as ``Space.deform`` and the explorer use), and then random free-form
walks through it (each shown mesh measured against its own undeformed landmark mesh).

    python benchmarks/bench_detail.py [--threads 2] [--pairs A:B ...] [--film docs/images/x.png]
    python benchmarks/bench_detail.py --space runs/chairs22.space [--edges 12] [--walks 3] --no-sweep
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from shapespace.deform import FlowConfig, advect, deform_between, path_clouds
from shapespace.deform.detail import edge_strain, face_flips, face_quality, face_stretch
from shapespace.explorer.session import SessionConfig
from shapespace.generators import load_generator
from shapespace.geometry import chamfer_distance, emd, sample_surface
from shapespace.landmarks.geodesics import GeodesicConfig
from shapespace.landmarks.projection import quick_config
from shapespace.meshes import load_mesh

CHAIRS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "chairs"
PAIRS = ["ChairArms2:ChairArms8", "ChairNoArms15:ChairNoArms5", "ChairArms4:ChairNoArms10", "ChairNoArms10:ChairArms4",
         "ChairNoArms1:ChairNoArms2"]
NEEDLE = 1e-3  # face_quality below this: a needle, left out of stretch and flips


class Tally:
    """Distortion of deformed frames of one rest mesh after another, pooled."""

    def __init__(self):
        self.strain, self.stretch, self.stretch_all, self.cham, self.emd = [], [], [], [], []
        self.flips = self.needle_flips = 0

    def shape(self, mesh, x) -> None:
        """Edge strain and face stretch of positions x (V, 3) of ``mesh``."""
        self.strain.append(edge_strain(mesh.vertices, mesh.faces, x))
        self.stretch.append(face_stretch(mesh.vertices, mesh.faces, x, min_quality=NEEDLE))
        self.stretch_all.append(face_stretch(mesh.vertices, mesh.faces, x))

    def flipped(self, mesh, x) -> None:
        good = face_flips(mesh.vertices, mesh.faces, x, min_quality=NEEDLE)
        self.flips += good
        self.needle_flips += face_flips(mesh.vertices, mesh.faces, x) - good

    def result(self) -> dict:
        es, fs, fa = (np.concatenate(v) for v in (self.strain, self.stretch, self.stretch_all))
        return {"strain": es.mean(), "strain95": np.percentile(es, 95), "stretch": fs.mean(),
                "stretch95": np.percentile(fs, 95), "flips": self.flips, "needle_flips": self.needle_flips,
                "stretch_all": fa.mean(), "chamfer": np.mean(self.cham),
                "emd": np.mean(self.emd) if self.emd else float("nan")}


def needles(meshes) -> str:
    """'k of F faces are needles (per mesh ...)' over the distinct meshes."""
    seen = {id(m): m for m in meshes}.values()
    per = {m.name: (int((face_quality(m.vertices, m.faces) < NEEDLE).sum()), len(m.faces)) for m in seen}
    n, total = sum(k for k, _ in per.values()), sum(f for _, f in per.values())
    detail = ", ".join(f"{name} {k}/{f}" for name, (k, f) in per.items())
    return f"{n} of {total} faces are needles (quality < {NEEDLE:g}: {detail})"


def rbf_deformations(G, pairs, steps, cache: Path | None):
    out = []
    for pair in pairs:
        a_name, b_name = pair.split(":")
        a = load_mesh(CHAIRS / f"{a_name}.obj", forward="+x")
        b = load_mesh(CHAIRS / f"{b_name}.obj", forward="+x")
        f = cache / f"{a_name}_{b_name}_{steps}.npz" if cache else None
        if f is not None and f.exists():
            clouds = torch.from_numpy(np.load(f)["clouds"])
        else:
            d = deform_between(a, b, G, steps=steps, flow=FlowConfig(),
                               projection=quick_config(iterations=100, restarts=1),
                               geodesic=GeodesicConfig(init_nodes=6, max_nodes=8, iterations=60), progress=False)
            clouds = d.clouds
            if f is not None:
                f.parent.mkdir(parents=True, exist_ok=True)
                np.savez(f, clouds=clouds.numpy())
        out.append((a, b, clouds))
    return out


def space_runs(space_path: Path, n_edges: int, steps: int, seed: int = 0):
    """(mesh i, mesh j, clouds) of ``n_edges`` random Delaunay edges of a built space: the
    clouds along the straight 2D path i -> j (what ``Space.deform`` and the explorer use)."""
    from shapespace.space import Space, resample_path

    space = Space.load(space_path)
    rng = np.random.default_rng(seed)
    edges = space.edges[rng.permutation(len(space.edges))[:n_edges]]
    out = []
    for i, j in edges:
        x = resample_path(np.stack([space.positions[i], space.positions[j]]), steps)
        out.append((space.meshes[i], space.meshes[j], space.clouds_at(x)))
    return space, out


def measure_walks(space, polylines, steps: int, flow: FlowConfig) -> dict:
    """Free-form walks through the space: each shown mesh against its own undeformed landmark
    mesh at the middle and the end of its segment (strain, stretch), its flips at the end, and
    the Chamfer distance of its last frame to the cloud there."""
    from shapespace.space import resample_path

    tally = Tally()
    for pts in polylines:
        clouds = space.clouds_at(resample_path(pts, steps))
        for seg in space.walk(pts, steps, flow=flow):
            m = space.meshes[seg.landmark]
            fr = seg.frames.double().numpy()
            for t in {len(fr) // 2, len(fr) - 1}:
                tally.shape(m, fr[t])
            tally.flipped(m, fr[-1])
            smp = sample_surface(fr[-1], m.faces, 2048, seed=0)
            tally.cham.append(float(chamfer_distance(torch.from_numpy(smp).float(), clouds[seg.stop - 1].float(),
                                                     squared=False, reduction="mean")))
    return tally.result()


def measure(runs, flow: FlowConfig) -> dict:
    tally = Tally()
    for a, b, clouds in runs:
        fr = advect(a.vertices, clouds, flow, faces=a.faces).double().numpy()
        T = len(fr) - 1
        for t in (T // 3, 2 * T // 3, T):
            tally.shape(a, fr[t])
        tally.flipped(a, fr[T])
        s = sample_surface(fr[T], a.faces, 2048, seed=0)
        tally.cham.append(float(chamfer_distance(torch.from_numpy(s).float(), clouds[-1].float(), squared=False,
                                                 reduction="mean")))
        tally.emd.append(emd(sample_surface(fr[T], a.faces, 1024, seed=1),
                             sample_surface(b.vertices, b.faces, 1024, seed=2)))
    return tally.result()


def speed(flow: FlowConfig, G) -> float:
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_deform import test_mesh

    from shapespace.shapes import generate

    v, f = test_mesh()
    shapes = [generate("chair", 1_000_003), generate("chair", 1_000_011)]
    pts = torch.stack([torch.from_numpy(sample_surface(s.vertices, s.faces, 2048, seed=0)).float() for s in shapes])
    with torch.no_grad():
        z = G.encoder(pts)[0]
    clouds = path_clouds(G, z, 180)
    advect(v, clouds[:7], flow, faces=f)  # warm-up (and the detail factorisation, cached)
    t0 = time.perf_counter()
    advect(v, clouds, flow, faces=f)
    return 180 / (time.perf_counter() - t0)


def row(name: str, m: dict) -> str:
    return (f"| {name} | {m['strain']:.4f} | {m['strain95']:.4f} | {m['stretch']:.4f} | {m['stretch95']:.4f} | "
            f"{m['flips']} | {m['needle_flips']} | {m['stretch_all']:.4f} | {m['chamfer']:.5f} | {m['emd']:.5f} |")


HEAD = ("| flow | edge strain mean | edge strain p95 | stretch mean | stretch p95 | flips | needle flips "
        "| stretch mean, all faces | Chamfer to cloud | EMD to target |\n|---|---|---|---|---|---|---|---|---|---|")


def film(runs, flow: FlowConfig, path: str, n: int = 5) -> None:
    from shapespace.render import default_camera, filmstrip, render_mesh, save_png

    a, b, clouds = runs[0]
    cam = default_camera("chair")
    rows = []
    for name, cfg in (("RBF", FlowConfig()), ("detail", flow)):
        fr = advect(a.vertices, clouds, cfg, faces=a.faces).numpy()
        pick = np.linspace(0, len(fr) - 1, n).round().astype(int)
        tiles = [render_mesh(fr[t], a.faces, camera=cam, size=(220, 220)) for t in pick]
        tiles.append(render_mesh(b.vertices, b.faces, camera=cam, size=(220, 220)))
        labels = [f"{name} t={t / (len(fr) - 1):.2f}" for t in pick] + ["target"]
        rows.append(filmstrip(tiles, labels))
    save_png(path, np.concatenate(rows, axis=0))
    print(f"# filmstrip {a.name} -> {b.name}: {path}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=90)
    ap.add_argument("--pairs", nargs="+", default=PAIRS, help="A:B file stems of real chairs")
    ap.add_argument("--cache", default=os.environ.get("BENCH_DETAIL_CACHE"), help="folder caching the clouds")
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--film", help="write the RBF vs detail filmstrip of the first pair here")
    ap.add_argument("--space", type=Path, help="a built space of real chairs: its Delaunay edges and walks "
                                               "instead of --pairs")
    ap.add_argument("--edges", type=int, default=12, help="--space: random Delaunay edges deformed end to end")
    ap.add_argument("--walks", type=int, default=3, help="--space: random free-form walks")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    if not CHAIRS.is_dir():
        sys.exit(f"no real chairs at {CHAIRS}")
    G = load_generator("chair")
    t0 = time.perf_counter()
    if a.space:
        space, runs = space_runs(a.space, a.edges, a.steps)
        print(f"# detail-preserving flow on {a.space}: {len(runs)} random Delaunay edges of {len(space.edges)}, "
              f"{a.steps} steps; torch {torch.__version__}, {a.threads} threads")
    else:
        runs = rbf_deformations(G, a.pairs, a.steps, Path(a.cache) if a.cache else None)
        nv = sum(len(r[0].vertices) for r in runs)
        print(f"# detail-preserving flow: {len(runs)} real-chair pairs ({', '.join(a.pairs)}; {nv} vertices), "
              f"{a.steps} steps, clouds in {time.perf_counter() - t0:.0f} s; torch {torch.__version__}, "
              f"{a.threads} threads")
    meshes = [r[0] for r in runs]
    base = measure(runs, FlowConfig())
    default = FlowConfig(preserve_detail=True)
    # the library's iterations, and the explorer's (SessionConfig.detail_iterations)
    iters = (default.detail_iterations, SessionConfig().detail_iterations)
    if a.space:
        from shapespace.evaluation.experiments import random_polylines

        polys = random_polylines(space, a.walks, 4, np.random.default_rng(1))
        flow = space.flow
        print(f"\n## {a.walks} free-form walks ({2 * a.steps} steps; each shown mesh against its own landmark mesh, "
              f"EMD not applicable; {needles(space.meshes)})\n")
        print(HEAD)
        print(row("RBF only", measure_walks(space, polys, 2 * a.steps, replace(flow, preserve_detail=False))))
        for it in iters:
            cfg = replace(flow, preserve_detail=True, detail_iterations=it, detail_scale=default.detail_scale)
            print(row(f"detail-preserving, {it} it", measure_walks(space, polys, 2 * a.steps, cfg)), flush=True)
    if not a.no_sweep:
        print("\n## sweep (detail scale x iterations)\n")
        print(HEAD)
        print(row("RBF", base))
        for scale in (0.02, 0.05, 0.1, 0.2):
            for it in (1, 2, 4):
                m = measure(runs, replace(default, detail_scale=scale, detail_iterations=it))
                print(row(f"detail scale {scale:g}, {it} it", m), flush=True)
    dets = {it: measure(runs, replace(default, detail_iterations=it)) for it in iters}
    det = dets[default.detail_iterations]
    print(f"\n## defaults{' over the space edges' if a.space else ''} (detail_scale {default.detail_scale:g}, "
          f"detail_iterations {default.detail_iterations}; {needles(meshes)})\n")
    print(HEAD.replace("| EMD to target |\n|---|", "| EMD to target | steps/s (20 960 v) |\n|---|---|"))
    s_rbf, s_det = speed(FlowConfig(), G), speed(default, G)
    print(row("RBF only", base) + f" {s_rbf:.0f} |")
    for it, m in dets.items():
        print(row(f"detail-preserving, {it} it", m) + (f" {s_det:.1f} |" if m is det else " |"))
    r = {k: (base[k] / det[k] if det[k] else float("inf")) for k in ("strain", "strain95", "stretch", "stretch95")}
    print(f"| ratio ({default.detail_iterations} it) | {r['strain']:.2f}x lower | {r['strain95']:.2f}x lower | "
          f"{r['stretch']:.2f}x lower | {r['stretch95']:.2f}x lower | {base['flips']} -> {det['flips']} | "
          f"{base['needle_flips']} -> {det['needle_flips']} | {base['stretch_all']:.3f} -> {det['stretch_all']:.3f} | "
          f"{100 * (det['chamfer'] / base['chamfer'] - 1):+.1f}% | {100 * (det['emd'] / base['emd'] - 1):+.1f}% | "
          f"{s_rbf / s_det:.1f}x slower |")
    goal = min(r.values()) >= 2 and det["chamfer"] <= 1.1 * base["chamfer"] and det["emd"] <= 1.1 * base["emd"]
    print(f"\ngoal (distortion >= 2x lower on all four, fidelity <= 10% worse): {'met' if goal else 'not met'}; "
          f"flips on well-shaped faces {'no more' if det['flips'] <= base['flips'] else 'more'} than the RBF flow's")
    if a.film:
        film(runs, default, a.film)


if __name__ == "__main__":
    main()
