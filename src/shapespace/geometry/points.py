"""Batched point-set kernels: surface sampling, farthest point sampling, nearest neighbors,
Chamfer distance and the dense-correspondence distance.

Torch functions take (B, N, 3) batches like pytorch3d (most also accept an unbatched (N, 3)
and then return unbatched results), run on the input's device (CPU or CUDA, never required)
and keep memory bounded by chunking where a full (N, M) matrix would not fit.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor


def _as_tensor(a, like: Tensor | None = None) -> Tensor:
    """Tensor view of ``a`` (numpy arrays become float32 unless float64; tensors pass through)."""
    if isinstance(a, Tensor):
        t = a
    else:
        arr = np.asarray(a)
        t = torch.from_numpy(arr if arr.dtype == np.float64 else arr.astype(np.float32))
    if like is not None:
        t = t.to(device=like.device, dtype=like.dtype)
    elif not t.is_floating_point():
        t = t.float()
    return t


def _batched(points, name: str) -> tuple[Tensor, bool]:
    """(N, 3) or (B, N, 3) -> ((B, N, 3), was_unbatched)."""
    t = _as_tensor(points)
    if t.dim() == 2:
        t, unbatched = t.unsqueeze(0), True
    else:
        unbatched = False
    if t.dim() != 3 or t.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) or (B, N, 3), got {tuple(t.shape)}")
    return t, unbatched


def _pair(x, y) -> tuple[Tensor, Tensor, bool]:
    """Validate two point sets; both batched or both not, same B, same device and dtype."""
    xb, ux = _batched(x, "x")
    yb, uy = _batched(y, "y")
    if ux != uy:
        raise ValueError("x and y must both be batched (B, N, 3) or both unbatched (N, 3)")
    if xb.shape[0] != yb.shape[0]:
        raise ValueError(f"batch sizes differ: x has {xb.shape[0]}, y has {yb.shape[0]}")
    if xb.shape[1] == 0 or yb.shape[1] == 0:
        raise ValueError("point sets must not be empty")
    if xb.device != yb.device:
        raise ValueError(f"x is on {xb.device} but y is on {yb.device}")
    dtype = torch.promote_types(xb.dtype, yb.dtype)
    return xb.to(dtype), yb.to(dtype), ux


def _gather(points: Tensor, idx: Tensor) -> Tensor:
    """points (B, M, 3), idx (B, N) -> (B, N, 3) with out[b, i] = points[b, idx[b, i]]."""
    return points.gather(1, idx.unsqueeze(-1).expand(-1, -1, points.shape[-1]))


def _check_chunk(chunk_size: int) -> int:
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    return int(chunk_size)


# -- sampling --------------------------------------------------------------------------------


def _face_areas_np(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def sample_surface(vertices, faces, n: int, seed: int | None = 0, return_faces: bool = False):
    """Uniform (area-weighted) random points on a triangle mesh.

    vertices: (V, 3); faces: (F, 3) int; n: number of points. Uses
    ``np.random.default_rng(seed)`` (``seed=None``: fresh entropy), so a fixed seed gives the
    same points. Returns (n, 3) float64, and with ``return_faces`` also (n,) int64 face
    indices. Zero-area faces are never chosen.
    """
    v = np.asarray(vertices.detach().cpu() if isinstance(vertices, Tensor) else vertices,
                   dtype=np.float64)
    f = np.asarray(faces.detach().cpu() if isinstance(faces, Tensor) else faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"need (V, 3) vertices and (F>0, 3) faces, got {v.shape}, {f.shape}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    face, bary = surface_barycentrics(v, f, n, seed)
    pts = np.einsum("nk,nkd->nd", bary, v[f[face]])
    return (pts, face.astype(np.int64)) if return_faces else pts


def surface_barycentrics(vertices, faces, n: int, seed: int | None = 0) -> tuple[np.ndarray, np.ndarray]:
    """The draws of ``sample_surface``: (n,) face indices and (n, 3) barycentric coordinates,
    so the same surface points can be followed on a deformed copy of the mesh (same faces):
    ``np.einsum("nk,nkd->nd", bary, deformed[faces[face]])``."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cum = np.cumsum(_face_areas_np(v, f))
    total = cum[-1]
    if not np.isfinite(total) or total <= 0:
        raise ValueError("mesh has zero (or non-finite) surface area")
    rng = np.random.default_rng(seed)
    # side="right": a zero-area face shares its cumulative value with its predecessor, so it is
    # never the first entry above a draw.
    face = np.minimum(np.searchsorted(cum, rng.random(n) * total, side="right"), len(f) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)  # sqrt: uniform over the triangle, not clustered at a corner
    return face.astype(np.int64), np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)


