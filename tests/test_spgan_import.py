"""Importing the official SP-GAN generator weights (issue 14, section 3).

The expected checkpoint is written here from the authors' module tree (github.com/liruihui/SP-GAN,
``Generation/Generator.py`` with the defaults of ``Generation/config.py``: ``--np 2048``,
``--nk 20`` (k = nk // 2 = 10 neighbours), ``--nz 128``, no ``--attn``, ``--use_head``,
``--eql`` or ``--off``), not from ``shapespace.generators.spgan``: if our module drifts from
theirs, these tests fail. Their ``Model.save`` (``Generation/model.py``) writes
``{"G_model": G.state_dict(), "G_optimizer": ..., "G_epoch": ...}`` to ``<epoch>_<Choice>_G.pth``;
a model wrapped in ``nn.DataParallel`` and saved directly has ``module.``-prefixed keys.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from shapespace.errors import InputError
from shapespace.generators import SPGANConfig, SPGANGenerator, fibonacci_sphere, import_spgan, load_generator


def official_generator_shapes(nz: int = 128, dim: int = 128, k: int = 10) -> dict[str, tuple[int, ...]]:
    """Key -> shape of the authors' ``Generator(opts).state_dict()`` (default config)."""
    keys: dict[str, tuple[int, ...]] = {}

    def conv1d(name, cin, cout):  # nn.Conv1d(cin, cout, 1)
        keys[f"{name}.weight"], keys[f"{name}.bias"] = (cout, cin, 1), (cout,)

    def conv2d(name, cin, cout, kw=1):  # nn.Conv2d(cin, cout, [1, kw])
        keys[f"{name}.weight"], keys[f"{name}.bias"] = (cout, cin, 1, kw), (cout,)

    def linear(name, cin, cout):
        keys[f"{name}.weight"], keys[f"{name}.bias"] = (cout, cin), (cout,)

    def batchnorm(name, c):  # BatchNorm1d / BatchNorm2d: affine parameters and running statistics
        for p in ("weight", "bias", "running_mean", "running_var"):
            keys[f"{name}.{p}"] = (c,)
        keys[f"{name}.num_batches_tracked"] = ()

    # head = Sequential(Conv(3 + nz, dim, 1), LeakyReLU, Conv(dim, dim, 1), LeakyReLU)
    conv1d("head.0", 3 + nz, dim)
    conv1d("head.2", dim, dim)
    # global_conv = Sequential(Linear(dim, dim), BatchNorm1d(dim), LeakyReLU,
    #                          Linear(dim, 512), BatchNorm1d(512), LeakyReLU)
    linear("global_conv.0", dim, dim)
    batchnorm("global_conv.1", dim)
    linear("global_conv.3", dim, 512)
    batchnorm("global_conv.4", 512)
    # tail = Sequential(Conv1d(512 + dim, 256, 1), LeakyReLU, Conv1d(256, 64, 1), LeakyReLU,
    #                   Conv1d(64, 3, 1), Tanh)
    conv1d("tail.0", 512 + dim, 256)
    conv1d("tail.2", 256, 64)
    conv1d("tail.4", 64, 3)
    # without use_head: EdgeConv1 = EdgeBlock(3, 64, k), EdgeConv2 = EdgeBlock(64, dim, k)
    for name, fin, fout in (("EdgeConv1", 3, 64), ("EdgeConv2", 64, dim)):
        # conv_w = Sequential(Conv2d(Fin, Fout // 2, 1), BatchNorm2d, LeakyReLU,
        #                     Conv2d(Fout // 2, Fout, 1), BatchNorm2d, LeakyReLU)
        conv2d(f"{name}.conv_w.0", fin, fout // 2)
        batchnorm(f"{name}.conv_w.1", fout // 2)
        conv2d(f"{name}.conv_w.3", fout // 2, fout)
        batchnorm(f"{name}.conv_w.4", fout)
        # conv_x = Sequential(Conv2d(2 * Fin, Fout, [1, 1]), BatchNorm2d(Fout), LeakyReLU)
        conv2d(f"{name}.conv_x.0", 2 * fin, fout)
        batchnorm(f"{name}.conv_x.1", fout)
        # conv_out = Conv2d(Fout, Fout, [1, k])
        conv2d(f"{name}.conv_out", fout, fout, k)
    # AdaptivePointNorm(C, dim): norm = InstanceNorm1d(C) (no tensors), style = Conv1d(dim, 2 C, 1)
    conv1d("adain1.style", dim, 2 * 64)
    conv1d("adain2.style", dim, 2 * dim)
    # lrelu1, lrelu2: LeakyReLU (no tensors)
    return keys


def official_state_dict(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random tensors of the official names and shapes (float32; running variances positive;
    num_batches_tracked int64, as BatchNorm stores it)."""
    g = torch.Generator().manual_seed(seed)
    out = {}
    for k, shape in official_generator_shapes().items():
        if k.endswith("num_batches_tracked"):
            out[k] = torch.tensor(1234, dtype=torch.int64)
        elif k.endswith("running_var"):
            out[k] = 0.5 + torch.rand(shape, generator=g)
        else:
            out[k] = 0.05 * torch.randn(shape, generator=g)
    return out


def adam_state(state: dict[str, torch.Tensor]) -> dict:
    """The ``G_optimizer`` entry of their checkpoints: an Adam(0.5, 0.99) state dict after a step."""
    params = [torch.nn.Parameter(v.clone()) for k, v in state.items() if v.is_floating_point() and "running" not in k]
    opt = torch.optim.Adam(params, lr=1e-4, betas=(0.5, 0.99))
    for p in params:
        p.grad = torch.ones_like(p)
    opt.step()
    return opt.state_dict()


@pytest.fixture()
def template(tmp_path):
    """A 2048-point sphere file like their ``template/balls/2048.xyz`` (off-center, radius 2:
    the import normalizes it as their ``pc_normalize`` does)."""
    path = tmp_path / "2048.xyz"
    np.savetxt(path, fibonacci_sphere(2048).numpy() * 2.0 + np.array([0.3, -0.1, 0.2]), fmt="%.6f")
    return path


def test_our_generator_has_exactly_the_official_tensors():
    own = {k: tuple(v.shape) for k, v in SPGANGenerator(SPGANConfig()).state_dict().items() if k != "template"}
    want = official_generator_shapes()
    assert sorted(set(own) - set(want)) == [] and sorted(set(want) - set(own)) == []
    assert {k: own[k] for k in want} == want


def test_import_spgan_cli_uses_every_tensor_and_decodes(tmp_path, template):
    state = official_state_dict()
    pth = tmp_path / "300_Chair_G.pth"
    torch.save({"G_model": state, "G_optimizer": adam_state(state), "G_epoch": 300}, pth)
    out = tmp_path / "spgan_chair.pt"
    r = subprocess.run([sys.executable, "-m", "shapespace", "generator", "import-spgan", str(pth),
                        "--template", str(template), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "2048 points, latent 128" in r.stdout
    g = load_generator(out)
    got = g.state_dict()
    # every tensor of the file landed in the generator under its own name, and the generator
    # holds nothing else but the template
    assert set(got) - {"template"} == set(state)
    for k, v in state.items():
        assert got[k].dtype == v.dtype and torch.equal(got[k], v), k
    t = got["template"]
    assert t.shape == (2048, 3) and float(t.mean(0).abs().max()) < 1e-5
    assert abs(float(t.norm(dim=1).max()) - 1.0) < 1e-5
    assert g.kind == "spgan" and g.latent_shape == (128,) and g.config.k == 10 and g.latent_std == 0.2
    z = g.sample_latent(2, seed=0)
    with torch.no_grad():
        y = g(z)
        y_pp = g(g.to_latent_mode(z[:1], "per_point"))  # SP-GAN's own per-point layout, tiled
    assert y.shape == (2, 2048, 3) and torch.isfinite(y).all() and float(y.abs().max()) <= 1.0
    torch.testing.assert_close(y_pp, y[:1], rtol=0, atol=1e-5)


@pytest.mark.parametrize("layout", ["bare", "dataparallel"])
def test_import_spgan_other_layouts(tmp_path, template, layout):
    state = official_state_dict(seed=1)
    saved = state if layout == "bare" else {"G_model": {"module." + k: v for k, v in state.items()}, "G_epoch": 5}
    torch.save(saved, tmp_path / "G.pth")
    g = import_spgan(tmp_path / "G.pth", template=template)
    got = g.state_dict()
    assert set(got) - {"template"} == set(state)
    assert all(torch.equal(got[k], v) for k, v in state.items())


def test_import_spgan_refuses_leftover_and_missing_tensors(tmp_path, template):
    state = official_state_dict()
    torch.save({"G_model": {**state, "EdgeConv3.conv_out.weight": torch.zeros(3)}}, tmp_path / "extra.pth")
    r = subprocess.run([sys.executable, "-m", "shapespace", "generator", "import-spgan", str(tmp_path / "extra.pth"),
                        "--template", str(template), "--out", str(tmp_path / "x.pt")], capture_output=True, text=True)
    assert r.returncode == 2 and "does not use" in r.stderr and "EdgeConv3.conv_out.weight" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x.pt").exists()
    del state["adain2.style.bias"]
    torch.save({"G_model": state}, tmp_path / "missing.pth")
    with pytest.raises(InputError, match="lacks 1 tensors, e.g. adain2.style.bias"):
        import_spgan(tmp_path / "missing.pth", template=template)
