"""The paper's evaluations (section 7) on any space, as one report (``shapespace eval``).

1. Local smoothness of Phi (table 2): random straight 2D paths, each as long as half the
   bounding-box diagonal of the Delaunay facet it starts in; the discrete Dirichlet energy
   (``geodesics`` module docstring) of the path through Phi (the cached node clouds, as
   inference sees them) versus the straight latent path between the same end latents
   (Z-linear) and an optimised latent geodesic between them (Z-opt).
2. Energy over the space (figure 7): log-energy density of Phi and of the barycentric-latent
   baseline, one color scale.
3. Boundary remapping (table 3): at random Delaunay edges, the Chamfer distance between the two
   deforming meshes where the shown mesh switches: at the switch point t* (with remapping)
   and at t = 0.5 (without).
4. Shape to shape (table 1): for random landmark pairs, EMD between the deformed source at
   t = 1 and the target mesh, and Frechet distances (t = 0.5, 1) between classifier features of
   the deformed shapes and of the landmark collection; for our deformation through the space,
   the deformation along the straight latent path, and the generator's own clouds meshed by
   marching cubes (scikit-image) over a splatted density.
5. Free-form walks (figure 10): filmstrips of random walks from landmarks.

Seeds are fixed (``EvalConfig.seed``); every number is recomputed. Shapes: P surface samples.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.store.atomic import write_json
from shapespace.deform import advect, path_clouds
from shapespace.errors import InputError
from shapespace.generators.base import decode
from shapespace.landmarks.geodesics import GeodesicConfig, linear_path, optimize_geodesics, path_energy
from shapespace.geometry import emd, sample_surface
from shapespace.render import (colormap, filmstrip, image_grid, render_mesh, render_points, save_png, space_map,
                               template_colors)
from shapespace.deform.switching import switch_point
from shapespace.space.export import space_camera

log = logging.getLogger(__name__)


@dataclass
class EvalConfig:
    seed: int = 0
    paths: int = 24  # experiment 1
    path_nodes: int = 16  # segments per path
    path_scale: float = 0.5  # path length / the facet's bounding-box diagonal
    geodesic: GeodesicConfig = field(default_factory=lambda: GeodesicConfig(iterations=120, subdivide_every=60,
                                                                            init_nodes=8, max_nodes=16))
    switch_edges: int = 10  # experiment 3
    pairs: int = 8  # experiment 4
    samples: int = 1024  # surface samples for EMD and features
    steps: int = 180  # flow steps of deformations and walks
    grid: int = 64  # marching-cubes resolution of the meshed-generator baseline
    walks: int = 3  # experiment 5


def _segment_energy(clouds: torch.Tensor) -> float:
    """Discrete Dirichlet energy of clouds (K+1, N, 3) along a path: K sum_k mean_i |d|^2."""
    d = (clouds[1:] - clouds[:-1]).double().square().sum(-1).mean(-1)
    return float((len(clouds) - 1) * d.sum())


def random_paths(space, n: int, scale: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 2, 2) straight paths inside the space, each starting in a facet chosen by area, as
    long as ``scale`` times that facet's bounding-box diagonal (shortened to stay inside)."""
    pos, tri = space.positions, space.triangles
    p = pos[tri]
    area = 0.5 * np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    out = []
    while len(out) < n:
        f = rng.choice(len(tri), p=area / area.sum())
        w = rng.dirichlet(np.ones(3))
        a = w @ p[f]
        L = scale * np.linalg.norm(p[f].max(0) - p[f].min(0))
        th = rng.uniform(0, 2 * np.pi)
        for _ in range(8):
            b = a + L * np.array([np.cos(th), np.sin(th)])
            try:
                space.fem.locate(b[None])
                out.append(np.stack([a, b]))
                break
            except InputError:
                L *= 0.6
    return np.stack(out)


