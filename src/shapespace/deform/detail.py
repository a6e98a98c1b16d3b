"""Detail-preserving deformation: as-rigid-as-possible positions with the RBF flow as soft targets.

The smoothing-TPS flow (``flow.advect``) moves every vertex by a smooth field that knows nothing
of the mesh (paper section 8): thin legs and spindles bend, shear or swell with it. Given the
mesh's rest positions p (V, 3), its faces (F, 3) and the flow's positions y (V, 3) at a step,
``solve`` returns the positions x minimising

    E(x, R) = sum_(i,j) w_ij |(x_i - x_j) - R_i (p_i - p_j)|^2  +  sum_i m_i |x_i - y_i|^2

over x and one rotation R_i per vertex (ARAP, Sorkine & Alexa 2007, with soft targets):
w_ij clamped cotangent weights of the rest mesh, m_i = A_i / l^2 (A_i the vertex's lumped area,
l = ``scale`` x the rest bounding-box diagonal). Shape detail smaller than l keeps its rest
form up to rotation; anything larger follows the flow. The system matrix L + diag(m) depends on
the rest mesh only (the connectivity never changes along a deformation), so it is factorised
once per mesh (``prepare``, scipy's sparse LU) and every local/global iteration is one batched
3x3 SVD per vertex and one back-substitution of 3 right-hand sides. Parts not joined by an edge
are decoupled blocks of the same system: each part keeps its shape on its own (a leg may move
rigidly relative to the seat, as the flow says).

``iterations = 1`` starting from the flow's positions is the Laplacian-coordinate variant with
rotation-invariant handling (rest Laplacian coordinates rotated by rotations fitted to the flow's
positions); more iterations converge towards ARAP. benchmarks/bench_detail.py measures both.

The solve is a pure function of the flow's positions (each step starts from y), so a frame does
not depend on the frames before it: identity when y = p, a rigid motion when y is one.

Shapes: V vertices, F faces, E undirected edges, T+1 frames.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu


@dataclass
class DetailSystem:
    """A prefactored detail solve for one rest mesh: rest (V, 3), edges (E, 2) (i < j), weights
    (E,) >= 0, mass (V,) the soft-target weights m_i, lu the factorisation of L + diag(mass);
    K three sparse (V, V) matrices, K[b][i, j] = w_ij (p_i - p_j)_b for each edge both ways, and
    c (V, 3) their row sums, sum_j w_ij (p_i - p_j) (the per-vertex sums of the local and global
    steps as sparse products); faces (F, 3), vf (V, F) sparse vertex-face incidence, normals
    (V, 3) unit rest vertex normals and nweight (V,) = sum_j w_ij |p_i - p_j|^2 (the normal's
    weight in the local step, which makes the covariance of a flat neighbourhood full rank)."""

    rest: np.ndarray
    edges: np.ndarray
    weights: np.ndarray
    mass: np.ndarray
    lu: object
    K: list
    c: np.ndarray
    faces: np.ndarray
    vf: sp.csr_matrix
    normals: np.ndarray
    nweight: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(len(self.rest))


def cotan_weights(vertices: np.ndarray, faces: np.ndarray, max_weight: float = 1e3) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges (E, 2) (i < j) of (V, 3), (F, 3) with cotangent weights (E,):
    w_ij = (cot a + cot b) / 2 over the faces at the edge, clamped to [0, max_weight] (negative
    weights of obtuse pairs and the blow-up of degenerate triangles would make the system
    indefinite or ill-conditioned)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    i, j = [], []
    w = []
    for k in range(3):  # the angle at corner k is opposite edge (k+1, k+2)
        a, b, c = f[:, k], f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        u, t = v[b] - v[a], v[c] - v[a]
        cross = np.linalg.norm(np.cross(u, t), axis=1)
        cot = np.einsum("ij,ij->i", u, t) / np.maximum(cross, 1e-12)
        i.append(np.minimum(b, c))
        j.append(np.maximum(b, c))
        w.append(0.5 * cot)
    i, j, w = np.concatenate(i), np.concatenate(j), np.concatenate(w)
    keep = i != j
    n = len(v)
    W = sp.coo_matrix((w[keep], (i[keep], j[keep])), shape=(n, n)).tocsr()  # sums shared edges
    W.sum_duplicates()
    Wc = W.tocoo()
    edges = np.stack([Wc.row, Wc.col], axis=1).astype(np.int64)
    return edges, np.clip(Wc.data, 0.0, max_weight)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) lumped (barycentric) vertex areas: a third of each incident face's area."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return np.bincount(f.ravel(), np.repeat(area / 3.0, 3), minlength=len(v))


def unique_faces(faces: np.ndarray) -> np.ndarray:
    """(F', 3) the faces with repeats of the same vertex triple dropped (the first kept, in
    order). Double-sided meshes store every triangle twice, once per winding: both copies would
    double the cotangent weights and, worse, cancel in the vertex normals of the local step."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return f[np.sort(first)]