def sample_surface_torch(vertices: Tensor, faces: Tensor, n: int,
                         generator: torch.Generator | None = None) -> Tensor:
    """``sample_surface`` on the input's device: vertices (V, 3) float, faces (F, 3) long.

    generator: a ``torch.Generator`` on that device (None: the global RNG). Returns (n, 3) in
    the dtype of ``vertices``. Differentiable w.r.t. ``vertices`` (the face choice is not).
    """
    v = _as_tensor(vertices)
    f = torch.as_tensor(faces, device=v.device).long()
    if v.dim() != 2 or v.shape[1] != 3 or f.dim() != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"need (V, 3) vertices and (F>0, 3) faces, got {tuple(v.shape)}, "
                         f"{tuple(f.shape)}")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    with torch.no_grad():
        cum = torch.cumsum(torch.linalg.cross(b - a, c - a).norm(dim=1).double(), 0)
        total = cum[-1]
        if not bool(torch.isfinite(total)) or float(total) <= 0:
            raise ValueError("mesh has zero (or non-finite) surface area")
        u = torch.rand(n, generator=generator, device=v.device, dtype=torch.float64)
        face = torch.searchsorted(cum, u * total, right=True).clamp_(max=len(f) - 1)
        r = torch.rand(2, n, generator=generator, device=v.device, dtype=v.dtype)
    s = r[0].sqrt().unsqueeze(1)
    r2 = r[1].unsqueeze(1)
    return (1 - s) * a[face] + s * (1 - r2) * b[face] + s * r2 * c[face]


def farthest_point_sampling(points, k: int, start: int | None = 0) -> Tensor:
    """Iterative farthest point sampling, vectorised over the batch.

    points: (B, N, 3) or (N, 3). Picks ``start`` first (None: a random index per batch from
    torch's global RNG), then repeatedly the point farthest from all picked so far (ties: the
    lowest index). Returns (B, k) or (k,) long indices on the input's device; no index repeats
    (duplicate points are picked only once the distinct ones run out). Cost O(B * N * k).
    """
    p, unbatched = _batched(points, "points")
    bsz, n, _ = p.shape
    if not 0 <= k <= n:
        raise ValueError(f"k must be in [0, {n}], got {k}")
    with torch.no_grad():
        if start is None:
            cur = torch.randint(0, n, (bsz,), device=p.device)
        else:
            if not -n <= start < n:
                raise ValueError(f"start must be in [0, {n}), got {start}")
            cur = torch.full((bsz,), start % n, dtype=torch.long, device=p.device)
        out = torch.empty((bsz, k), dtype=torch.long, device=p.device)
        best = torch.full((bsz, n), float("inf"), dtype=p.dtype, device=p.device)
        rows = torch.arange(bsz, device=p.device)
        for i in range(k):
            out[:, i] = cur
            d = (p - p[rows, cur].unsqueeze(1)).square_().sum(-1)
            torch.minimum(best, d, out=best)
            best[rows, cur] = -1.0  # never pick an index twice, even among duplicate points
            cur = best.argmax(dim=1)
    return out[0] if unbatched else out


# -- nearest neighbours and Chamfer ----------------------------------------------------------


def _nn_index(x: Tensor, y: Tensor, chunk_size: int) -> Tensor:
    """For each x[b, i] the index of its nearest y[b, j]: x (B, N, 3), y (B, M, 3) -> (B, N).

    No grad. Distances are exact coordinate differences (cdist without the matmul expansion):
    no cancellation error, the same answer for every chunk size, and no TF32 on CUDA.
    Memory: one (B, chunk_size, M) block at a time.
    """
    with torch.no_grad():
        x, y = x.detach(), y.detach()
        out = torch.empty(x.shape[:2], dtype=torch.long, device=x.device)
        for s in range(0, x.shape[1], chunk_size):
            d = torch.cdist(x[:, s:s + chunk_size], y, compute_mode="donot_use_mm_for_euclid_dist")
            out[:, s:s + chunk_size] = d.argmin(dim=2)
            del d
    return out