def local_smoothness(space, generator, cfg: EvalConfig, rng: np.random.Generator, progress: bool = True) -> dict:
    paths = random_paths(space, cfg.paths, cfg.path_scale, rng)
    K = cfg.path_nodes
    t = np.linspace(0, 1, K + 1)[:, None]
    ours, ends = [], []
    for a, b in paths:
        x = a * (1 - t) + b * t
        ours.append(_segment_energy(space.clouds_at(x)))
        ends.append(space.latents_at(np.stack([a, b])))
    # the baseline along the same 2D paths: G at the barycentric blend of the facet's landmark latents
    from scipy.spatial import Delaunay

    tri = Delaunay(space.positions)
    bary = []
    for a, b in paths:
        x = a * (1 - t) + b * t
        s_ = tri.find_simplex(x)
        T = tri.transform[s_]
        lam = np.einsum("pij,pj->pi", T[:, :2], x - T[:, 2])
        w = torch.from_numpy(np.column_stack([lam, 1 - lam.sum(1)])).float()
        zb = torch.einsum("pk,pk...->p...", w, space.latents[tri.simplices[s_]].float())
        with torch.no_grad():
            bary.append(_segment_energy(decode(generator, zb)))
    z = torch.stack(ends).float()  # (n, 2, *S)
    with torch.no_grad():
        lin = path_energy(generator, linear_path(z[:, 0], z[:, 1], K + 1)).cpu().numpy()
    geo = optimize_geodesics(generator, z[:, 0], z[:, 1], cfg.geodesic, progress=progress)
    ours = np.array(ours)
    res = {}
    for name, e in (("ours", ours), ("z_opt", geo.energy), ("z_linear", lin), ("barycentric", np.array(bary))):
        res[name] = {"mean": float(np.mean(e)), "max": float(np.max(e)),
                     "mean_ratio_to_linear": float(np.mean(e / np.maximum(lin, 1e-30)))}
    res["paths"] = int(len(paths))
    res["ours_below_linear"] = float(np.mean(ours < lin))
    res["ours_below_opt"] = float(np.mean(ours < geo.energy))
    return res


def energy_maps(space, size: int = 480) -> tuple[np.ndarray, dict]:
    """Side-by-side log-energy maps (Phi | baseline) with a color bar, and the totals."""
    from shapespace.store.files import load_npz

    c = load_npz(space.path / "cache.npz")
    lp, lb = np.log(np.maximum(c["density"], 1e-30)), np.log(np.maximum(c["baseline_density"], 1e-30))
    lo, hi = float(min(lp.min(), lb.min())), float(max(lp.max(), lb.max()))
    maps = [space_map(space, size=size, heat=lp, vmin=lo, vmax=hi, labels=False, title="Phi (ours)"),
            space_map(space, size=size, heat=lb, vmin=lo, vmax=hi, labels=False, title="barycentric latents")]
    grid = image_grid(maps, ncols=2)
    bar = np.ones((36, grid.shape[1], 3))
    bar[6:20, 16:-16] = colormap(np.linspace(lo, hi, grid.shape[1] - 32))[None]
    from PIL import Image, ImageDraw

    pil = Image.fromarray((bar * 255).astype(np.uint8))
    d = ImageDraw.Draw(pil)
    d.text((16, 22), f"log energy density {lo:.2f}", fill=(0, 0, 0))
    d.text((grid.shape[1] - 60, 22), f"{hi:.2f}", fill=(0, 0, 0))
    e_phi, e_base = float((c["density"] * space.fem.area).sum()), float((c["baseline_density"] * space.fem.area).sum())
    return np.concatenate([grid, np.asarray(pil)]), {"phi": e_phi, "baseline": e_base, "ratio": e_phi / e_base}


