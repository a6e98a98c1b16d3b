"""Geometry kernels against brute-force references on small inputs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from shapespace.geometry import (
    chamfer_distance,
    correspondence_distance,
    emd,
    emd_approx,
    emd_assignment,
    farthest_point_sampling,
    nearest_neighbors,
    pairwise_correspondence_distance,
    sample_surface,
    sample_surface_torch,
)


def _rand(*shape, seed=0, dtype=torch.float64):
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def _chamfer_brute(x, y, squared=True):
    d = ((x[:, :, None, :] - y[:, None, :, :]) ** 2).sum(-1)  # full (B, N, M) matrix
    if not squared:
        d = d.sqrt()
    return d.min(2).values.mean(1) + d.min(1).values.mean(1)


# -- surface sampling ------------------------------------------------------------------------


def _two_triangles():
    # triangle 0 has area 0.5, triangle 1 (scaled by 3 in x) area 1.5, plus a zero-area face
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [10, 0, 0], [13, 0, 0], [10, 1, 0],
                  [20, 0, 0], [21, 0, 0], [22, 0, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    return v, f


def test_sample_surface_is_area_weighted_on_the_surface_and_seeded():
    v, f = _two_triangles()
    pts, face = sample_surface(v, f, 20000, seed=3, return_faces=True)
    assert pts.shape == (20000, 3) and face.shape == (20000,)
    assert not (face == 2).any()  # the zero-area face is never chosen
    assert abs((face == 1).mean() - 0.75) < 0.015
    # every point lies inside the triangle it came from (barycentric coordinates >= 0)
    for k in (0, 1):
        p = pts[face == k]
        a, b, c = v[f[k]]
        m = np.stack([b - a, c - a], axis=1)[:2]  # 2x2 in the z=0 plane
        uv = np.linalg.solve(m, (p - a)[:, :2].T).T
        assert (uv >= -1e-12).all() and (uv.sum(1) <= 1 + 1e-12).all()
        assert np.allclose(p[:, 2], 0)
        # uniform over the triangle: the centroid of the samples is the triangle's centroid
        np.testing.assert_allclose(p.mean(0), (a + b + c) / 3, atol=0.03 * np.ptp(v[f[k]], 0).max())
    np.testing.assert_array_equal(pts, sample_surface(v, f, 20000, seed=3))
    assert not np.array_equal(pts, sample_surface(v, f, 20000, seed=4))


def test_sample_surface_rejects_bad_meshes():
    v, f = _two_triangles()
    with pytest.raises(ValueError, match="zero"):
        sample_surface(v, f[2:], 10)
    with pytest.raises(ValueError):
        sample_surface(v, np.zeros((0, 3), int), 10)


def test_sample_surface_torch_matches_the_area_weighting():
    v, f = _two_triangles()
    g = torch.Generator().manual_seed(0)
    pts = sample_surface_torch(torch.tensor(v, dtype=torch.float32), torch.tensor(f), 20000, generator=g)
    assert pts.shape == (20000, 3) and pts.dtype == torch.float32
    assert abs((pts[:, 0] >= 10).double().mean().item() - 0.75) < 0.015
    assert (pts[:, 0] < 20).all()


# -- farthest point sampling -----------------------------------------------------------------


def _fps_brute(p, k, start):
    chosen = [start]
    d = ((p - p[start]) ** 2).sum(-1)
    for _ in range(k - 1):
        i = int(d.argmax())
        chosen.append(i)
        d = torch.minimum(d, ((p - p[i]) ** 2).sum(-1))
    return chosen


def test_farthest_point_sampling_matches_the_greedy_definition():
    p = _rand(3, 200, 3, seed=1)
    idx = farthest_point_sampling(p, 16, start=5)
    assert idx.shape == (3, 16)
    for b in range(3):
        assert idx[b].tolist() == _fps_brute(p[b], 16, 5)
    single = farthest_point_sampling(p[0], 16, start=5)
    assert single.tolist() == idx[0].tolist()


# -- Chamfer -----------------------------------------------------------------------------------


@pytest.mark.parametrize("squared", [True, False])
def test_chamfer_matches_the_full_matrix_value_and_gradient(squared):
    x = _rand(3, 70, 3, seed=2).requires_grad_(True)
    y = _rand(3, 45, 3, seed=3).requires_grad_(True)
    ours = chamfer_distance(x, y, squared=squared, chunk_size=16)
    ref = _chamfer_brute(x, y, squared)
    torch.testing.assert_close(ours, ref)
    gx, gy = torch.autograd.grad(ours.sum(), (x, y))
    rx, ry = torch.autograd.grad(ref.sum(), (x, y))
    torch.testing.assert_close(gx, rx)
    torch.testing.assert_close(gy, ry)
    mean = chamfer_distance(x, y, squared=squared, reduction="mean")
    torch.testing.assert_close(mean, ref / 2)


def test_chamfer_unbatched_float32_and_identity():
    x = _rand(100, 3, seed=4, dtype=torch.float32)
    y = _rand(80, 3, seed=5, dtype=torch.float32)
    d = chamfer_distance(x, y)
    assert d.dim() == 0
    torch.testing.assert_close(d, _chamfer_brute(x[None].double(), y[None].double())[0].float(),
                               rtol=1e-4, atol=1e-6)
    assert chamfer_distance(x, x).item() < 1e-10
    with pytest.raises(ValueError):
        chamfer_distance(x[None], y)  # one batched, one not


def test_nearest_neighbors_match_brute_force():
    x, y = _rand(2, 90, 3, seed=6), _rand(2, 60, 3, seed=7)
    d2, idx = nearest_neighbors(x, y, chunk_size=7)
    full = ((x[:, :, None] - y[:, None]) ** 2).sum(-1)
    assert torch.equal(idx, full.argmin(2))
    torch.testing.assert_close(d2, full.min(2).values)


def test_chamfer_handles_32k_by_32k_points():
    """The chunked search never builds the 32k x 32k matrix (4 GiB in float32)."""
    g = torch.Generator().manual_seed(8)
    x = torch.rand(32768, 3, generator=g)
    y = x[torch.randperm(32768, generator=g)] + 1e-3  # a shifted permutation of x
    d = chamfer_distance(x, y)
    # each point's nearest neighbour is at most its own shifted copy: 3e-6 each way
    assert 0 < d.item() <= 2 * 3e-6 + 1e-9


# -- EMD ---------------------------------------------------------------------------------------


def test_emd_is_the_best_permutation():
    x, y = _rand(2, 6, 3, seed=9), _rand(2, 6, 3, seed=10)
    vals, perms = emd(x, y), emd_assignment(x, y)
    assert vals.shape == (2,) and perms.shape == (2, 6)
    for b in range(2):
        cost = torch.cdist(x[b], y[b]).numpy()
        best = min(itertools.permutations(range(6)), key=lambda p: cost[range(6), p].sum())
        np.testing.assert_allclose(vals[b], cost[range(6), best].mean(), rtol=1e-9)
        np.testing.assert_allclose(cost[range(6), perms[b]].mean(), vals[b], rtol=1e-9)
    assert emd(x[0], x[0]) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError):
        emd(x[0], y[0, :5])


def test_emd_approx_is_close_and_differentiable():
    x = _rand(512, 3, seed=11).requires_grad_(True)
    y = _rand(512, 3, seed=12)
    approx = emd_approx(x, y)
    exact = emd(x.detach(), y)
    # a feasible plan's cost: an upper bound, tightening with more iterations
    assert exact <= approx.item() < 1.25 * exact
    finer = emd_approx(x.detach(), y, eps=3e-3, n_iter=300).item()
    assert exact <= finer < approx.item()
    (g,) = torch.autograd.grad(approx, x)
    assert torch.isfinite(g).all() and g.abs().sum() > 0


# -- dense correspondence ----------------------------------------------------------------------


def test_correspondence_distance_and_pairwise():
    p = _rand(5, 40, 3, seed=13)
    d = correspondence_distance(p[0], p[1])
    torch.testing.assert_close(d, sum(torch.linalg.norm(p[0, i] - p[1, i]) for i in range(40)))
    torch.testing.assert_close(correspondence_distance(p[:2], p[2:4], reduction="mean"),
                               torch.linalg.norm(p[:2] - p[2:4], dim=-1).mean(-1))
    D = pairwise_correspondence_distance(p, reduction="sum", chunk_size=7)
    ref = torch.stack([torch.stack([correspondence_distance(a, b) for b in p]) for a in p])
    torch.testing.assert_close(D, ref)
    assert torch.equal(D, D.T) and (D.diagonal() == 0).all()
    # correspondence, not shape: a permuted copy is far, though its Chamfer distance is 0
    perm = p[0, torch.randperm(40, generator=torch.Generator().manual_seed(0))]
    assert correspondence_distance(p[0], perm) > 1.0
    assert chamfer_distance(p[0], perm).item() < 1e-12
