"""Batched L-BFGS: many independent smooth problems minimised at once, each with its own step
size, curvature history and stopping test.

The build's smooth objectives split into independent pieces: every geodesic is its own
problem (its nodes, its energy), and so is Phi on every Delaunay facet (the edges between
facets are fixed boundary values, so no free node of one facet touches another's energy).
One optimiser over all pieces would share one step size and one stopping test: a piece that
has converged keeps being decoded while the slowest one finishes. Here each piece (a group of
rows of x) stops by itself, and a stopped piece is never evaluated again.

The variables are the rows of x (R, D); ``group`` (R,) says which problem a row belongs to.
The caller supplies

- ``evaluate(x, active, need_grad) -> (f, g)``: f (n_groups,) the energies of the groups in
  ``active`` (a (A,) long tensor; other entries are ignored), g (R, D) their gradient rows
  (other rows ignored) when ``need_grad``, else None. Only the active groups' rows need work;
- ``precond(v) -> (R, D)``: an approximate inverse Hessian applied to v, block-diagonal by
  group (it is L-BFGS's initial matrix, scaled per group).

A group stops when its energy fell by less than ``tol`` (relative) over the last ``patience``
iterations ("converged"), when no step along its direction decreases it ("line search
failed"), or when the iteration budget is spent ("budget").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import torch
from tqdm.auto import tqdm

from shapespace.store.schema import MAX_ITERATIONS, check_fields, option


def _nz(mask: torch.Tensor) -> torch.Tensor:
    return torch.nonzero(mask).flatten()


def _decrease(h: list[float], patience: int) -> float:
    """Relative decrease of a group's energy over its last ``patience`` iterations (nan: fewer)."""
    return (h[-1 - patience] - h[-1]) / max(abs(h[-1]), 1e-30) if len(h) > patience else float("nan")


Evaluate = Callable[[torch.Tensor, torch.Tensor, bool], tuple[torch.Tensor, torch.Tensor | None]]


@dataclass
class LBFGSConfig:
    """The optimiser's settings, each declared with its bounds (``store.schema.option``); the
    callers' own settings (``PhiConfig``, ``GeodesicConfig``) are declared within these."""

    iterations: int = option(100, lo=0, hi=MAX_ITERATIONS, help="iteration budget per group")
    # each pair is two (R, D) tensors kept per group
    history: int = option(10, lo=1, hi=1000, help="curvature pairs kept")
    tol: float = option(5e-4, lo=0, hi=1, help="a group stops when its energy fell by less than this (relative) "
                                               "over `patience` iterations")
    patience: int = option(5, lo=1, hi=1000, help="iterations the decrease test looks back")
    step: float = option(1.0, lo=0, hi=1e3, above=True, help="step tried first once a group has curvature pairs")
    first_step: float = option(0.05, lo=0, hi=10, above=True,
                               help="rms size (variable units) of a group's first step")
    # 200 halvings shrink a step by 2^-200 (about 1e-60): far below float64's resolution of any
    # variable it is added to
    backtracks: int = option(30, lo=1, hi=200, help="Armijo halvings before a group's line search fails")
    fused: bool = option(False, help="evaluate trial points with their gradient (one pass, when cheaper than two)")

    def __post_init__(self):
        check_fields(self)


@dataclass
class LBFGSResult:
    x: torch.Tensor  # (R, D)
    energy: torch.Tensor  # (n_groups,) final
    energy_start: torch.Tensor  # (n_groups,)
    iterations: torch.Tensor  # (n_groups,) accepted steps per group
    stopped: list[str] = field(default_factory=list)  # per group
    evaluations: int = 0  # evaluate() calls
    rows_evaluated: int = 0  # rows (latents) evaluated, summed over calls: the decoding cost
    history: list[tuple[float, float]] = field(default_factory=list)  # (seconds, total energy) per iteration
    # (n_groups,) relative decrease over each group's last `patience` iterations (nan: fewer)
    last_decrease: torch.Tensor | None = None