def remapping(space, generator, cfg: EvalConfig, rng: np.random.Generator, progress: bool = True) -> dict:
    from shapespace.space import SpaceConfig
    from shapespace.store.files import load_npz

    geo = torch.from_numpy(load_npz(space.path / "geodesics.npz")["nodes"])
    sc = SpaceConfig.from_dict(space.manifest["config"]).switch
    edges = rng.choice(len(space.edges), size=min(cfg.switch_edges, len(space.edges)), replace=False)
    with_r, without = [], []
    for e in tqdm(edges, desc="switch points", disable=not progress, leave=False):
        i, j = space.edges[e]
        sp = switch_point(space.meshes[i], space.meshes[j], geo[e], generator, sc)
        with_r.append(sp.d_star)
        without.append(sp.d_half)
    w, wo = np.array(with_r), np.array(without)
    return {"edges": int(len(edges)), "with_remapping": {"mean": float(w.mean()), "max": float(w.max())},
            "without_remapping": {"mean": float(wo.mean()), "max": float(wo.max())},
            "edges_improved": float(np.mean(w < wo - 1e-12))}


def mesh_cloud(points: np.ndarray, grid: int = 64, sigma: float = 1.2):
    """A surface through a point cloud (N, 3): marching cubes of its Gaussian-splatted density
    at the level that keeps the density's mode shape (scikit-image). Returns (V, 3), (F, 3)."""
    from scipy.ndimage import gaussian_filter
    from skimage.measure import marching_cubes

    p = np.asarray(points, dtype=np.float64)
    lo, hi = p.min(0), p.max(0)
    pad = 0.08 * (hi - lo).max()
    lo, hi = lo - pad, hi + pad
    h = (hi - lo).max() / (grid - 1)
    dims = np.ceil((hi - lo) / h).astype(int) + 1
    vol = np.zeros(dims)
    idx = np.clip(((p - lo) / h).round().astype(int), 0, dims - 1)
    np.add.at(vol, tuple(idx.T), 1.0)
    vol = gaussian_filter(vol, sigma)
    level = 0.3 * np.percentile(vol[tuple(idx.T)], 50)
    v, f, _, _ = marching_cubes(vol, level=level)
    return v * h + lo, f.astype(np.int64)


def shape_to_shape(space, generator, classifier, cfg: EvalConfig, rng: np.random.Generator,
                   progress: bool = True) -> tuple[dict, list]:
    from shapespace.classifier import features, frechet_distance

    n = len(space.names)
    pairs = []
    while len(pairs) < min(cfg.pairs, n * (n - 1)):
        i, j = rng.choice(n, 2, replace=False)
        if (i, j) not in pairs:
            pairs.append((int(i), int(j)))
    samp = lambda v, f, s: sample_surface(v, f, cfg.samples, seed=s)  # noqa: E731
    target = {j: samp(space.meshes[j].vertices, space.meshes[j].faces, 1) for _, j in pairs}
    collection = np.stack([samp(m.vertices, m.faces, 2) for m in space.meshes])
    methods = ("ours", "z_linear", "generator_meshed")
    emds = {m: [] for m in methods}
    clouds_at = {m: {0.5: [], 1.0: []} for m in methods}
    film = []
    half = cfg.steps // 2
    for i, j in tqdm(pairs, desc="shape to shape", disable=not progress, leave=False):
        mi = space.meshes[i]
        d = space.deform(i, j, steps=cfg.steps)
        lin = path_clouds(generator, linear_path(space.latents[i:i + 1], space.latents[j:j + 1], 2)[0], cfg.steps)
        fl = advect(mi.vertices, lin, space.flow_config())
        zm = space.latents_at(0.5 * (space.positions[i] + space.positions[j]))[0]
        with torch.no_grad():
            gen = {0.5: decode(generator, zm[None])[0].numpy(), 1.0: decode(generator, space.latents[j:j + 1])[0].numpy()}
        for m, frames in (("ours", d.frames), ("z_linear", fl)):
            for t, k in ((0.5, half), (1.0, cfg.steps)):
                clouds_at[m][t].append(samp(frames[k].numpy(), mi.faces, 3))
        for t in (0.5, 1.0):
            v, f = mesh_cloud(gen[t], cfg.grid)
            clouds_at["generator_meshed"][t].append(samp(v, f, 3))
            if t == 1.0:
                recon = (v, f)
        for m in methods:
            emds[m].append(float(emd(clouds_at[m][1.0][-1], target[j])))
        if len(film) < 3:
            film.append((i, j, d, fl, recon))
    fc = features(classifier, collection)
    res = {"pairs": [list(p) for p in pairs], "emd": {}, "frechet": {}}
    for m in methods:
        res["emd"][m] = {"mean": float(np.mean(emds[m])), "max": float(np.max(emds[m]))}
        res["frechet"][m] = {str(t): frechet_distance(features(classifier, np.stack(clouds_at[m][t])), fc)
                             for t in (0.5, 1.0)}
    return res, film


