"""The GPU paths: every ``--device cuda`` stage run on CUDA and compared with the CPU.

Marked ``cuda``: skipped where ``torch.cuda.is_available()`` is False (the hook in
conftest.py); ``scripts/device_check.sh`` runs them on a GPU (``pytest -m cuda``). With
``SHAPESPACE_CUDA_TESTS_ON_CPU=1`` they run on the CPU instead, comparing the CPU with itself:
a check of this file's own code on a machine without a GPU.

Tolerances: the StyleSphere generator is linear layers (no TF32 by default in torch), so CUDA
matches the CPU to float32 rounding; SP-GAN's convolutions go through cuDNN, which uses TF32 by
default on Ampere and later: it is compared with TF32 off (tight), and with the defaults
(loose: a kNN tie may flip a neighbour). Optimisations (projection, geodesics, Phi) follow
the same iterations from the same start on both devices, so their results agree to about the
rounding of the iterations.
"""

from __future__ import annotations

import contextlib
import copy
import os
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial import Delaunay

import shapespace.deform.switching as switching
from conftest import CUDA_TESTS_ON_CPU
from shapespace.deform import FlowConfig, advect, path_clouds
from shapespace.explorer.channel import vertices_payload
from shapespace.explorer.session import Session
from shapespace.generators import (
    SPGANConfig,
    SPGANGenerator,
    fibonacci_sphere,
    import_spgan,
    load_generator,
    load_template_xyz,
)
from shapespace.generators.base import decode
from shapespace.generators.train import TrainConfig, Trainer
from shapespace.landmarks.geodesics import GeodesicConfig, linear_path, optimize_geodesics
from shapespace.landmarks.projection import project, quick_config
from shapespace.mapping.dirichlet import cloud_energy
from shapespace.mapping.fem import FEMConfig, triangulate
from shapespace.mapping.phi import PhiConfig, boundary_values, fit_phi
from shapespace.meshes import from_arrays
from shapespace.shapes import generate, generate_family
from shapespace.space import STAGE_NAMES, Space
from shapespace.space.storage.inputs import generator_hash
from shapespace.testing import tiny_space_config

pytestmark = pytest.mark.cuda

DEVICE = "cpu" if os.environ.get(CUDA_TESTS_ON_CPU) == "1" else "cuda"


def on(t: torch.Tensor) -> bool:
    return t.device.type == torch.device(DEVICE).type


@contextlib.contextmanager
def no_tf32():
    """cuDNN convolutions and CUDA matmuls in full float32 (the CPU's precision)."""
    old = torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    try:
        yield
    finally:
        torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = old


def frozen(g):
    for p in g.parameters():
        p.requires_grad_(False)
    return g.eval()


@pytest.fixture(scope="module")
def chair():
    """The shipped chair generator on the CPU and on the device."""
    return frozen(load_generator("chair")), frozen(load_generator("chair", device=DEVICE))


@pytest.fixture(scope="module")
def mesh():
    s = generate("chair", 1_000_003)
    return from_arrays(s.vertices, s.faces, name="chair")


# -- generators ---------------------------------------------------------------------------------


def test_stylesphere_forward_gradient_and_subsets_match_cpu(chair):
    G, Gd = chair
    z = G.sample_latent(4, seed=0)
    zd = Gd.sample_latent(4, seed=0)  # the same draw (a CPU RNG), put on the device
    assert on(zd) and on(Gd.template)
    torch.testing.assert_close(zd.cpu(), z)
    with torch.no_grad():
        y, yd = G(z), Gd(zd)
        assert on(yd) and yd.shape == (4, 2048, 3)
        torch.testing.assert_close(yd.cpu(), y, rtol=0, atol=1e-4)
        # the per-point latent layout, and a template subset given as CPU indices
        zp = Gd.to_latent_mode(zd, "per_point")
        torch.testing.assert_close(Gd(zp).cpu(), y, rtol=0, atol=1e-4)
        idx = torch.randperm(2048, generator=torch.Generator().manual_seed(1))[:300]
        torch.testing.assert_close(Gd(zd, template_idx=idx), yd[:, idx], rtol=0, atol=1e-5)
    # dG/dz, what projection, geodesics and Phi follow
    zc, zg = z.clone().requires_grad_(True), zd.clone().requires_grad_(True)
    G(zc).square().sum().backward()
    Gd(zg).square().sum().backward()
    torch.testing.assert_close(zg.grad.cpu(), zc.grad, rtol=1e-3, atol=1e-4)


