"""Latent projection: find z_m = argmin_z CD(G(z), P_m) for each landmark mesh M_m.

Coarse to fine (paper, supplement A.1): the target sample P_m starts with 2^11 surface points
and doubles (freshly resampled) on a schedule up to 2^15; several random restarts per mesh,
the best kept. All meshes and restarts are optimised together in one batch.

Defaults are sized for a 2-core CPU; :meth:`ProjectionConfig.paper` has the paper's values.

A mesh may come with a start latent (a ``select`` output holds every chosen mesh's latent from
the collection's projection): it is refined from there, one restart, for a third of the
iterations (``ProjectionConfig.seeded``), the coarse-to-fine schedule kept in proportion.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.generators.base import Generator, decode, graph_latents, template_subset
from shapespace.geometry import chamfer_distance, chamfer_terms, sample_surface
from shapespace.store.schema import MAX_ITERATIONS, MAX_POINTS, MAX_SEED, check_fields, option


@dataclass
class ProjectionConfig:
    iterations: int = option(300, lo=0, hi=MAX_ITERATIONS, flag="--iterations",
                             help="projection iterations (0: the start latents as they are, the encoder's alone; on the "
                                  "command line a new count keeps the preset's coarse-to-fine schedule in proportion)")
    start_points: int = option(2048, lo=16, hi=MAX_POINTS, help="surface samples of the first target")
    max_points: int = option(8192, lo=16, hi=MAX_POINTS, help="surface samples of the last target")
    double_every: int = option(100, lo=1, hi=1 << 30, help="iterations between doublings of the target")
    restarts: int = option(4, lo=1, hi=64, flag="--restarts", help="projection restarts (random starts) per mesh")
    lr: float = option(0.03, lo=0, hi=10, above=True, help="Adam step of the projection")
    latent_mode: str = option("global", choices=("global", "per_point"),
                              help="per_point: refine a latent matrix after the global fit")
    per_point_iterations: int = option(0, lo=0, hi=MAX_ITERATIONS, help="extra iterations in per-point mode")
    use_encoder: bool = option(True, help="start one restart from the generator's encoder, if it ships one")
    # a fresh random template subset each iteration; the final fit is always measured with every point
    template_points: int = option(1024, lo=0, hi=MAX_POINTS, help="generator points decoded per iteration (0: all)")
    fit_points: int = option(0, lo=0, hi=MAX_POINTS, help="surface points of the final fit measurement (0: max_points)")
    # the others keep the latent they reached
    prune_at: int = option(25, lo=0, hi=MAX_ITERATIONS,
                           help="after this many iterations only the best restart of each mesh (by its Chamfer "
                                "distance then, every template point) goes on (0: never)")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the restarts and the surface samples")

    def __post_init__(self):
        check_fields(self)
        if self.iterations == 0 and not (self.use_encoder and self.restarts == 1):
            raise ValueError("Projection iterations 0 keeps the start latents: it needs restarts 1 and use_encoder "
                             "(the encoder's latent alone)")

    @classmethod
    def paper(cls) -> "ProjectionConfig":
        return cls(iterations=4000, max_points=32768, double_every=800, restarts=4, template_points=0, prune_at=0)

    def seeded(self) -> "ProjectionConfig":
        """The refinement of a given start latent: one restart, ``SEEDED_SHARE`` of the iterations
        (at least one), the target's doublings at the same fractions of the run."""
        it = max(1, round(self.iterations * SEEDED_SHARE))
        every = max(1, round(self.double_every * it / max(self.iterations, 1)))
        return replace(self, iterations=it, double_every=every, restarts=1, prune_at=0, use_encoder=False)

    @classmethod
    def amortised(cls, steps: int = 10, **kw) -> "ProjectionConfig":
        """The fast path for large collections: the generator's encoder latent, refined by
        ``steps`` Adam steps (0: the encoder alone) on one target sample, one restart. Needs a
        generator with an encoder (``has_encoder``); the fit is measured as in the full path."""
        return replace(cls(iterations=steps, restarts=1, use_encoder=True, double_every=1 << 30,
                           fit_points=cls.start_points), **kw)


