"""Batched L-BFGS: every group reaches its own minimum, stops by itself, and a stopped group is
never evaluated again."""

from __future__ import annotations

import re
from dataclasses import fields

import pytest
import torch

from shapespace.landmarks.geodesics import GeodesicConfig
from shapespace.mapping.phi import PhiConfig
from shapespace.optim import LBFGSConfig, minimize_groups
from shapespace.store.schema import declared_in, settings


def _quadratics(G: int = 3, per: int = 4, D: int = 5, seed: int = 0, floor: float = 0.0, n_groups: int = 0):
    """G independent ill-conditioned quadratics with minimum ``floor``; group g has ``per`` rows
    of D variables (``n_groups`` > G: groups without rows)."""
    gen = torch.Generator().manual_seed(seed)
    group = torch.arange(G).repeat_interleave(per)
    A = []
    for g in range(G):
        q, _ = torch.linalg.qr(torch.randn(D, D, generator=gen, dtype=torch.float64))
        A.append(q @ torch.diag(torch.logspace(0, 2 + g, D, dtype=torch.float64)) @ q.T)  # condition 10^(2+g)
    target = torch.randn(G * per, D, generator=gen, dtype=torch.float64)
    seen = []

    def evaluate(x, active, need_grad):
        seen.append(set(active.tolist()))
        r = x - target
        f = torch.zeros(max(G, n_groups), dtype=torch.float64)
        g = torch.zeros_like(x)
        for k in active.tolist():
            m = group == k
            f[k] = (r[m] @ A[k] * r[m]).sum() + floor
            g[m] = 2 * r[m] @ A[k]
        return f, (g if need_grad else None)

    return evaluate, group, target, seen


def test_every_group_reaches_its_minimum():
    for fused in (False, True):
        evaluate, group, target, _ = _quadratics()
        r = minimize_groups(evaluate, lambda v: v, torch.zeros_like(target), group, 3,
                            LBFGSConfig(iterations=200, tol=1e-12, fused=fused))
        torch.testing.assert_close(r.x, target, atol=1e-6, rtol=0)
        assert (r.energy < 1e-10).all() and (r.energy_start > 1.0).all()
        assert len(r.history) >= 2 and r.history[-1][1] < r.history[0][1]


def test_groups_stop_by_themselves_and_are_not_evaluated_again():
    evaluate, group, target, seen = _quadratics(floor=1.0)
    r = minimize_groups(evaluate, lambda v: v, torch.zeros_like(target), group, 3,
                        LBFGSConfig(iterations=200, tol=1e-6, patience=2))
    assert r.stopped == ["converged"] * 3
    its = r.iterations.tolist()
    assert its[0] < its[2]  # the best-conditioned group stopped first
    # after the first group stopped, no evaluation asked for it
    first = min(range(3), key=lambda k: its[k])
    last_with_first = max(i for i, s in enumerate(seen) if first in s)
    assert any(s and first not in s for s in seen[last_with_first + 1:])
    # the cost counts only the rows of groups still running
    assert r.rows_evaluated < r.evaluations * len(group)


def test_a_budget_and_a_group_without_rows():
    evaluate, group, target, _ = _quadratics(n_groups=4)
    r = minimize_groups(evaluate, lambda v: v, torch.zeros_like(target), group, 4,  # group 3 has no rows
                        LBFGSConfig(iterations=2, tol=0.0))
    assert r.stopped[:3] == ["budget"] * 3 and r.stopped[3] == "no variables"
    assert (r.iterations[:3] == 2).all()
    assert (r.energy[:3] < r.energy_start[:3]).all()


def test_settings_are_checked_where_written():
    """Each setting's bounds are its declaration's (``store.schema.option``): a bad one is a
    ValueError naming it, and every setting the callers (Phi, the geodesics) pass is within them."""
    for kw, msg in (({"backtracks": 0}, "LBFGS backtracks must be from 1 to 200, not 0"),
                    ({"step": 0.0}, "LBFGS step must be above 0 and at most 1000, not 0.0"),
                    ({"iterations": -1}, "LBFGS iterations must be from 0 to 100000, not -1")):
        with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
            LBFGSConfig(**kw)
    for cfg in (PhiConfig(), GeodesicConfig()):
        lb = {f.name for f in fields(LBFGSConfig)}
        for s in settings(type(cfg)):
            if s.name in lb and s.decl.lo is not None:  # the caller's bounds within the optimiser's
                mine = declared_in(LBFGSConfig, s.name).decl
                lo_ok = mine.problem(s.decl.lo) is None or (s.decl.above and mine.above and s.decl.lo == mine.lo)
                assert lo_ok and mine.problem(s.decl.hi) is None, s.path