def walk_filmstrips(space, cfg: EvalConfig, rng: np.random.Generator, camera) -> list[np.ndarray]:
    from shapespace.space import resample_path

    strips = []
    for w in range(cfg.walks):
        k = int(rng.integers(len(space.names)))
        pts = [space.positions[k]] + [p[0, 1] for p in [random_paths(space, 1, 1.0, rng) for _ in range(2)]]
        pts = np.stack(pts)
        segs = space.walk(pts, cfg.steps)
        seg_of = {t: s for s in segs for t in range(s.start, s.stop)}
        tiles, labels = [], []
        for u in (0, 0.25, 0.5, 0.75, 1.0):
            t = int(round(u * cfg.steps))
            s = seg_of[t]
            tiles.append(render_mesh(s.frames[t - s.start].numpy(), space.meshes[s.landmark].faces, camera=camera,
                                     size=(200, 200)))
            labels.append(f"t={u:.2f} {space.names[s.landmark]}")
        end = int(space.nearest_landmark(resample_path(pts, cfg.steps)[-1:])[0])
        tiles.append(render_mesh(space.meshes[end].vertices, space.meshes[end].faces, camera=camera, size=(200, 200)))
        labels.append(f"nearest: {space.names[end]}")
        strips.append(filmstrip(tiles, labels))
    return strips