#: iterations of a projection from a given start latent, as a share of the full one's
#: (benchmarks/bench_seeded_projection.py: the fit within 2% of a projection from scratch, in a third of the time)
SEEDED_SHARE = 1 / 3


@dataclass
class ProjectionResult:
    latents: torch.Tensor  # (M, *latent_shape) best latent per mesh
    chamfer: np.ndarray  # (M,) final squared Chamfer (sum of both directions) on the finest sample
    fit: np.ndarray  # (M,) mean of the two one-way mean NN distances / bbox diagonal
    restart_chamfer: np.ndarray  # (M, R) final Chamfer of every restart


def has_encoder(generator: Generator) -> bool:
    """Whether ``generator`` ships an encoder (``generator.encoder``: (B, N, 3) -> (mean, logvar))."""
    return getattr(generator, "encoder", None) is not None


def _targets(meshes, n: int, seed: int, device) -> torch.Tensor:
    """(M, n, 3) fresh surface samples of each (V, F) mesh."""
    return torch.stack([torch.from_numpy(sample_surface(v, f, n, seed=seed + 7 * i)).float()
                        for i, (v, f) in enumerate(meshes)]).to(device)


def chamfer_fit(points: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, N, 3), (B, M, 3) -> (B,) mean of the two one-way mean NN distances divided by the
    target's bounding-box diagonal (the projection-quality measure quoted in the docs)."""
    d = chamfer_distance(points, target, squared=False, reduction="mean")
    diag = (target.max(dim=1).values - target.min(dim=1).values).norm(dim=-1)
    return d / diag


