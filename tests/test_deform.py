"""Flow advection: our thin-plate spline is scipy's, and the flow carries a mesh along a path."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.interpolate import RBFInterpolator

from shapespace.deform import TPS, FlowConfig, advect, scipy_flow, tps_eval, tps_fit, tps_fit_subset
from shapespace.geometry import chamfer_distance, sample_surface
from shapespace.meshes import load_mesh, save_mesh
from shapespace.shapes import generate


@pytest.mark.parametrize("smoothing", [0.0, 0.5, 15.0])
def test_tps_matches_scipy_rbf_interpolator(smoothing):
    rng = np.random.default_rng(0)
    c = rng.uniform(-0.5, 0.5, (60, 3))
    f = np.stack([np.sin(3 * c[:, 0]), c[:, 1] * c[:, 2], np.cos(2 * c[:, 2])], 1)
    x = rng.uniform(-0.6, 0.6, (200, 3))
    ref = RBFInterpolator(c, f, kernel="thin_plate_spline", smoothing=smoothing, degree=1)(x)
    ours = tps_eval(tps_fit(c, f, smoothing), x).numpy()
    np.testing.assert_allclose(ours, ref, atol=1e-9, rtol=1e-7)
    if smoothing == 0.0:  # interpolation reproduces the data at the centers
        np.testing.assert_allclose(tps_eval(tps_fit(c, f), c).numpy(), f, atol=1e-8)


def _path(T=30, N=400, seed=1):
    """Corresponding clouds: a sphere sample stretched and bent over T steps."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(N, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True) * 2
    out = []
    for t in np.linspace(0, 1, T + 1):
        q = p.copy()
        q[:, 0] *= 1 + 0.6 * t
        q[:, 1] += 0.3 * t * q[:, 0] ** 2
        out.append(q)
    return np.stack(out)


def test_flow_matches_scipy_and_moves_the_mesh_with_the_clouds():
    clouds = _path()
    rng = np.random.default_rng(2)
    verts = rng.normal(size=(300, 3))
    verts *= 0.45 / np.linalg.norm(verts, axis=1, keepdims=True)  # a mesh just inside the cloud
    ref = scipy_flow(verts, clouds, smoothing=0.01)
    frames = advect(verts, clouds, FlowConfig.exact(smoothing=0.01))
    assert frames.shape == (31, 300, 3)
    np.testing.assert_allclose(frames[0].numpy(), verts)
    np.testing.assert_allclose(frames[-1].numpy(), ref, atol=1e-8)
    # the vertices followed the stretch: x grew by about the clouds' factor 1.6
    ratio = np.ptp(frames[-1][:, 0].numpy()) / np.ptp(verts[:, 0])
    assert 1.45 < ratio < 1.75


def test_fast_settings_stay_close_to_the_exact_flow():
    clouds = _path(T=60, N=800)
    verts = _path(T=0, N=2000, seed=3)[0] * 0.9
    exact = advect(verts, clouds, FlowConfig.exact(), return_frames=False).numpy()
    fast = advect(verts, clouds, FlowConfig(), return_frames=False).numpy()  # the fast defaults
    diag = np.linalg.norm(np.ptp(exact, axis=0))
    assert np.abs(fast - exact).max() < 0.005 * diag
    frames = advect(verts, clouds, FlowConfig(smoothing=1.0, group=6))
    assert frames.shape[0] == 61  # in-between frames are filled in


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError):
        advect(np.zeros((5, 2)), np.zeros((3, 10, 3)))
    with pytest.raises(ValueError):
        tps_fit(np.zeros((5, 3)), np.zeros((4, 3)))


def test_subset_fit_is_the_exact_smoothing_spline_when_all_points_are_centers():
    rng = np.random.default_rng(5)
    pn = rng.uniform(-0.5, 0.5, (80, 3))
    p = torch.tensor(pn)
    f = torch.tensor(np.stack([np.sin(3 * pn[:, 0]), pn[:, 1] ** 2, pn[:, 2]], 1))
    x = torch.tensor(rng.uniform(-0.5, 0.5, (50, 3)))
    exact = tps_eval(tps_fit(p, f, 2.0), x)
    w, a = tps_fit_subset(p, p, f, 2.0)
    torch.testing.assert_close(TPS(p, w, a)(x), exact, atol=1e-6, rtol=1e-5)
    # fewer centers: still close to the exact spline, since every value is fitted
    idx = torch.arange(0, 80, 2)
    w, a = tps_fit_subset(p[idx], p, f, 2.0)
    assert (TPS(p[idx], w, a)(x) - exact).abs().max() < 0.05 * (exact.abs().max())


def test_deform_command_moves_a_chair_towards_another(tmp_path):
    """End to end: project two chairs, geodesic, flow; frames in the file's own frame."""
    a, b = generate("chair", 4_000_000), generate("chair", 4_000_004)
    # source written at another scale and offset: frames must come back in that frame
    save_mesh(tmp_path / "a.obj", a.vertices * 3.0 + 5.0, a.faces)
    save_mesh(tmp_path / "b.obj", b.vertices, b.faces)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "shapespace", "deform", str(tmp_path / "a.obj"), str(tmp_path / "b.obj"),
                        "--out", str(out), "--steps", "24", "--every", "12", "--iterations", "30", "--restarts", "1",
                        "--category", "chair"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["frame_0000.obj", "frame_0012.obj", "frame_0024.obj"]
    assert (out / "filmstrip.png").stat().st_size > 1000
    first = load_mesh(out / "frames" / "frame_0000.obj")
    np.testing.assert_allclose(first.original_vertices(), load_mesh(tmp_path / "a.obj").original_vertices(), atol=1e-4)
    with np.load(out / "deformation.npz") as d:
        frames, faces, clouds = d["frames"], d["faces"], d["clouds"]
    assert frames.shape == (25, len(first.vertices), 3)

    def cd(v, q):
        p = torch.tensor(sample_surface(v, faces, 2048, seed=0)).float()
        return chamfer_distance(p, torch.as_tensor(q).float()).item()

    target = sample_surface(b.vertices, b.faces, 2048, seed=1)
    # the mesh followed the generator's path to its end, and so came closer to the target
    # (which it cannot reach exactly: its parts stay its own)
    assert cd(frames[-1], clouds[-1]) < 0.8 * cd(frames[0], clouds[-1])
    assert cd(frames[-1], target) < 0.95 * cd(frames[0], target)
