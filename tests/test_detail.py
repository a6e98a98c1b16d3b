"""The detail-preserving flow (deform/detail.py, FlowConfig.preserve_detail) on a real chair."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from shapespace.cli import build_parser
from shapespace.cli.options import space_config
from shapespace.deform import FlowConfig, advect
from shapespace.deform.detail import (
    edge_strain,
    face_flips,
    face_quality,
    face_stretch,
    polar_rotations,
    prepare,
    solve,
)
from shapespace.geometry import sample_surface
from shapespace.meshes import load_mesh

CHAIRS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "chairs"
pytestmark = pytest.mark.skipif(not CHAIRS.is_dir(), reason=f"the real chairs are not here ({CHAIRS})")

DETAIL = FlowConfig(preserve_detail=True)


@pytest.fixture(scope="module")
def chair():
    """ChairNoArms1: 738 vertices, 11 parts (four thin legs)."""
    return load_mesh(CHAIRS / "ChairNoArms1.obj", forward="+x")


@pytest.fixture(scope="module")
def clouds(chair):
    """(31, 1024, 3) corresponding clouds: the chair's samples under a growing twist and bend (a
    smooth, non-affine motion that shears and stretches the thin legs)."""
    s = sample_surface(chair.vertices, chair.faces, 1024, seed=0)
    out = []
    for t in np.linspace(0, 1, 31):
        x, y, z = s.T
        a = 0.8 * t * y  # twist about the up axis
        xb, zb = x * np.cos(a) - z * np.sin(a), x * np.sin(a) + z * np.cos(a)
        yb = y + 0.6 * t * xb ** 2  # bend
        out.append(np.stack([xb, yb, zb], 1))
    return torch.tensor(np.stack(out), dtype=torch.float32)


def test_lowers_distortion_keeps_mesh(chair, clouds):
    faces = chair.faces.copy()
    rbf = advect(chair.vertices, clouds, FlowConfig(), faces=chair.faces).double().numpy()
    det = advect(chair.vertices, clouds, DETAIL, faces=chair.faces).double().numpy()
    assert det.shape == rbf.shape == (len(clouds), len(chair.vertices), 3)
    assert np.array_equal(chair.faces, faces)  # faces untouched
    s_rbf, s_det = edge_strain(chair.vertices, faces, rbf[-1]), edge_strain(chair.vertices, faces, det[-1])
    f_rbf, f_det = face_stretch(chair.vertices, faces, rbf[-1]), face_stretch(chair.vertices, faces, det[-1])
    assert s_det.mean() < 0.6 * s_rbf.mean(), (s_det.mean(), s_rbf.mean())
    assert f_det.mean() < 0.6 * f_rbf.mean(), (f_det.mean(), f_rbf.mean())
    # it still follows the flow: the detail mesh stays near the RBF mesh (within 3% of its height)
    assert np.abs(det[-1] - rbf[-1]).max() < 0.03
    # the final frame alone is the last of the frames
    last = advect(chair.vertices, clouds, DETAIL, return_frames=False, faces=chair.faces).double().numpy()
    np.testing.assert_allclose(last, det[-1], atol=1e-5)


def test_identity_when_clouds_rest(chair, clouds):
    still = clouds[:1].repeat(7, 1, 1)
    out = advect(chair.vertices, still, replace(DETAIL, dtype="float64"), faces=chair.faces).numpy()
    np.testing.assert_allclose(out, np.broadcast_to(chair.vertices, out.shape), atol=1e-9)


def test_rigid_motion_is_rigid(chair, clouds):
    R = Rotation.from_euler("xyz", [25, -40, 15], degrees=True).as_matrix()
    shift = np.array([0.2, -0.1, 0.3])
    s0 = clouds[0].double().numpy()
    ts = np.linspace(0, 1, 13)
    moving = np.stack([s0 @ Rotation.from_rotvec(t * Rotation.from_matrix(R).as_rotvec()).as_matrix().T + t * shift
                       for t in ts])
    out = advect(chair.vertices, torch.from_numpy(moving), replace(DETAIL, dtype="float64"), faces=chair.faces).numpy()
    np.testing.assert_allclose(out[-1], chair.vertices @ R.T + shift, atol=1e-6)


def test_solve_identity_and_rigid(chair):
    system = prepare(chair.vertices, chair.faces)
    np.testing.assert_allclose(solve(system, chair.vertices), chair.vertices, atol=1e-10)
    R = Rotation.from_euler("zyx", [60, 10, -30], degrees=True).as_matrix()
    y = chair.vertices @ R.T + 1.0
    np.testing.assert_allclose(solve(system, y, iterations=3), y, atol=1e-8)


def test_default_is_plain_flow(chair, clouds):
    assert FlowConfig().preserve_detail is False
    a = advect(chair.vertices, clouds[:7], FlowConfig())
    b = advect(chair.vertices, clouds[:7], FlowConfig(), faces=chair.faces)
    assert torch.equal(a, b)
    with pytest.warns(RuntimeWarning, match="faces"):
        c = advect(chair.vertices, clouds[:7], DETAIL)  # no faces: the plain flow, with a warning
    assert torch.equal(a, c)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        advect(chair.vertices, clouds[:7], DETAIL, faces=chair.faces)


def test_cli_flag():
    p = build_parser()
    on = p.parse_args(["build", "a.obj", "--out", "x.space", "--preserve-detail"])
    off = p.parse_args(["build", "a.obj", "--out", "x.space"])
    assert space_config(on).flow.preserve_detail is True
    assert space_config(off).flow.preserve_detail is False
    assert p.parse_args(["deform", "a.obj", "b.obj", "--out", "o", "--preserve-detail"]).preserve_detail is True


def test_double_sided_mesh_solves_like_its_single_side(chair, clouds):
    """Real meshes often store every triangle twice, once per winding: the detail solve treats
    the copies as one surface (their normals would cancel otherwise, and the solve fold faces)."""
    two = np.concatenate([chair.faces, chair.faces[:, ::-1]])
    one = advect(chair.vertices, clouds, DETAIL, return_frames=False, faces=chair.faces).double().numpy()
    both = advect(chair.vertices, clouds, DETAIL, return_frames=False, faces=two).double().numpy()
    np.testing.assert_allclose(both, one, atol=1e-6)
    assert face_flips(chair.vertices, two, both) == 2 * face_flips(chair.vertices, chair.faces, one)


def test_polar_rotations_match_the_svd_and_fix_reflections():
    """The fast polar step equals the SVD's nearest rotation on well-conditioned matrices,
    and still gives a proper rotation for reflections and rank-deficient ones."""
    rng = np.random.default_rng(0)
    R0 = Rotation.random(200, random_state=1).as_matrix()
    S = rng.uniform(0.3, 3.0, (200, 3))
    A = R0 @ (S[:, :, None] * Rotation.random(200, random_state=2).as_matrix())  # R0 * SPD-ish stretch
    A[:20, :, 0] *= -1  # reflections
    A[20:30, :, 2] = 0  # rank 2
    R = polar_rotations(A)
    U, _, Vt = np.linalg.svd(A)
    D = np.ones((200, 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    best = U @ (D[:, :, None] * Vt)
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-8)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-8)
    assert np.allclose(R, best, atol=1e-6)


def test_needles_are_left_out_of_the_face_measures():
    """A needle (height 1e-6 of its length) flipped by a tiny move counts as a flip, and a
    tiny move away from its long edge as a huge stretch, over all faces; over faces of quality
    >= 1e-3 neither counts."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, -1e-6, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 1], [1, 4, 2]])
    q = face_quality(v, f)
    assert q[0] == pytest.approx(0.5) and q[1] < 1e-5
    x = v.copy()
    x[3, 1] = 1e-6  # the needle's tip crosses its long edge
    assert face_flips(v, f, x) == 1 and face_flips(v, f, x, min_quality=1e-3) == 0
    x[3, 1] = -1e-4  # 1e-4 of the length away: the needle 100x higher
    assert face_stretch(v, f, x).max() > 50 and face_stretch(v, f, x, min_quality=1e-3).max() < 1e-9
    assert len(face_stretch(v, f, x, min_quality=1e-3)) == 2