def test_spgan_forward_matches_cpu():
    """Compared in float64: SP-GAN's kNN ranks neighbours by |x|^2 + |y|^2 - 2 x.y, whose
    float32 rounding (cancellation between close points) may swap two near-equal neighbours on
    one device and not the other, and its (1, k) convolution weighs neighbours by rank."""
    torch.manual_seed(0)
    g = frozen(SPGANGenerator(SPGANConfig(n_points=512)))
    gd = copy.deepcopy(g).to(DEVICE)
    z = g.sample_latent(3, seed=0)
    with torch.no_grad():
        y = g(z)
        y_default = gd(z.to(DEVICE))  # float32, cuDNN's default precision (TF32 on recent GPUs)
        assert on(y_default) and y_default.shape == (3, 512, 3) and torch.isfinite(y_default).all()
        assert float((y_default.cpu() - y).abs().median()) < 0.1  # a broken path is off by ~1
        with no_tf32():
            y64 = copy.deepcopy(g).double()(z.double())
            yd64 = copy.deepcopy(gd).double()(z.double().to(DEVICE))
        torch.testing.assert_close(yd64.cpu(), y64, rtol=0, atol=1e-9)


def test_decode_and_hash_on_the_device(chair):
    G, Gd = chair
    z = G.sample_latent(10, seed=2)  # on the CPU: decode moves it
    with torch.no_grad():
        yd = decode(Gd, z, chunk=3)
        assert on(yd) and yd.shape == (10, 2048, 3)
        torch.testing.assert_close(yd.cpu(), decode(G, z), rtol=0, atol=1e-4)
    assert generator_hash(Gd) == generator_hash(G)  # a space built on the GPU opens with the CPU's


def test_spgan_checkpoint_saved_from_the_device_imports(tmp_path):
    """The authors' checkpoints were saved from CUDA tensors; the import maps them to the CPU."""
    tpl = tmp_path / "256.xyz"
    np.savetxt(tpl, fibonacci_sphere(256).numpy())
    torch.manual_seed(0)
    ref = frozen(SPGANGenerator(SPGANConfig(n_points=256), template=load_template_xyz(tpl))).to(DEVICE)
    sd = {k: v for k, v in ref.state_dict().items() if k != "template"}
    assert all(on(v) for v in sd.values())
    torch.save({"G_model": sd, "G_epoch": 1}, tmp_path / "G.pth")
    g = import_spgan(tmp_path / "G.pth", template=tpl)
    assert g.device.type == "cpu"
    got = g.state_dict()
    assert all(torch.equal(got[k], v.cpu()) for k, v in sd.items())
    z = g.sample_latent(2, seed=0).double()
    with torch.no_grad(), no_tf32():  # float64: see test_spgan_forward_matches_cpu
        torch.testing.assert_close(g.double()(z), ref.double()(z.to(DEVICE)).cpu(), rtol=0, atol=1e-9)


def test_training_steps_on_the_device(tmp_path):
    rng = np.random.default_rng(0)
    pool = (rng.uniform(-1, 1, (6, 512, 3)) * rng.uniform(0.15, 0.5, (6, 1, 3))).astype(np.float32)
    arch = {"n_points": 128, "latent_dim": 8, "width": 32, "style_dim": 16, "global_dim": 32}
    for objective in ("vae", "gan"):
        cfg = TrainConfig(objective=objective, generator=arch, steps=4, batch_size=4, points=128, checkpoint_every=2,
                          device=DEVICE)
        tr = Trainer(cfg, pool, [f"s{i}" for i in range(6)], tmp_path / f"{objective}.pt", {})
        tr.run(progress=False)
        assert on(tr.G.template) and len(tr.history) == 4
        assert np.isfinite(np.array(tr.history)).all()
        g = load_generator(tmp_path / f"{objective}.pt")  # the final weights load on the CPU
        z = g.sample_latent(2, seed=0)
        with torch.no_grad():
            torch.testing.assert_close(g(z), frozen(tr.G)(z.to(DEVICE)).cpu(), rtol=0, atol=1e-4)


# -- the landmark graph -------------------------------------------------------------------------