def project(generator: Generator, meshes: list[tuple[np.ndarray, np.ndarray]], config: ProjectionConfig | None = None,
            progress: bool = True, start: torch.Tensor | np.ndarray | None = None) -> ProjectionResult:
    """Project (V, F) meshes (working frame) into the latent space of ``generator``.

    start: (M, *S) a start latent per mesh (global latents), refined under ``config.seeded()``
    instead of the random restarts and the encoder's guess."""
    cfg = config or ProjectionConfig()
    dev = generator.device
    if start is not None:
        start = torch.as_tensor(np.asarray(start), dtype=torch.float32)
        if start.shape != (len(meshes), *generator.latent_shape[-1:]):
            raise ValueError(f"start latents must be ({len(meshes)}, {generator.latent_shape[-1]}), "
                             f"got {tuple(start.shape)}")
        cfg = cfg.seeded()
    M, R = len(meshes), cfg.restarts
    z0 = generator.sample_latent(M * R, seed=cfg.seed)
    if z0.dim() == 3:  # per-point generators: start from a global fit, refine per point later
        z0 = z0[:, 0]
    z0 = z0.clone().to(dev)
    n_pts = cfg.start_points
    target = _targets(meshes, n_pts, cfg.seed, dev)
    encoder = getattr(generator, "encoder", None)
    if start is not None:
        z0 = start.to(dev, z0.dtype).clone()
    elif encoder is not None and cfg.use_encoder:
        # the first restart of every mesh starts from the encoder's guess
        with torch.no_grad():
            z0[::R] = encoder(target)[0].to(z0.dtype)
    z = z0.requires_grad_(True)
    opt = torch.optim.Adam([z], lr=cfg.lr)
    total = cfg.iterations + (cfg.per_point_iterations if cfg.latent_mode == "per_point" else 0)
    bar = tqdm(total=total, desc=f"projecting {M} meshes x {R} restarts", disable=not progress, leave=False)
    rng = torch.Generator().manual_seed(cfg.seed)

    # latents differentiated at once (the memory bound), counted as full decodes even for a
    # pointwise generator's subsets: each latent's Chamfer matrices add as much again
    rows = graph_latents(generator)

    def step(latent: torch.Tensor, opt: torch.optim.Adam, target: torch.Tensor) -> None:
        """One Adam step on the Chamfer distances of every latent to its target, on a fresh
        random template subset (an estimate); the graphs are built ``rows`` latents at a time
        (each latent's loss is its own, so the summed gradient is the batch's)."""
        idx = template_subset(generator, cfg.template_points, rng)
        opt.zero_grad(set_to_none=True)
        for s in range(0, latent.shape[0], rows):
            zc = latent[s:s + rows]
            pts = generator(zc) if idx is None else generator(zc, template_idx=idx)
            chamfer_distance(pts, target[s:s + rows]).sum().backward()
        opt.step()

    rep = R  # restarts still optimised per mesh
    pruned = None  # (M R, *S) where each restart stopped, once pruned
    for it in range(cfg.iterations):
        if it > 0 and it % cfg.double_every == 0 and n_pts < cfg.max_points:
            n_pts = min(2 * n_pts, cfg.max_points)
            target = _targets(meshes, n_pts, cfg.seed + it, dev)
        if rep > 1 and it == cfg.prune_at > 0:
            z, opt, pruned, kept_rows = _keep_best(generator, z, opt, target, M, R)
            rep = 1
        step(z, opt, target.repeat_interleave(rep, dim=0))
        bar.update(1)
    if cfg.latent_mode == "per_point":
        zp = z.detach()[:, None, :].expand(z.shape[0], generator.n_points, z.shape[-1]).clone().requires_grad_(True)
        opt = torch.optim.Adam([zp], lr=cfg.lr * 0.3)
        for _ in range(cfg.per_point_iterations):
            step(zp, opt, target.repeat_interleave(rep, dim=0))
            bar.update(1)
        z = zp
    bar.close()
    with torch.no_grad():
        z = z.detach()
        if pruned is not None:  # every restart where it stopped; the survivors' final latents
            full = (pruned if z.dim() == 2 else pruned[:, None, :].expand(-1, z.shape[1], -1)).clone()
            full[kept_rows] = z
            z = full
        final = _targets(meshes, cfg.fit_points or cfg.max_points, cfg.seed + 10_000, dev)
        pts = decode(generator, z, 16)  # 16 at a time: the activations of all M R at once are GBs
        # one neighbour search gives both the Chamfer that picks the restart and the fit
        d_pt, d_tp = chamfer_terms(pts, final.repeat_interleave(R, dim=0))  # (M R, N), (M R, P)
        cd = (d_pt.mean(-1) + d_tp.mean(-1)).view(M, R)
        best = cd.argmin(dim=1)
        sel = torch.arange(M, device=dev) * R + best
        diag = (final.max(dim=1).values - final.min(dim=1).values).norm(dim=-1)
        fit = (d_pt[sel].sqrt().mean(-1) + d_tp[sel].sqrt().mean(-1)) / 2 / diag
    return ProjectionResult(z[sel].cpu(), cd[torch.arange(M, device=dev), best].cpu().numpy(), fit.cpu().numpy(),
                            cd.cpu().numpy())


def _keep_best(generator: Generator, z: torch.Tensor, opt: torch.optim.Adam, target: torch.Tensor, M: int,
               R: int) -> tuple[torch.Tensor, torch.optim.Adam, torch.Tensor, torch.Tensor]:
    """Keep the best of the R restarts of every mesh (Chamfer of the full decode against the
    current target): the kept latents (M, *S) with their Adam state, all latents as they were
    (M R, *S), and the (M,) rows kept."""
    with torch.no_grad():
        all_z = z.detach().clone()
        cd = torch.cat([chamfer_distance(generator(all_z[s:s + 32]), target.repeat_interleave(R, dim=0)[s:s + 32])
                        for s in range(0, len(all_z), 32)]).view(M, R)
    sel = torch.arange(M, device=z.device) * R + cd.argmin(dim=1).to(z.device)
    state = opt.state[z]
    kept = all_z[sel].clone().requires_grad_(True)
    new = torch.optim.Adam([kept], lr=opt.param_groups[0]["lr"])
    new.state[kept] = {k: (v[sel].clone() if torch.is_tensor(v) and v.dim() > 0 else v) for k, v in state.items()}
    return kept, new, all_z, sel


def quick_config(**kw) -> ProjectionConfig:
    """A short projection for quick checks (tests, generator quality reports)."""
    return replace(ProjectionConfig(iterations=150, max_points=4096, double_every=75, restarts=3), **kw)