def prepare(vertices: np.ndarray, faces: np.ndarray, scale: float = 0.1, max_weight: float = 1e3) -> DetailSystem:
    """Factorise the detail solve of the rest mesh (V, 3), (F, 3) once.

    ``scale``: l as a fraction of the rest bounding-box diagonal (smaller: closer to the flow,
    larger: stiffer). Vertices in no face (or of zero area) get a small target weight so the
    system stays nonsingular: they follow the flow. Repeated faces count once
    (``unique_faces``); ``max_weight`` clamps the cotangent weights (``cotan_weights``)."""
    p = np.asarray(vertices, np.float64)
    f = unique_faces(faces)
    n = len(p)
    edges, w = cotan_weights(p, f, max_weight)
    diag = float(np.linalg.norm(p.max(0) - p.min(0))) if n else 1.0
    ell2 = (max(scale, 1e-9) * max(diag, 1e-12)) ** 2
    area = vertex_areas(p, f)
    floor = 1e-3 * (area[area > 0].mean() if np.any(area > 0) else 1.0)
    mass = np.maximum(area, floor) / ell2
    i, j = edges[:, 0], edges[:, 1]
    W = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n))
    L = sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W
    A = (L + sp.diags(mass)).tocsc()
    lu = splu(A, permc_spec="MMD_AT_PLUS_A")  # symmetric ordering: the matrix is SPD
    rows, cols = np.concatenate([i, j]), np.concatenate([j, i])
    dp = p[i] - p[j]
    K = [sp.coo_matrix((np.concatenate([w * dp[:, b], -w * dp[:, b]]), (rows, cols)), shape=(n, n)).tocsr()
         for b in range(3)]
    c = np.stack([np.asarray(k.sum(axis=1)).ravel() for k in K], axis=1)
    fi = np.arange(len(f))
    vf = sp.coo_matrix((np.ones(f.size), (f.ravel(), np.repeat(fi, 3))), shape=(n, len(f))).tocsr()
    nweight = np.bincount(np.concatenate([i, j]), np.tile(w * (dp ** 2).sum(1), 2), minlength=n)
    sysm = DetailSystem(p, edges, w, mass, lu, K, c, f, vf, np.zeros_like(p), nweight)
    sysm.normals = vertex_normals(sysm, p)
    return sysm