def teaser(space, camera, size: int = 960, thumb: int = 110) -> np.ndarray:
    """The exploration map with a thumbnail of every landmark beside it (the paper's teaser)."""
    from PIL import Image

    base = Image.fromarray(space_map(space, size=size, margin=thumb // 2 + 20, labels=False))
    pos = space.positions
    lo, hi = pos.min(0), pos.max(0)
    margin = thumb // 2 + 20
    scale = (size - 2 * margin) / (hi - lo).max()
    center = (lo + hi) / 2
    for k, m in enumerate(space.meshes):
        img = Image.fromarray(render_mesh(m.vertices, m.faces, camera=camera, size=(thumb, thumb), supersample=1))
        x = size / 2 + (pos[k, 0] - center[0]) * scale
        y = size / 2 - (pos[k, 1] - center[1]) * scale
        # only the shape's pixels: the map stays visible around it
        mask = Image.fromarray(((np.asarray(img) < 248).any(axis=2) * 255).astype(np.uint8))
        base.paste(img, (int(np.clip(x - thumb / 2, 0, size - thumb)), int(np.clip(y - thumb / 2, 0, size - thumb))),
                   mask)
    return np.asarray(base)


def evaluate(space, generator, out: str | Path, config: EvalConfig | None = None, classifier=None,
             progress: bool = True) -> dict:
    """Run the five experiments on ``space``; writes out/index.md, out/metrics.json and PNGs."""
    from shapespace.classifier import load_classifier

    cfg = config or EvalConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for p in generator.parameters():
        p.requires_grad_(False)
    classifier = classifier or load_classifier()
    cam = space_camera(space)
    seconds, metrics = {}, {"space": str(space.path), "landmarks": len(space.names), "config": asdict(cfg)}

    def timed(name, fn):
        t0 = time.time()
        r = fn()
        seconds[name] = round(time.time() - t0, 1)
        return r

    metrics["local_smoothness"] = timed("local_smoothness", lambda: local_smoothness(
        space, generator, cfg, np.random.default_rng(cfg.seed), progress))
    img, metrics["energy"] = timed("energy", lambda: energy_maps(space))
    save_png(out / "energy_maps.png", img)
    metrics["remapping"] = timed("remapping", lambda: remapping(space, generator, cfg,
                                                                np.random.default_rng(cfg.seed + 1), progress))
    s2s, film = timed("shape_to_shape", lambda: shape_to_shape(space, generator, classifier, cfg,
                                                                np.random.default_rng(cfg.seed + 2), progress))
    metrics["shape_to_shape"] = s2s
    rows = []
    for i, j, d, fl, recon in film:
        mi, mj = space.meshes[i], space.meshes[j]
        pick = np.linspace(0, cfg.steps, 5).round().astype(int)
        tiles = [render_mesh(d.frames[t].numpy(), mi.faces, camera=cam, size=(180, 180)) for t in pick]
        tiles += [render_mesh(mj.vertices, mj.faces, camera=cam, size=(180, 180)),
                  render_mesh(fl[-1].numpy(), mi.faces, camera=cam, size=(180, 180)),
                  render_mesh(recon[0], recon[1], camera=cam, size=(180, 180))]
        labels = [f"t={t / cfg.steps:.2f}" for t in pick] + [f"target {space.names[j]}", "z-linear t=1",
                                                              "G meshed t=1"]
        rows.append(filmstrip(tiles, labels))
    save_png(out / "shape_to_shape.png", image_grid(rows, ncols=1))
    strips = timed("walks", lambda: walk_filmstrips(space, cfg, np.random.default_rng(cfg.seed + 3), cam))
    save_png(out / "walks.png", image_grid(strips, ncols=1))
    save_png(out / "teaser.png", timed("teaser", lambda: teaser(space, cam)))
    cols = template_colors(generator.template.cpu().numpy()) if hasattr(generator, "template") else None
    lm = space.fem.landmark >= 0
    pts = space.clouds[np.flatnonzero(lm)[: min(6, int(lm.sum()))]].numpy()
    save_png(out / "point_clouds.png", image_grid([render_points(p, cols, camera=cam, size=(200, 200)) for p in pts],
                                                  ncols=len(pts), labels=space.names[: len(pts)]))
    metrics["seconds"] = seconds
    write_json(out / "metrics.json", metrics)
    (out / "index.md").write_text(report_markdown(metrics))
    return metrics


def report_markdown(m: dict) -> str:
    ls, en, rm, s2 = m["local_smoothness"], m["energy"], m["remapping"], m["shape_to_shape"]
    L = [f"# Evaluation of `{m['space']}`", "",
         f"{m['landmarks']} landmarks; seeds fixed (seed {m['config']['seed']}); every number recomputed by "
         "`shapespace eval`. Time per experiment (s): "
         + ", ".join(f"{k} {v}" for k, v in m["seconds"].items()) + ".", "",
         "## 1. Local smoothness of Phi (paper table 2)", "",
         f"{ls['paths']} random straight paths in the space (half the bounding-box diagonal of the facet they "
         "start in); Dirichlet energy of the path mapped through Phi, of the straight latent path between the "
         "same end latents, and of an optimised latent geodesic between them.", "",
         "| method | mean energy | max energy | mean ratio to Z-linear |", "|---|---|---|---|"]
    for k, name in (("ours", "ours (Phi)"), ("z_opt", "Z-opt"), ("z_linear", "Z-linear"),
                    ("barycentric", "barycentric latents (same 2D path)")):
        L.append(f"| {name} | {ls[k]['mean']:.5f} | {ls[k]['max']:.5f} | {ls[k]['mean_ratio_to_linear']:.3f} |")
    order = "ours < Z-opt < Z-linear" if ls["ours"]["mean"] < ls["z_opt"]["mean"] < ls["z_linear"]["mean"] else None
    L += ["", "The paper: mean 1.071 (ours) < 1.144 (Z-opt) < 1.267 (Z-linear). "
          + (f"Same order here ({order})." if order else
             "**Our order differs from the paper's**: mean "
             + " < ".join(k for k, _ in sorted(((k, ls[k]["mean"]) for k in ("ours", "z_opt", "z_linear")),
                                                key=lambda kv: kv[1])) + ".")
          + f" Ours is below Z-linear on {100 * ls['ours_below_linear']:.0f}% of the paths and below Z-opt on "
          f"{100 * ls['ours_below_opt']:.0f}%. Z-linear and Z-opt join the two end latents directly (the "
          "chord of the shape manifold); a path in the 2D space follows the surface G(Phi) through the "
          "landmarks, so when G is close to linear over the space (geodesic/linear energy near 1 on the "
          "edges) the chord is the shorter; the fair comparison for Phi is the barycentric baseline along "
          "the same 2D paths (last row).", "",
          "## 2. Energy over the space (paper figure 7)", "",
          f"Total Dirichlet energy: Phi {en['phi']:.5f}, barycentric latents {en['baseline']:.5f} "
          f"(ratio {en['ratio']:.3f}" + (", lower as in the paper)." if en["ratio"] < 1 else
                                         "; **higher than the baseline, unlike the paper**)."), "",
          "![energy maps](energy_maps.png)", "",
          "## 3. Boundary remapping (paper table 3)", "",
          f"Chamfer distance between the two deforming meshes at the switch, on {rm['edges']} random edges.", "",
          "| | mean | max |", "|---|---|---|",
          f"| with remapping (switch at t*) | {rm['with_remapping']['mean']:.6f} | {rm['with_remapping']['max']:.6f} |",
          f"| without (switch at t = 0.5) | {rm['without_remapping']['mean']:.6f} | "
          f"{rm['without_remapping']['max']:.6f} |", "",
          "The paper: mean 262 with, 285 without (its units). "
          + ("Same direction here." if rm["with_remapping"]["mean"] <= rm["without_remapping"]["mean"]
             else "**Remapping does not lower the jump here, unlike the paper.**")
          + f" Remapping lowers it on {100 * rm['edges_improved']:.0f}% of the edges.", "",
          "## 4. Shape-to-shape deformation (paper table 1)", "",
          f"{len(s2['pairs'])} random landmark pairs. EMD: deformed source at t = 1 vs the target mesh (surface "
          "samples). FD: Frechet distance between PointNet features of the deformed shapes and of the landmark "
          "collection (the shipped procedural-shape classifier).", "",
          "| method | EMD mean | EMD max | FD t=0.5 | FD t=1 |", "|---|---|---|---|---|"]
    names = {"ours": "ours (through the space)", "z_linear": "straight latent path", "generator_meshed":
             "generator cloud, marching cubes"}
    for k, name in names.items():
        L.append(f"| {name} | {s2['emd'][k]['mean']:.4f} | {s2['emd'][k]['max']:.4f} | "
                 f"{s2['frechet'][k]['0.5']:.3f} | {s2['frechet'][k]['1.0']:.3f} |")
    best_emd = min(names, key=lambda k: s2["emd"][k]["mean"])
    ours_emd = s2["emd"]["ours"]["mean"]
    if best_emd == "ours":
        verdict = "Here too for EMD."
    elif ours_emd <= 1.01 * s2["emd"][best_emd]["mean"]:
        verdict = f"Here ours and the {names[best_emd]} tie on EMD (within 1%)."
    else:
        verdict = f"**Here the lowest mean EMD is the {names[best_emd]}'s, not ours.**"
    L += ["", "In the paper ours has the lowest EMD and FD. " + verdict,
          "", "![shape to shape](shape_to_shape.png)", "",
          "## 5. Free-form walks (paper figure 10)", "", "![walks](walks.png)", "",
          "## Pictures", "", "The exploration map with landmark thumbnails:", "", "![teaser](teaser.png)", "",
          "Generated clouds at landmarks, colored by template index (correspondence):", "",
          "![point clouds](point_clouds.png)", ""]
    return "\n".join(L)


__all__ = ["EvalConfig", "energy_maps", "evaluate", "local_smoothness", "mesh_cloud", "random_paths", "remapping",
           "report_markdown", "shape_to_shape", "teaser", "walk_filmstrips"]