#: above this many point pairs per shape, CPU neighbour searches use scipy's k-d tree
_KDTREE_PAIRS = 1 << 21


def _nn_rows(p: Tensor, q: Tensor, chunk_size: int) -> Tensor:
    """Index of each p[b, i]'s nearest q[b, j]: p (B, N, 3), q (B, M, 3) -> (B, N). No grad.

    Squared distances come from a matmul (|p|^2 - 2 p.q + |q|^2, the |p|^2 term dropped: it
    does not change the argmin over j). In float32 the expansion's rounding (~1e-7 of |q|^2
    in the unit box) is far below point spacing, so it can only swap near-tied neighbours.
    On the CPU blocks are (chunk, M) per shape, small enough to stay in cache; a row-wise
    argmin is several times faster than a column-wise one, hence one pass per direction. Large
    searches on the CPU (N M >= 2^21) query a k-d tree of q instead (scipy's ``cKDTree``, exact
    neighbours in float64: the same answer but for near-ties).
    """
    B, N, _ = p.shape
    out = torch.empty((B, N), dtype=torch.long, device=p.device)
    qq = q.square().sum(-1)  # (B, M)
    qt = q.transpose(1, 2).contiguous()  # (B, 3, M)
    if p.is_cuda:  # one batched block per chunk: loops over B would starve the GPU
        for s in range(0, N, chunk_size):
            out[:, s:s + chunk_size] = torch.baddbmm(qq[:, None], p[:, s:s + chunk_size], qt, alpha=-2.0).argmin(2)
        return out
    if N * q.shape[1] >= _KDTREE_PAIRS:  # from this size a k-d tree beats the (N, M) block
        qn, pn = q.detach().cpu().double().numpy(), p.detach().cpu().double().numpy()
        for b in range(B):
            out[b] = torch.from_numpy(cKDTree(qn[b]).query(pn[b], workers=1)[1].astype(np.int64))
        return out
    rows = max(1, min(chunk_size, (1 << 20) // max(q.shape[1], 1)))  # ~4 MB blocks
    for b in range(B):
        for s in range(0, N, rows):
            out[b, s:s + rows] = torch.addmm(qq[b], p[b, s:s + rows], qt[b], alpha=-2.0).argmin(1)
    return out


def _nn_both(x: Tensor, y: Tensor, chunk_size: int) -> tuple[Tensor, Tensor]:
    """Nearest-neighbour indices both ways: (B, N, 3), (B, M, 3) -> ((B, N) into y, (B, M) into x)."""
    with torch.no_grad():
        x, y = x.detach(), y.detach()
        return _nn_rows(x, y, chunk_size), _nn_rows(y, x, chunk_size)

def nearest_neighbors(x, y, chunk_size: int = 4096) -> tuple[Tensor, Tensor]:
    """Nearest neighbour in y of every point of x, without grad.

    x: (B, N, 3), y: (B, M, 3) (or unbatched (N, 3), (M, 3)). Returns (sq_dist (B, N),
    idx (B, N) long) with sq_dist[b, i] = ||x[b, i] - y[b, idx[b, i]]||^2. Chunked over N,
    so memory is O(B * chunk_size * M).
    """
    xb, yb, unbatched = _pair(x, y)
    idx = _nn_index(xb, yb, _check_chunk(chunk_size))
    with torch.no_grad():
        d2 = (xb.detach() - _gather(yb.detach(), idx)).square().sum(-1)
    return (d2[0], idx[0]) if unbatched else (d2, idx)


def chamfer_terms(x, y, chunk_size: int = 4096) -> tuple[Tensor, Tensor]:
    """Squared nearest-neighbour distances both ways, without grad: x (B, N, 3), y (B, M, 3) ->
    ((B, N) from each x to y, (B, M) from each y to x). One neighbour search serves every
    Chamfer variant (squared or not, sum or mean) of the same clouds."""
    xb, yb, _ = _pair(x, y)
    with torch.no_grad():
        xb, yb = xb.detach(), yb.detach()
        idx_xy, idx_yx = _nn_both(xb, yb, _check_chunk(chunk_size))
        return (xb - _gather(yb, idx_xy)).square().sum(-1), (yb - _gather(xb, idx_yx)).square().sum(-1)


def chamfer_distance(x, y, *, squared: bool = True, reduction: str = "sum",
                     chunk_size: int = 4096) -> Tensor:
    """Symmetric Chamfer distance, differentiable w.r.t. x and y.

    x: (B, N, 3), y: (B, M, 3) -> (B,); unbatched (N, 3), (M, 3) -> scalar.
    With d = squared euclidean (``squared=True``) or euclidean distance, the one-way terms are
    a = mean_i min_j d(x_i, y_j) and b = mean_j min_i d(y_j, x_i); ``reduction="sum"`` gives
    a + b, ``"mean"`` gives (a + b) / 2.

    Nearest neighbours are found without grad, chunked (memory O(B * chunk_size * max(N, M)));
    only the matched pairs enter the autograd graph (gather + norm), so the backward pass costs
    O(B * (N + M)). Gradients equal those of the full-matrix min (ties aside).
    """
    if reduction not in ("sum", "mean"):
        raise ValueError(f"reduction must be 'sum' or 'mean', not {reduction!r}")
    xb, yb, unbatched = _pair(x, y)
    idx_xy, idx_yx = _nn_both(xb, yb, _check_chunk(chunk_size))  # (B, N), (B, M)
    dx = xb - _gather(yb, idx_xy)
    dy = yb - _gather(xb, idx_yx)
    if squared:
        a, b = dx.square().sum(-1).mean(-1), dy.square().sum(-1).mean(-1)
    else:
        # vector_norm's backward is 0 (not NaN) where a point coincides with its neighbour.
        a = torch.linalg.vector_norm(dx, dim=-1).mean(-1)
        b = torch.linalg.vector_norm(dy, dim=-1).mean(-1)
    out = a + b if reduction == "sum" else (a + b) / 2
    return out[0] if unbatched else out


# -- Earth Mover's distance ------------------------------------------------------------------



def correspondence_distance(x, y, reduction: str = "sum") -> Tensor:
    """Distance between point sets in dense correspondence (point i of x <-> point i of y).

    x, y: (B, N, 3) -> (B,) (unbatched (N, 3) -> scalar): sum_i ||x_i - y_i|| (euclidean);
    ``reduction="mean"`` divides by N. Differentiable (gradient 0 where x_i == y_i).
    """
    if reduction not in ("sum", "mean"):
        raise ValueError(f"reduction must be 'sum' or 'mean', not {reduction!r}")
    xb, yb, unbatched = _pair(x, y)
    if xb.shape != yb.shape:
        raise ValueError(f"x and y must have the same shape, got {tuple(xb.shape)} and "
                         f"{tuple(yb.shape)}")
    d = torch.linalg.vector_norm(xb - yb, dim=-1)
    out = d.sum(-1) if reduction == "sum" else d.mean(-1)
    return out[0] if unbatched else out


def pairwise_correspondence_distance(points, reduction: str = "mean",
                                     chunk_size: int | None = None) -> Tensor:
    """All-pairs ``correspondence_distance`` over a collection: points (K, N, 3) -> (K, K).

    D[a, b] = sum_i ||points[a, i] - points[b, i]|| ("sum") or that / N ("mean"); symmetric
    with an exactly zero diagonal. Chunked over the N points, ``chunk_size`` at a time (default:
    as many as keep a block near 2^24 elements), so memory is O(chunk_size * K^2).
    """
    if reduction not in ("sum", "mean"):
        raise ValueError(f"reduction must be 'sum' or 'mean', not {reduction!r}")
    p = _as_tensor(points)
    if p.dim() != 3 or p.shape[-1] != 3:
        raise ValueError(f"points must have shape (K, N, 3), got {tuple(p.shape)}")
    k, n, _ = p.shape
    if chunk_size is None:
        chunk_size = max(1, (1 << 24) // max(1, k * k))
    chunk = _check_chunk(chunk_size)
    total = p.new_zeros((k, k))
    per_point = p.transpose(0, 1)  # (N, K, 3): for each point index, its K positions
    for s in range(0, n, chunk):
        blk = per_point[s:s + chunk]
        # Exact differences (no matmul expansion): symmetric, zero diagonal, no sqrt of < 0.
        total = total + torch.cdist(blk, blk, compute_mode="donot_use_mm_for_euclid_dist").sum(0)
    total = 0.5 * (total + total.T)  # exactly symmetric despite summation order
    return total / n if reduction == "mean" and n else total