def vertex_normals(system: DetailSystem, x: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of positions x (V, 3) (zero where undefined)."""
    f = system.faces
    fn = _cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]])
    n = np.asarray(system.vf @ fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


_CACHE: OrderedDict = OrderedDict()


def cached_system(vertices: np.ndarray, faces: np.ndarray, scale: float = 0.1, size: int = 8) -> DetailSystem:
    """``prepare`` memoised on the rest mesh's bytes and ``scale`` (the last ``size`` meshes):
    the explorer and walks advect the same landmark meshes again and again."""
    p = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    h = hashlib.blake2b(p.tobytes(), digest_size=16)
    h.update(f.tobytes())
    key = (h.hexdigest(), p.shape, f.shape, float(scale))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    s = prepare(p, f, scale)
    _CACHE[key] = s
    while len(_CACHE) > size:
        _CACHE.popitem(last=False)
    return s


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], -1)


def polar_rotations(A: np.ndarray, iterations: int = 8, tol: float = 1e-6) -> np.ndarray:
    """(V, 3, 3) rotations R_i maximising tr(R^T A_i) (the rotation of the polar decomposition)
    for (V, 3, 3) matrices A: Higham's scaled Newton iteration X <- (g X + X^-T / g) / 2
    (a 3x3 inverse is a cofactor matrix), stopping once every matrix has converged. The nine
    entries are held as separate contiguous (V,) arrays: elementwise numpy on those is several
    times faster than on strided (V, 3, 3) slices, and this is most of a keep-detail step.
    Matrices where it does not give a proper rotation (det A <= 0, rank < 3) take the SVD with
    the reflection fixed."""
    A = np.asarray(A, dtype=np.float64)
    x = [np.ascontiguousarray(A[:, r, c]) for r in range(3) for c in range(3)]
    ok = np.ones(len(A), bool)
    with np.errstate(all="ignore"):
        for _ in range(iterations):
            x0, x1, x2, x3, x4, x5, x6, x7, x8 = x
            # cofactors: rows r1 x r2, r2 x r0, r0 x r1 (X^-T = cof / det)
            c = [x4 * x8 - x5 * x7, x5 * x6 - x3 * x8, x3 * x7 - x4 * x6,
                 x7 * x2 - x8 * x1, x8 * x0 - x6 * x2, x6 * x1 - x7 * x0,
                 x1 * x5 - x2 * x4, x2 * x3 - x0 * x5, x0 * x4 - x1 * x3]
            det = x0 * c[0] + x1 * c[1] + x2 * c[2]
            ok &= det > 0
            det = np.where(det == 0, 1.0, det)
            nx = sum(e * e for e in x)
            nc = sum(e * e for e in c) / (det * det)
            g = np.sqrt(np.sqrt(nc / np.maximum(nx, 1e-300)))
            h, k = 0.5 * g, 0.5 / (g * det)
            new = [h * e + k * ce for e, ce in zip(x, c)]
            step = max(float(np.nanmax(np.abs(n - e))) for n, e in zip(new, x))
            x = new
            if step < 1e-12:
                break
        cols = (x[0::3], x[1::3], x[2::3])  # X^T X - I from the columns' dot products
        err = np.zeros(len(A))
        for i in range(3):
            for k in range(i, 3):
                d = cols[i][0] * cols[k][0] + cols[i][1] * cols[k][1] + cols[i][2] * cols[k][2]
                err = np.maximum(err, np.abs(d - 1.0) if i == k else np.abs(d))
        X = np.stack(x, axis=1).reshape(-1, 3, 3)
    bad = ~(ok & np.isfinite(err) & (err < tol))
    if np.any(bad):
        U, _, Vt = np.linalg.svd(A[bad])
        Rb = U @ Vt
        neg = np.linalg.det(Rb) < 0
        U[neg, :, 2] *= -1
        Rb[neg] = U[neg] @ Vt[neg]
        X[bad] = Rb
    return X


def edge_covariances(system: DetailSystem, x: np.ndarray) -> np.ndarray:
    """(V, 3, 3) A_i = sum_j w_ij (x_i - x_j)(p_i - p_j)^T + nweight_i n_i(x) n_i(p)^T for
    positions x (V, 3): the edges' covariance and the vertex normal's."""
    # column b of A_i: c_ib x_i - (K_b x)_i
    A = np.stack([system.c[:, b, None] * x - system.K[b] @ x for b in range(3)], axis=2)
    nx = vertex_normals(system, x)
    return A + system.nweight[:, None, None] * nx[:, :, None] * system.normals[:, None, :]


def fit_rotations(system: DetailSystem, x: np.ndarray) -> np.ndarray:
    """(V, 3, 3) per-vertex rotations best mapping rest edges onto the edges of x (V, 3)
    (the ARAP local step: R_i = argmin sum_j w_ij |(x_i - x_j) - R (p_i - p_j)|^2)."""
    return polar_rotations(edge_covariances(system, x))


def solve(system: DetailSystem, targets: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Detail-preserving positions (V, 3) for the flow's positions ``targets`` (V, 3): local
    (rotations) / global (back-substitution) iterations starting from the targets."""
    y = np.asarray(targets, np.float64)
    if y.shape != system.rest.shape:
        raise ValueError(f"targets {y.shape} do not match the rest mesh {system.rest.shape}")
    my = system.mass[:, None] * y
    x = y
    for _ in range(max(1, int(iterations))):
        R = fit_rotations(system, x)
        # b_i = sum_j w_ij / 2 (R_i + R_j)(p_i - p_j) = R_i c_i / 2 + sum_b (K_b R[:, :, b])_i / 2
        b = 0.5 * (np.einsum("nab,nb->na", R, system.c) + sum(system.K[k] @ R[:, :, k] for k in range(3)))
        x = system.lu.solve(b + my)
    return x


def preserve_frames(system: DetailSystem, frames: np.ndarray, iterations: int = 4) -> np.ndarray:
    """``solve`` on every frame of (T+1, V, 3) flow positions -> (T+1, V, 3)."""
    return np.stack([solve(system, f, iterations) for f in np.asarray(frames)])


# -- distortion measures (benchmarks/bench_detail.py, tests) ------------------------------------


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) unique undirected edges (i < j) of (F, 3) faces."""
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return np.unique(e[e[:, 0] != e[:, 1]], axis=0)


def edge_strain(rest: np.ndarray, faces: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(E,) |l_x / l_rest - 1| per unique edge of positions x (V, 3) against rest (V, 3)
    (edges of zero rest length left out)."""
    e = mesh_edges(faces)
    l0 = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)
    l1 = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
    ok = l0 > 1e-12
    return np.abs(l1[ok] / l0[ok] - 1.0)