def minimize_groups(evaluate: Evaluate, precond: Callable[[torch.Tensor], torch.Tensor], x0: torch.Tensor,
                    group: torch.Tensor, n_groups: int, config: LBFGSConfig | None = None,
                    desc: str | None = None) -> LBFGSResult:
    """Minimise every group's energy from x0 (R, D) float64; see the module docstring."""
    cfg = config or LBFGSConfig()
    x = x0.clone()
    group = torch.as_tensor(group, dtype=torch.long)
    R = x.shape[0]
    res = LBFGSResult(x, torch.zeros(n_groups, dtype=x.dtype), torch.zeros(n_groups, dtype=x.dtype),
                      torch.zeros(n_groups, dtype=torch.long), ["budget"] * n_groups)
    present = torch.zeros(n_groups, dtype=torch.bool)
    present[group] = True
    for gi in _nz(~present).tolist():
        res.stopped[gi] = "no variables"
    active = present.clone()
    if R == 0 or cfg.iterations <= 0:
        if R:
            f, _ = evaluate(x, _nz(active), False)
            res.energy = res.energy_start = torch.where(active, f.to(x.dtype), res.energy)
        for gi in _nz(active).tolist():
            res.stopped[gi] = "no iterations"
        return res

    def call(xx, act, grad):
        res.evaluations += 1
        res.rows_evaluated += int(torch.isin(group, act).sum())
        return evaluate(xx, act, grad)

    def gdot(a, b):  # per-group dot products (n_groups,)
        return torch.zeros(n_groups, dtype=x.dtype).index_add_(0, group, (a * b).sum(1))

    def rows(v):  # per-group scalars broadcast to rows (R, 1)
        return v[group][:, None]

    n_vars = torch.zeros(n_groups, dtype=x.dtype).index_add_(0, group, torch.full((R,), float(x.shape[1]),
                                                                                dtype=x.dtype))

    f, g = call(x, _nz(active), True)
    f = torch.where(active, f.to(x.dtype), torch.zeros_like(res.energy))
    res.energy_start = f.clone()
    hist: list[list[float]] = [[float(v)] for v in f]
    S: list[torch.Tensor] = []
    Y: list[torch.Tensor] = []
    RHO: list[torch.Tensor] = []  # (n_groups,) each; 0 where the pair is not valid for a group
    gamma = torch.ones(n_groups, dtype=x.dtype)
    has_pairs = torch.zeros(n_groups, dtype=torch.bool)
    t_start = time.perf_counter()
    res.history.append((0.0, float(f.sum())))
    bar = tqdm(range(cfg.iterations), desc=desc, disable=desc is None, leave=False)
    for _ in bar:
        if not active.any():
            break
        amask = rows(active.to(x.dtype))
        # two-loop recursion, every scalar per group
        q = g * amask
        alphas = []
        for s_, y_, r_ in zip(reversed(S), reversed(Y), reversed(RHO)):
            a = r_ * gdot(s_, q)
            alphas.append(a)
            q = q - rows(a) * y_
        Hq = precond(q) * rows(torch.where(has_pairs, gamma, torch.ones_like(gamma)))
        for s_, y_, r_, a in zip(S, Y, RHO, reversed(alphas)):
            b = r_ * gdot(y_, Hq)
            Hq = Hq + rows(a - b) * s_
        d = -Hq * amask
        slope = gdot(g, d)
        bad = active & (slope >= 0)  # curvature pairs gone bad: restart that group
        if bad.any():
            for r_ in RHO:
                r_[bad] = 0.0
            has_pairs &= ~bad
            d0 = -precond(g * amask) * amask
            d = torch.where(rows(bad.to(x.dtype)) > 0, d0, d)
            slope = gdot(g, d)
        rms = (gdot(d, d) / n_vars.clamp_min(1.0)).clamp_min(1e-60).sqrt()
        t = torch.where(has_pairs, torch.full_like(gamma, cfg.step), cfg.first_step / rms)
        searching = active.clone()
        accepted = torch.zeros(n_groups, dtype=torch.bool)
        x_new, f_new = x.clone(), f.clone()
        g_new = g.clone() if cfg.fused else None
        for _ in range(cfg.backtracks):
            trial = x + rows(torch.where(searching, t, torch.zeros_like(t))) * d
            act = _nz(searching)
            ft, gt = call(trial, act, cfg.fused)
            ok = searching & (ft.to(x.dtype) <= f + 1e-4 * t * slope)
            if ok.any():
                m = rows(ok.to(x.dtype)) > 0
                x_new = torch.where(m, trial, x_new)
                f_new = torch.where(ok, ft.to(x.dtype), f_new)
                if cfg.fused:
                    g_new = torch.where(m, gt, g_new)
                accepted |= ok
            searching &= ~ok
            if not searching.any():
                break
            t = torch.where(searching, t * 0.5, t)
        for gi in _nz(searching).tolist():
            res.stopped[gi] = "line search failed"
        active &= ~searching
        if not accepted.any():
            break
        if not cfg.fused:
            _, gt = call(x_new, _nz(accepted), True)
            g_new = torch.where(rows(accepted.to(x.dtype)) > 0, gt, g)
        am = rows(accepted.to(x.dtype))
        s_, y_ = (x_new - x) * am, (g_new - g) * am
        sy, yy = gdot(s_, y_), gdot(y_, y_)
        valid = accepted & (sy > 1e-12 * yy.clamp_min(1e-300))
        Hy = precond(y_)
        yHy = gdot(y_, Hy)
        gamma = torch.where(valid, sy / yHy.clamp_min(1e-300), gamma)
        has_pairs |= valid
        S.append(s_)
        Y.append(y_)
        RHO.append(torch.where(valid, 1.0 / sy.where(valid, torch.ones_like(sy)), torch.zeros_like(sy)))
        if len(S) > cfg.history:
            S.pop(0), Y.pop(0), RHO.pop(0)
        x, f, g = x_new, f_new, g_new
        res.iterations += accepted.long()
        for gi in _nz(accepted).tolist():
            h = hist[gi]
            h.append(float(f[gi]))
            if _decrease(h, cfg.patience) < cfg.tol:
                res.stopped[gi] = "converged"
                active[gi] = False
        res.history.append((time.perf_counter() - t_start, float(f.sum())))
        bar.set_postfix(active=int(active.sum()), energy=f"{float(f.sum()):.5g}")
    bar.close()
    res.x, res.energy = x, f
    res.last_decrease = torch.tensor([_decrease(h, cfg.patience) for h in hist], dtype=torch.float64)
    return res


__all__ = ["LBFGSConfig", "LBFGSResult", "minimize_groups"]
