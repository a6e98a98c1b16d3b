"""Earth Mover's distance between equal-size point sets: exact (POT on the CPU, float64),
the optimal assignment, and a differentiable Sinkhorn approximation.

Shapes: (B, N, 3) batches or unbatched (N, 3).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist
from torch import Tensor

from shapespace.geometry.points import _pair


def _np_batch(a, name: str) -> tuple[np.ndarray, bool]:
    if isinstance(a, Tensor):
        a = a.detach().cpu().numpy()
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 2:
        arr, unbatched = arr[None], True
    else:
        unbatched = False
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) or (B, N, 3), got {arr.shape}")
    return arr, unbatched


def _emd_plans(x, y):
    """Yield (cost (N, N), plan (N, N)) per batch element of equal-size point sets (float64)."""
    import ot  # POT takes seconds to import and only EMD needs it: imported on first use

    xa, ux = _np_batch(x, "x")
    ya, uy = _np_batch(y, "y")
    if ux != uy or xa.shape != ya.shape:
        raise ValueError(f"x and y must have the same shape, got {xa.shape} and {ya.shape}")
    n = xa.shape[1]
    if n == 0:
        raise ValueError("point sets must not be empty")
    w = np.full(n, 1.0 / n)
    plans = []
    for xi, yi in zip(xa, ya):
        cost = cdist(xi, yi)
        # The network simplex needs more pivots than POT's default cap for a few thousand points.
        plan = ot.emd(w, w, cost, numItermax=max(100_000, 100 * n * n))
        plans.append((cost, plan))
    return plans, ux


def emd(x, y) -> float | np.ndarray:
    """Exact Earth Mover's distance between equal-size point sets: the mean euclidean distance
    of the optimal one-to-one matching (POT's network simplex, float64, on the CPU).

    x, y: (N, 3) -> float, or (B, N, 3) -> (B,) float64; torch or numpy. O(N^2) memory,
    roughly O(N^2..N^3) time: fine for a few thousand points.
    """
    plans, unbatched = _emd_plans(x, y)
    vals = np.array([float((cost * plan).sum()) for cost, plan in plans])
    return float(vals[0]) if unbatched else vals


def emd_assignment(x, y) -> np.ndarray:
    """The optimal matching of ``emd``: (N,) int64 ``perm`` with x[i] matched to y[perm[i]]
    (for (B, N, 3) inputs, (B, N)). A uniform-weight optimal plan is a permutation matrix."""

    plans, unbatched = _emd_plans(x, y)
    perms = []
    for cost, plan in plans:
        perm = plan.argmax(axis=1)
        if len(np.unique(perm)) != len(perm):  # a non-vertex optimum: resolve exactly instead
            perm = linear_sum_assignment(cost)[1]
        perms.append(perm.astype(np.int64))
    return perms[0] if unbatched else np.stack(perms)


def _round_to_feasible(plan: Tensor, a: float, b: float) -> Tensor:
    """Nearest-ish transport plan with exact uniform marginals a, b (Altschuler et al. 2017).

    plan: (B, N, M) >= 0. Scale rows, then columns, down to their targets, then spread the
    missing mass as a rank-one correction. An unconverged Sinkhorn plan has the wrong row sums,
    and its cost would then undercut the true EMD; the rounded plan is feasible, so its cost
    is an upper bound that tightens as Sinkhorn converges.
    """
    plan = plan * (a / plan.sum(2, keepdim=True).clamp_min(1e-300)).clamp(max=1.0)
    plan = plan * (b / plan.sum(1, keepdim=True).clamp_min(1e-300)).clamp(max=1.0)
    err_r = (a - plan.sum(2)).clamp_min(0)  # (B, N)
    err_c = (b - plan.sum(1)).clamp_min(0)  # (B, M)
    mass = err_r.sum(1).clamp_min(1e-300)[:, None, None]
    return plan + err_r.unsqueeze(2) * err_c.unsqueeze(1) / mass


def emd_approx(x, y, *, eps: float = 1e-3, n_iter: int = 50, scaling: float = 0.75) -> Tensor:
    """Fast approximate EMD (mean matched euclidean distance) by log-domain Sinkhorn on device.

    x: (B, N, 3), y: (B, M, 3) -> (B,) (unbatched -> scalar); uniform weights, N may differ
    from M. Epsilon-scaling: eps starts at the point sets' diameter and shrinks by ``scaling``
    each iteration down to ``eps`` (absolute, in the points' units), ``n_iter`` iterations in
    all (at least enough to reach ``eps``). Returns <P, C> for the final transport plan P and
    the euclidean cost C; differentiable w.r.t. x and y with P held fixed (envelope theorem),
    so the backward pass needs no unrolled iterations.

    The plan is rounded to exact marginals, so the result is an upper bound on the exact
    ``emd`` that tightens with more iterations (``tests/test_geometry.py`` bounds the defaults'
    excess on 512 vs 512 random points in a unit box, and checks that finer settings come closer).
    On a CPU the exact ``emd`` is faster at that size; this is for batches on a GPU, and
    for a differentiable EMD-like loss. Memory: a few (B, N, M) matrices.
    """
    xb, yb, unbatched = _pair(x, y)
    if eps <= 0 or not 0 < scaling < 1:
        raise ValueError("need eps > 0 and 0 < scaling < 1")
    cost = torch.cdist(xb, yb, compute_mode="donot_use_mm_for_euclid_dist")  # (B, N, M)
    with torch.no_grad():
        c = cost.detach()
        n, m = c.shape[1], c.shape[2]
        log_a, log_b = -math.log(n), -math.log(m)
        diam = float(c.max()) if c.numel() else 1.0
        n_scale = max(0, math.ceil(math.log(eps / max(diam, eps)) / math.log(scaling)))
        schedule = [max(eps, diam * scaling**i) for i in range(n_scale + 1)]
        schedule += [eps] * max(0, n_iter - len(schedule))
        f = torch.zeros(c.shape[:2], dtype=c.dtype, device=c.device)
        g = torch.zeros((c.shape[0], m), dtype=c.dtype, device=c.device)
        for e in schedule:
            # Potentials f, g with plan P_ij = a_i b_j exp((f_i + g_j - C_ij) / e).
            f = -e * torch.logsumexp((g.unsqueeze(1) - c) / e + log_b, dim=2)
            g = -e * torch.logsumexp((f.unsqueeze(2) - c) / e + log_a, dim=1)
        e = schedule[-1]
        plan = torch.exp((f.unsqueeze(2) + g.unsqueeze(1) - c) / e + (log_a + log_b))
        plan = _round_to_feasible(plan, 1.0 / n, 1.0 / m)
    out = (plan * cost).sum(dim=(1, 2))
    return out[0] if unbatched else out


# -- dense correspondence distance -----------------------------------------------------------