def test_projection_of_one_mesh(chair, mesh):
    G, Gd = chair
    cfg = quick_config(iterations=30, double_every=10, restarts=2, start_points=1024, max_points=2048,
                       template_points=512)
    meshes = [(mesh.vertices, mesh.faces)]
    r, rd = project(G, meshes, cfg, progress=False), project(Gd, meshes, cfg, progress=False)
    assert rd.latents.device.type == "cpu" and rd.latents.shape == (1, 128)
    assert np.isfinite(rd.fit).all() and np.isfinite(rd.restart_chamfer).all()
    assert rd.fit[0] < 0.1  # the encoder's start and 30 steps: a chair-like fit
    assert abs(rd.fit[0] - r.fit[0]) < 0.25 * r.fit[0] + 2e-3


def test_geodesic_of_one_edge(chair):
    G, Gd = chair
    z = G.sample_latent(2, seed=3)  # latents on the CPU, the generator on the device: moved there
    cfg = GeodesicConfig(init_nodes=4, max_nodes=8, subdivide_every=10, iterations=20, template_points=256)
    r = optimize_geodesics(G, z[:1], z[1:], cfg, progress=False)
    rd = optimize_geodesics(Gd, z[:1], z[1:], cfg, progress=False)
    assert on(rd.nodes) and rd.nodes.shape == (1, 8, 128)
    assert np.isfinite(rd.energy).all() and rd.energy[0] <= rd.linear_energy[0] * (1 + 1e-6)
    np.testing.assert_allclose(rd.linear_energy, r.linear_energy, rtol=1e-4)
    np.testing.assert_allclose(rd.energy, r.energy, rtol=1e-2)


# -- Phi on a tiny FEM --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_fem(chair):
    G, _ = chair
    pos = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.45, 0.55]], float)
    tri = Delaunay(pos).simplices
    fem = triangulate(pos, tri, FEMConfig(elements=60))
    z = G.sample_latent(5, seed=11)
    nodes = linear_path(z[fem.edges[:, 0]], z[fem.edges[:, 1]], 5)
    return pos, tri, fem, z, nodes


def _energy(G, fem, z):
    with torch.no_grad():
        return float((cloud_energy(fem, decode(G, z.float()).numpy()) * fem.area).sum())


def test_fit_phi_nodal_and_mlp(chair, tiny_fem):
    G, Gd = chair
    pos, tri, fem, z, nodes = tiny_fem
    cfg = PhiConfig(coarse_elements=0, iterations=5)
    r = fit_phi(G, fem, pos, tri, z, nodes, cfg, progress=False)
    rd = fit_phi(Gd, fem, pos, tri, z, nodes, cfg, progress=False)
    assert rd.latents.device.type == "cpu" and torch.isfinite(rd.latents).all()
    assert rd.convergence[-1]["iterations"] >= 1
    # the same L-BFGS from the same start: a line search may decide a step differently on
    # rounding-close energies, so the comparison is of the energy reached, and loose on latents
    e, ed = _energy(G, fem, r.latents), _energy(G, fem, rd.latents)
    assert abs(ed - e) <= 2e-2 * e
    torch.testing.assert_close(rd.latents.float(), r.latents.float(), rtol=0, atol=0.1)
    # the paper's MLP solver (minibatches, template subsets) on the device
    mcfg = PhiConfig(method="mlp", mlp_iterations=5, batch_elements=32, mlp_template_points=128, mlp_width=64)
    rm = fit_phi(Gd, fem, pos, tri, z, nodes, mcfg, progress=False)
    assert rm.latents.device.type == "cpu" and torch.isfinite(rm.latents).all()
    b = boundary_values(fem, z, nodes)
    torch.testing.assert_close(rm.latents[fem.boundary], b[fem.boundary])


@pytest.mark.xfail(strict=False, reason="mapping/phi.py boundary_values writes the latents into a CPU tensor and "
                                        "calls .numpy() on it: latents given on the device may fail (the build "
                                        "passes CPU latents); reported, phi.py is another change's file")
def test_fit_phi_with_latents_on_the_device(chair, tiny_fem):
    _, Gd = chair
    pos, tri, fem, z, nodes = tiny_fem
    r = fit_phi(Gd, fem, pos, tri, z.to(DEVICE), nodes.to(DEVICE), PhiConfig(coarse_elements=0, iterations=2),
                progress=False)
    assert torch.isfinite(r.latents).all()


