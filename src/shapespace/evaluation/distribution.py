"""Distribution measures of table 1 at the sample sizes a space has: KID and FD with intervals.

A space has tens of landmarks, so every shape set here is small. The rules (issue 25):
- the reference set of a scored shape never contains its own source or target: the landmarks
  are split into two folds, pairs are drawn within a fold, and each fold's deformed shapes are
  compared with the *other* fold's landmarks (``folds``);
- KID (unbiased squared MMD, cubic kernel on features scaled by the references' rms feature) is
  the primary number; its 95% interval, and the interval of every method's difference from
  ours, come from one bootstrap that resamples pairs and reference landmarks with replacement
  (copies of one sample are never compared with each other, so the estimate stays unbiased
  within a resample) and is shared by every method (paired differences);
- FD only where each set is larger than the feature dimension: the features are projected on
  the first ``dim`` principal axes of the reference fold, and FD is reported only when every
  fold has more than ``dim`` shapes on both sides; its interval resamples the pairs only (a
  resampled reference of m shapes holds about 0.63 m distinct ones: a degenerate covariance).

Shapes: n scored rows, m reference rows, D feature width, B bootstrap resamples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shapespace.evaluation.classifier import frechet_distance

__all__ = ["FoldSet", "folds", "kernel_inception_distance", "kid_table"]


def folds(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The n landmarks split at random into two folds (sizes differing by at most one)."""
    perm = rng.permutation(n)
    return [np.sort(perm[: n // 2]), np.sort(perm[n // 2:])]


@dataclass
class FoldSet:
    """One fold's shapes of one method: features (n, D) of the scored shapes, the pair each row
    comes from (n,), and the reference features (m, D) of the other fold's landmarks."""

    scored: np.ndarray
    pair: np.ndarray
    reference: np.ndarray


def _kernel(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return ((x @ y.T) / x.shape[1] + 1.0) ** 3


def _mmd2(kxx, kyy, kxy, ox: np.ndarray, oy: np.ndarray) -> float:
    """Unbiased squared MMD from kernel blocks, leaving out the entries between copies of one
    original sample (ox, oy: the original index of every row)."""
    mx = ox[:, None] != ox[None, :]
    my = oy[:, None] != oy[None, :]
    return float((kxx * mx).sum() / max(mx.sum(), 1) + (kyy * my).sum() / max(my.sum(), 1) - 2 * kxy.mean())


def kernel_inception_distance(a: np.ndarray, b: np.ndarray, subsets: int = 20, seed: int = 0) -> dict:
    """KID between feature sets a (n, D) and b (m, D): the unbiased squared MMD with the cubic
    kernel k(x, y) = (x.y / D + 1)^3 (Binkowski et al. 2018), unbiased at any sample size (unlike
    FD, which needs n, m > D). -> {"kid": the estimate on all of a and b, "std": its spread over
    ``subsets`` random halves of each set}."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)

    def mmd2(x: np.ndarray, y: np.ndarray) -> float:
        return _mmd2(_kernel(x, x), _kernel(y, y), _kernel(x, y), np.arange(len(x)), np.arange(len(y)))

    rng = np.random.default_rng(seed)
    halves = [mmd2(a[rng.permutation(len(a))[: max(2, len(a) // 2)]], b[rng.permutation(len(b))[: max(2, len(b) // 2)]])
              for _ in range(subsets)]
    return {"kid": mmd2(a, b), "std": float(np.std(halves))}


def _pca(reference: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    mu = reference.mean(0)
    _, _, vt = np.linalg.svd(reference - mu, full_matrices=False)
    return mu, vt[:dim].T


def kid_table(methods: dict[str, list[FoldSet]], baseline: str = "ours", resamples: int = 1000,
              fd_dim: int = 8, seed: int = 0) -> dict:
    """Per method: "kid" (the shape-weighted mean over folds), "kid_ci" [lo, hi], "fd" and
    "fd_ci" (None where a fold is not larger than ``fd_dim``), and, for every method but
    ``baseline``, "kid_minus_<baseline>" with its interval and whether the interval excludes 0.
    Every method's folds must hold the same pairs and references (one bootstrap serves all)."""
    names = list(methods)
    nf = len(methods[names[0]])
    rng = np.random.default_rng(seed)
    # the kernel scale: the rms feature of every reference row (one scale for every method)
    refs = [methods[names[0]][f].reference for f in range(nf)]
    scale = float(np.sqrt(np.mean(np.concatenate(refs) ** 2)))
    weights = np.array([len(methods[names[0]][f].scored) for f in range(nf)], np.float64)
    weights /= weights.sum()
    fd_ok = all(len(methods[m][f].scored) > fd_dim and len(methods[m][f].reference) > fd_dim
                for m in names for f in range(nf))
    pcas = [_pca(r, fd_dim) for r in refs] if fd_ok else None
    # kernel blocks once per method and fold; a resample indexes into them
    blocks = {}
    for m in names:
        for f, s in enumerate(methods[m]):
            x, y = s.scored / scale, s.reference / scale
            blocks[m, f] = (_kernel(x, x), _kernel(y, y), _kernel(x, y))

    def estimate(m: str, rows: list[np.ndarray], refrows: list[np.ndarray]) -> tuple[float, float | None]:
        kid, fd = 0.0, 0.0
        for f, s in enumerate(methods[m]):
            kxx, kyy, kxy = blocks[m, f]
            r, q = rows[f], refrows[f]
            kid += weights[f] * _mmd2(kxx[np.ix_(r, r)], kyy[np.ix_(q, q)], kxy[np.ix_(r, q)], r, q)
            if pcas is not None:
                # FD's resamples keep the whole reference: a resample of m references holds about
                # 0.63 m distinct shapes, too few for a covariance on ``fd_dim`` axes when m is small
                mu, basis = pcas[f]
                fd += weights[f] * frechet_distance((s.scored[r] - mu) @ basis, (s.reference - mu) @ basis)
        return kid, (fd if pcas is not None else None)

    full_rows = [np.arange(len(methods[names[0]][f].scored)) for f in range(nf)]
    full_refs = [np.arange(len(refs[f])) for f in range(nf)]
    point = {m: estimate(m, full_rows, full_refs) for m in names}
    boot = {m: [] for m in names}
    for _ in range(resamples):
        rows, refrows = [], []
        for f in range(nf):
            pair = methods[names[0]][f].pair
            ups = np.unique(pair)
            take = rng.choice(ups, len(ups), replace=True)
            rows.append(np.concatenate([np.flatnonzero(pair == p) for p in take]))
            refrows.append(rng.integers(0, len(refs[f]), len(refs[f])))
        for m in names:
            boot[m].append(estimate(m, rows, refrows))
    out: dict = {}
    for m in names:
        k = np.array([b[0] for b in boot[m]])
        r = {"kid": point[m][0], "kid_ci": [float(np.percentile(k, 2.5)), float(np.percentile(k, 97.5))]}
        if pcas is not None:
            fds = np.array([b[1] for b in boot[m]])
            r.update({"fd": point[m][1], "fd_ci": [float(np.percentile(fds, 2.5)), float(np.percentile(fds, 97.5))]})
        else:
            r.update({"fd": None, "fd_ci": None})
        if m != baseline and baseline in methods:
            d = k - np.array([b[0] for b in boot[baseline]])
            lo, hi = float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))
            r[f"kid_minus_{baseline}"] = {"value": point[m][0] - point[baseline][0], "ci": [lo, hi],
                                          "excludes_zero": bool(lo > 0 or hi < 0)}
        out[m] = r
    out["_settings"] = {"resamples": resamples, "fd_dim": fd_dim if pcas is not None else None,
                        "fd_defined": pcas is not None, "kernel_scale": scale, "folds": nf}
    return out
