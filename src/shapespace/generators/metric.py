"""The generator's pull-back latent metric: how far the generated cloud moves for a small
latent step. The geodesics' and Phi's L-BFGS use its inverse as their preconditioner; a build
and its update ask for the metric at the same landmarks, so computed rows are kept per
generator (and dropped when its weights change).

Shapes: B latents, C latent size, N generator points.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict

import torch

from shapespace.generators.base import Generator

#: metrics already computed, per generator: its parameters' versions (an in-place update, as a
#: training step makes, bumps them and empties the store) and up to METRIC_CACHE latents
METRIC_CACHE = 256  # 128 KB each for C = 128
_metrics: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _metric_rows(generator: Generator) -> OrderedDict | None:
    versions = tuple(p._version for p in generator.parameters())
    try:
        store = _metrics.setdefault(generator, {})
    except TypeError:  # not weak-referenceable: nothing kept
        return None
    if store.get("versions") != versions:
        store.clear()
        store.update(versions=versions, rows=OrderedDict())
    return store["rows"]


def latent_metric(generator: Generator, z: torch.Tensor, step: float = 1e-3, chunk: int = 32) -> torch.Tensor:
    """The pull-back metric of G at global latents z (B, C): M = J^T J / N (B, C, C), J the
    (3N, C) Jacobian of the generated cloud, so that the mean squared point displacement of a
    small latent step dz is dz^T M dz. J by forward differences along the C basis directions
    (C + 1 decodes per latent, a quarter of the cost of forward-mode derivatives here; within
    about 0.5% of them: it only preconditions). Repeated latents are computed once, and a
    latent met before with the same generator weights is not computed again (a build's
    geodesics and Phi stages, and an evaluation's sibling spaces, ask for the same landmarks)."""
    uz, inv = torch.unique(z.detach(), dim=0, return_inverse=True)
    B, C = uz.shape
    M = torch.zeros(B, C, C, dtype=torch.float64)
    eye = step * torch.eye(C, dtype=z.dtype, device=z.device)
    rows = _metric_rows(generator)
    with torch.no_grad():
        for b in range(B):
            key = (step, str(uz.dtype), uz[b].cpu().numpy().tobytes())
            if rows is not None and key in rows:
                rows.move_to_end(key)
                M[b] = rows[key]
                continue
            y0 = generator(uz[b:b + 1]).reshape(1, -1)
            J = torch.cat([generator(uz[b] + eye[s:s + chunk]).reshape(-1, y0.shape[1]) for s in range(0, C, chunk)])
            J = (J - y0).double().cpu() / step  # (C, 3N): row i is dG/dz_i
            M[b] = J @ J.T / (J.shape[1] // 3)
            if rows is not None:
                rows[key] = M[b].clone()
                while len(rows) > METRIC_CACHE:
                    rows.popitem(last=False)
    return M[inv]


def metric_inverse(M: torch.Tensor, damping: float) -> torch.Tensor:
    """(B, C, C) inverses of M + damping * mean(eig(M)) I: a preconditioner from the metric
    (the damping keeps directions the generator barely responds to from taking huge steps)."""
    C = M.shape[-1]
    lam = damping * torch.diagonal(M, dim1=-2, dim2=-1).mean(-1)
    return torch.linalg.inv(M + lam[:, None, None] * torch.eye(C, dtype=M.dtype))


__all__ = ["METRIC_CACHE", "latent_metric", "metric_inverse"]