# -- the flow -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clouds(chair):
    G, _ = chair
    z = G.sample_latent(2, seed=5)
    return path_clouds(G, linear_path(z[:1], z[1:], 2)[0], 24)  # (25, 2048, 3) on the CPU


@pytest.mark.parametrize("which", ["default", "exact"])
def test_advect_matches_cpu(mesh, clouds, which):
    cfg = FlowConfig() if which == "default" else FlowConfig.exact()
    if which == "exact":  # a dense (N+4)-solve per step on the CPU: 6 steps are enough
        clouds = clouds[:7]
    T1, v = len(clouds), mesh.vertices
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    ref = advect(v, clouds, cfg)
    out = advect(v, clouds, replace(cfg, device=DEVICE))
    assert out.device.type == "cpu" and out.shape == (T1, len(v), 3)  # numpy in, CPU out
    tol = 1e-4 if which == "default" else 1e-6
    # default: the farthest-point centers of each device (an argmax tie may pick another
    # subset, a spline as close to the exact one); with given centers below, the same spline
    assert float((out - ref).abs().max()) <= (1e-3 if which == "default" else tol) * diag
    # a tensor on the device comes back on the device; the final step alone, and given centers
    vd = torch.as_tensor(v, dtype=torch.float32, device=DEVICE)
    idx = torch.arange(0, 2048, 8)
    last = advect(vd, clouds.to(DEVICE), replace(cfg, device=DEVICE), return_frames=False, center_idx=idx)
    assert on(last) and last.shape == (len(v), 3)
    ref_last = advect(v, clouds, cfg, return_frames=False, center_idx=idx)
    assert float((last.cpu().double() - ref_last.double()).abs().max()) <= tol * diag


# -- a space built on the device, and the explorer's moves --------------------------------------


@pytest.fixture(scope="module")
def device_space(chair, tmp_path_factory):
    _, Gd = chair
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("chair", 5, 7)]
    devices = []
    real = switching.advect

    def spy(vertices, clouds, config=None, **kw):
        devices.append(torch.device(config.device).type)
        return real(vertices, clouds, config, **kw)

    switching.advect = spy
    try:
        out = tmp_path_factory.mktemp("cuda_space") / "chairs.space"
        space = Space.build(meshes, Gd, out, tiny_space_config(), generator_id="chair", progress=False)
    finally:
        switching.advect = real
    return space, out, devices


def test_space_build_with_the_generator_on_the_device(chair, device_space):
    G, _ = chair
    space, out, devices = device_space
    assert set(space.manifest.stages) == set(STAGE_NAMES)
    assert space.manifest.generator.hash == generator_hash(G)
    assert space.manifest.config["flow"]["device"] == "cpu"  # the device is no part of the space
    assert devices and set(devices) == {torch.device(DEVICE).type}  # the switch points' flow ran there
    re = Space.load(out)
    assert torch.isfinite(re.clouds).all() and np.isfinite(re.fem.nodes).all()
    with torch.no_grad():
        torch.testing.assert_close(re.clouds_at(re.positions), decode(G, re.latents).float(), rtol=0, atol=1e-4)
    d = re.deform(0, 1, steps=8)
    assert d.frames.device.type == "cpu" and torch.isfinite(d.frames).all()


def test_explorer_session_moves_with_its_flow_on_the_device(device_space):
    space, _, _ = device_space
    s_cpu = Session(space)
    s_dev = Session(space, flow=replace(s_cpu.flow, device=DEVICE))
    assert torch.device(s_dev.flow.device).type == torch.device(DEVICE).type
    mid = space.positions[space.triangles[0]].mean(axis=0)
    far = int(np.argmax(((space.positions - space.positions[0]) ** 2).sum(1)))
    for x in (space.positions[0] * 0.8 + mid * 0.2, space.positions[far] * 0.9 + mid * 0.1):
        a, b = s_cpu.move(x), s_dev.move(x)
        assert a["landmark"] == b["landmark"]
        v = s_dev.vertices
        assert v.device.type == "cpu" and torch.isfinite(v).all()
        diag = float(np.linalg.norm(np.ptp(space.meshes[b["landmark"]].vertices, axis=0)))
        assert float((v - s_cpu.vertices).abs().max()) <= 1e-3 * diag
        assert len(vertices_payload(b, v)) > 12 * len(v)  # what the server sends
    info = s_dev.deform(0, far)
    assert info["frames"] == s_dev.cfg.frames + 1 and s_dev.frame(1).device.type == "cpu"