def _face_frames(v: np.ndarray, f: np.ndarray):
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    return e1, e2, _cross(e1, e2)


def face_quality(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) each face's height over its longest edge (twice the area / longest edge^2):
    0.866 for an equilateral triangle, 0 for a degenerate one. Real meshes carry needles
    (q < 1e-3: a face thinner than a thousandth of its length) whose deformation gradient and
    normal are rounding, not geometry; the distortion measures can leave them out."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    a = np.linalg.norm(_face_frames(v, f)[2], axis=1)
    longest = np.max([((v[f[:, k]] - v[f[:, (k + 1) % 3]]) ** 2).sum(1) for k in range(3)], axis=0)
    return a / np.maximum(longest, 1e-300)


def _defined(rest: np.ndarray, f: np.ndarray, n0: np.ndarray, min_quality: float) -> np.ndarray:
    """(F,) faces with a rest normal: non-zero area and quality >= min_quality."""
    area2 = np.linalg.norm(n0, axis=1)
    ok = area2 > 1e-12 * max(float(np.median(area2)), 1e-300)
    if min_quality > 0:
        ok &= face_quality(rest, f) >= min_quality
    return ok


def face_stretch(rest: np.ndarray, faces: np.ndarray, x: np.ndarray, min_quality: float = 0.0) -> np.ndarray:
    """(F',) |F - R|_F per non-degenerate face: F the (3, 2) deformation gradient from the rest
    face's own 2D frame to positions x, R the nearest orthonormal map, i.e.
    sqrt((s1 - 1)^2 + (s2 - 1)^2) for F's singular values s1, s2. Faces of quality below
    ``min_quality`` (``face_quality``) are left out."""
    f = np.asarray(faces, np.int64)
    rest = np.asarray(rest, np.float64)
    a1, a2, n0 = _face_frames(rest, f)
    b1, b2, _ = _face_frames(np.asarray(x, np.float64), f)
    ok = _defined(rest, f, n0, min_quality)
    a1, a2, n0, b1, b2 = a1[ok], a2[ok], n0[ok], b1[ok], b2[ok]
    u = a1 / np.linalg.norm(a1, axis=1, keepdims=True)
    w = _cross(n0 / np.linalg.norm(n0, axis=1, keepdims=True), u)
    E = np.stack([np.stack([(a1 * u).sum(1), (a2 * u).sum(1)], 1), np.stack([(a1 * w).sum(1), (a2 * w).sum(1)], 1)], 1)
    D = np.stack([b1, b2], 2)  # (F, 3, 2)
    Fm = D @ np.linalg.inv(E)
    s = np.linalg.svd(Fm, compute_uv=False)  # (F, 2)
    return np.sqrt(((s - 1.0) ** 2).sum(1))


def face_flips(rest: np.ndarray, faces: np.ndarray, x: np.ndarray, min_quality: float = 0.0) -> int:
    """Faces whose normal at positions x points against their rest normal (non-degenerate,
    quality >= ``min_quality``)."""
    f = np.asarray(faces, np.int64)
    rest = np.asarray(rest, np.float64)
    n0 = _face_frames(rest, f)[2]
    n1 = _face_frames(np.asarray(x, np.float64), f)[2]
    ok = _defined(rest, f, n0, min_quality)
    return int(((n0[ok] * n1[ok]).sum(1) < 0).sum())


__all__ = ["DetailSystem", "cached_system", "cotan_weights", "edge_strain", "face_flips", "face_quality", "face_stretch", "mesh_edges",
           "fit_rotations", "polar_rotations", "prepare", "preserve_frames",
           "solve", "vertex_areas", "vertex_normals"]
