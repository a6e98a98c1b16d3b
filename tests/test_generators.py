import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from shapespace.errors import InputError
from shapespace.generators import (
    SPGANConfig,
    SPGANGenerator,
    StyleSphereConfig,
    StyleSphereGenerator,
    available_defaults,
    check_generator,
    fibonacci_sphere,
    graph_latents,
    import_spgan,
    load_checkpoint,
    load_generator,
    load_template_xyz,
    save_generator,
)
from shapespace.generators.base import graph_bytes
from shapespace.generators.data import fit_latent_prior
from shapespace.generators.encoder import PointEncoder
from shapespace.generators.train import TrainConfig, Trainer, config_from_json
from shapespace.geometry import chamfer_distance, sample_surface
from shapespace.landmarks.projection import chamfer_fit
from shapespace.shapes import generate

SMALL_STYLE = StyleSphereConfig(n_points=256, latent_dim=16, width=32, style_dim=16, global_dim=32)
SMALL_SPGAN = SPGANConfig(n_points=128, latent_dim=16)


@pytest.fixture(params=["stylesphere", "stylesphere-legacy", "spgan"])
def gen(request):
    torch.manual_seed(0)
    if request.param.startswith("stylesphere"):
        pointwise = request.param == "stylesphere"
        return StyleSphereGenerator(StyleSphereConfig(**{**vars(SMALL_STYLE), "pointwise": pointwise})).eval()
    return SPGANGenerator(SPGANConfig(**vars(SMALL_SPGAN))).eval()


def test_contract_shapes_and_latent_layouts(gen):
    check_generator(gen)
    z = gen.sample_latent(3, seed=1)
    assert z.shape == (3, gen.latent_dim)
    pts = gen(z)
    assert pts.shape == (3, gen.n_points, 3)
    assert torch.isfinite(pts).all() and pts.abs().max() <= 1.0  # tanh tail
    # a per-point latent matrix with the same vector at every point is the same shape
    zp = gen.to_latent_mode(z, "per_point")
    assert zp.shape == (3, gen.n_points, gen.latent_dim)
    assert torch.allclose(gen(zp), pts, atol=1e-5)
    # ... and editing one region of the matrix changes the output
    zp2 = zp.clone()
    zp2[:, : gen.n_points // 2] += 1.0
    assert not torch.allclose(gen(zp2), pts, atol=1e-3)
    gen.latent_mode = "per_point"
    assert gen.latent_shape == (gen.n_points, gen.latent_dim)
    assert gen.sample_latent(2, seed=0).shape == (2, gen.n_points, gen.latent_dim)


def test_sample_latent_is_seeded(gen):
    assert torch.equal(gen.sample_latent(4, seed=7), gen.sample_latent(4, seed=7))
    assert not torch.equal(gen.sample_latent(4, seed=7), gen.sample_latent(4, seed=8))


def test_forward_rejects_wrong_latent_shape(gen):
    with pytest.raises(ValueError, match="latent must be"):
        gen(torch.zeros(2, gen.latent_dim + 1))


def test_differentiable_in_latent(gen):
    z = gen.sample_latent(2, seed=0).requires_grad_(True)
    gen(z).square().sum().backward()
    assert z.grad is not None and z.grad.abs().sum() > 0


def test_user_module_with_the_contract_is_accepted():
    class Mine(nn.Module):
        n_points = 10
        latent_shape = (4,)

        def __init__(self):
            super().__init__()
            self.lin = nn.Linear(4, 30)

        @property
        def device(self):
            return self.lin.weight.device

        def forward(self, z):
            return self.lin(z).view(-1, 10, 3)

        def sample_latent(self, n, seed=None):
            return torch.randn(n, 4, generator=torch.Generator().manual_seed(seed or 0))

    check_generator(Mine())
    with pytest.raises(TypeError):
        check_generator(object())


@pytest.mark.parametrize("make, small", [(StyleSphereGenerator, SMALL_STYLE), (SPGANGenerator, SMALL_SPGAN)])
def test_a_generator_leaves_the_callers_config_as_given(make, small):
    """A template of another size sets the generator's point count, not the caller's config's:
    the next generator built from that config has the config's count; and editing the config
    afterwards does not edit the generator's."""
    cfg = replace(small)
    g = make(cfg, template=fibonacci_sphere(small.n_points // 2))
    assert g.n_points == g.config.n_points == small.n_points // 2
    assert cfg == small
    assert make(cfg).n_points == small.n_points
    cfg.latent_std = 5.0
    assert g.config.latent_std == small.latent_std


def test_checkpoint_round_trip(gen, tmp_path):
    path = tmp_path / "g.pt"
    save_generator(gen, path, {"note": "hello"})
    back = load_checkpoint(path)
    assert type(back) is type(gen)
    assert back.metadata == {"note": "hello"}
    z = gen.sample_latent(2, seed=3)
    with torch.no_grad():
        assert torch.allclose(back(z), gen(z), atol=1e-6)
    # loading by path through the public entry point works too
    assert load_generator(path).n_points == gen.n_points


def test_fitted_latent_prior_is_sampled_and_saved(gen, tmp_path):
    C = gen.latent_dim
    loc = torch.full((C,), 2.0)
    tril = torch.diag(torch.full((C,), 0.5))
    gen.set_latent_prior(loc, tril)
    z = gen.sample_latent(4000, seed=1)
    z = z if z.dim() == 2 else z[:, 0]
    assert abs(z.mean().item() - 2.0) < 0.02 and abs(z.std().item() - 0.5) < 0.02
    save_generator(gen, tmp_path / "g.pt")
    back = load_checkpoint(tmp_path / "g.pt")
    assert torch.equal(back.sample_latent(3, seed=5), gen.sample_latent(3, seed=5))
    with pytest.raises(ValueError):
        gen.set_latent_prior(loc[:-1], tril)


def test_training_fits_the_prior_to_the_training_latents(tmp_path):
    torch.manual_seed(0)
    G = StyleSphereGenerator(StyleSphereConfig(**vars(SMALL_STYLE)))
    E = PointEncoder(G.latent_dim)
    pool = torch.rand(40, 300, 3)
    fit_latent_prior(G, E, pool, points=256)
    with torch.no_grad():
        mu = E(pool[:, :256])[0]
    torch.testing.assert_close(G.latent_loc, mu.mean(0), atol=1e-5, rtol=1e-4)


def test_checkpoint_errors_name_the_file(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint")
    with pytest.raises(InputError, match="junk.pt: not a readable torch checkpoint"):
        load_checkpoint(junk)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(InputError, match="foreign.pt: not a shapespace generator checkpoint"):
        load_checkpoint(foreign)
    g = StyleSphereGenerator(StyleSphereConfig(**vars(SMALL_STYLE)))
    path = tmp_path / "g.pt"
    save_generator(g, path)
    payload = torch.load(path, weights_only=True)
    payload["version"] = 99
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(InputError, match="newer"):
        load_checkpoint(tmp_path / "future.pt")
    payload["version"] = 1
    del payload["state_dict"]["head_2.weight"]
    torch.save(payload, tmp_path / "damaged.pt")
    with pytest.raises(InputError, match="damaged.pt: damaged generator checkpoint"):
        load_checkpoint(tmp_path / "damaged.pt")
    with pytest.raises(InputError, match="no such generator"):
        load_generator(tmp_path / "missing.pt")


def test_import_spgan_state_dict_from_the_authors_layout(tmp_path):
    tpl = tmp_path / "128.xyz"
    np.savetxt(tpl, fibonacci_sphere(128).numpy())
    torch.manual_seed(0)
    ref = SPGANGenerator(SPGANConfig(n_points=128), template=load_template_xyz(tpl)).eval()
    # their checkpoints: DataParallel-prefixed keys under "G_model", template not included
    sd = {"module." + k: v for k, v in ref.state_dict().items() if k != "template"}
    pth = tmp_path / "spgan_chair.pth"
    torch.save({"G_model": sd, "G_epoch": 2000}, pth)
    g = import_spgan(pth, template=tpl)
    assert g.latent_dim == 128 and g.config.k == 10 and g.n_points == 128
    z = ref.sample_latent(2, seed=0)
    with torch.no_grad():
        assert torch.allclose(g(z), ref(z), atol=1e-5)
    # the CLI converts it to a shapespace checkpoint that loads by path
    out = tmp_path / "imported.pt"
    r = subprocess.run([sys.executable, "-m", "shapespace", "generator", "import-spgan", str(pth),
                        "--template", str(tpl), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with torch.no_grad():
        assert torch.allclose(load_generator(out)(z), ref(z), atol=1e-5)
    # something that is not SP-GAN gets one line naming the file
    torch.save({"net.weight": torch.zeros(2)}, tmp_path / "other.pth")
    r = subprocess.run([sys.executable, "-m", "shapespace", "generator", "import-spgan",
                        str(tmp_path / "other.pth")], capture_output=True, text=True)
    assert r.returncode == 2
    assert "other.pth: not an SP-GAN generator state dict" in r.stderr
    assert "Traceback" not in r.stderr


def _toy_pool(n_shapes=6, n_pts=512, seed=0):
    """Boxes of random proportions: a quick stand-in for a shape family."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (n_shapes, n_pts, 3))
    axis = rng.integers(0, 3, (n_shapes, n_pts))
    pts[np.arange(n_shapes)[:, None], np.arange(n_pts)[None], axis] = np.sign(
        pts[np.arange(n_shapes)[:, None], np.arange(n_pts)[None], axis])
    sizes = rng.uniform(0.15, 0.5, (n_shapes, 1, 3))
    return (pts * sizes).astype(np.float32)


def _tiny_cfg(objective, steps):
    arch_cfg = {"n_points": 128, "latent_dim": 8, "width": 32, "style_dim": 16, "global_dim": 32}
    return TrainConfig(objective=objective, generator=arch_cfg, steps=steps, batch_size=4, points=128,
                       lr=3e-3, lr_g=1e-3, lr_d=1e-3, checkpoint_every=5)


def test_tiny_vae_training_reduces_chamfer(tmp_path):
    pool = _toy_pool()
    tr = Trainer(_tiny_cfg("vae", 60), pool, [f"s{i}" for i in range(6)], tmp_path / "g.pt", {})
    tr.run(progress=False)
    cd = np.array([h[2] for h in tr.history])
    assert cd[-10:].mean() < 0.6 * cd[:10].mean()
    g = load_generator(tmp_path / "g.pt")
    assert g.metadata["objective"] == "vae" and g.metadata["steps_done"] == 60
    assert g.encoder(torch.from_numpy(pool[:2]))[0].shape == (2, 8)  # the encoder ships with it


def test_tiny_gan_training_moves_both_players(tmp_path):
    pool = _toy_pool()
    tr = Trainer(_tiny_cfg("gan", 12), pool, ["a"] * 6, tmp_path / "g.pt", {})
    before = {k: v.clone() for k, v in tr.G.state_dict().items()}
    d_before = {k: v.clone() for k, v in tr.D.state_dict().items()}
    tr.run(progress=False)
    d_losses = [h[2] for h in tr.history]
    assert len(set(np.round(d_losses, 6))) > 1  # the losses move
    assert any(not torch.equal(before[k], v) for k, v in tr.G.state_dict().items())
    assert any(not torch.equal(d_before[k], v) for k, v in tr.D.state_dict().items())


def test_resumed_training_matches_an_uninterrupted_run(tmp_path):
    pool = _toy_pool()
    names = ["a"] * 6
    full = Trainer(_tiny_cfg("vae", 10), pool, names, tmp_path / "full.pt", {})
    full.run(progress=False)
    # a run "killed" after its step-5 checkpoint, then resumed from it
    part = Trainer(_tiny_cfg("vae", 10), pool, names, tmp_path / "part.pt", {})
    part.run(progress=False, until=5)
    assert not (tmp_path / "part.pt").exists()  # no final weights from an unfinished run
    resumed = Trainer(_tiny_cfg("vae", 10), pool, names, tmp_path / "part.pt", {})
    assert resumed.load_state() and resumed.step == 5
    resumed.run(progress=False)
    for k, v in full.G.state_dict().items():
        assert torch.allclose(v, resumed.G.state_dict()[k], atol=1e-6), k
    # a state made with other settings is refused, not silently mixed
    other = Trainer(TrainConfig(**{**vars(_tiny_cfg("vae", 10)), "lr": 0.5}), pool, names,
                    tmp_path / "part.pt", {})
    with pytest.raises(InputError, match="different settings"):
        other.load_state()


# the shipped weights fit held-out shapes at about 0.013 (chair, table) and 0.009 (airplane)
# of the bounding-box diagonal through their encoder: twice that is a regression
FIT_BOUND = {"chair": 0.025, "table": 0.025, "airplane": 0.018, "chair-gan": 0.025}


@pytest.mark.parametrize("category", ["chair", "table", "airplane", "chair-gan"])
def test_shipped_defaults_load_by_name_and_fit_unseen_shapes(category):
    """The shipped weights load in one line and reproduce held-out procedural shapes."""
    assert category in available_defaults()
    G = load_generator(category)
    with torch.no_grad():
        samples = G(G.sample_latent(4, seed=0))
    assert samples.shape == (4, 2048, 3) and torch.isfinite(samples).all()
    # samples are shapes of the working frame's size, not noise or a collapsed blob
    ext = samples.amax(1) - samples.amin(1)
    assert (ext.amax(1) > 0.7).all() and (ext.amax(1) < 1.3).all()
    # held-out seeds (training used 0..1023): the encoder's latent decodes to a close fit
    shapes = [generate(category.removesuffix("-gan"), 1_000_000 + k) for k in range(4)]
    target = torch.stack([torch.from_numpy(sample_surface(s.vertices, s.faces, 4096, seed=k)).float()
                          for k, s in enumerate(shapes)])
    with torch.no_grad():
        fit = chamfer_fit(G(G.encoder(target)[0]), target)
    assert fit.max() < FIT_BOUND[category], fit


def test_shipped_chair_gan_is_the_adversarial_fine_tune_of_the_chair_vae():
    """chair-gan: trained adversarially (with the Chamfer anchor) from the shipped chair VAE,
    saved as its EMA copy; it samples other shapes than the VAE from the same latents, and keeps
    the VAE's encoder and sampling prior."""
    gan, vae = load_generator("chair-gan"), load_generator("chair")
    meta = gan.metadata
    assert meta["objective"] == "gan" and meta["train_config"]["init_from"] == "chair"
    assert meta["train_config"]["recon_weight"] > 0 and meta["train_config"]["ema_decay"] > 0
    assert torch.equal(gan.latent_loc, vae.latent_loc)
    z = vae.sample_latent(4, seed=0)
    with torch.no_grad():
        a, b = gan(z), vae(z)
    d = chamfer_distance(a, b)
    assert (d > 1e-5).all() and (d < 0.01).all()  # moved by training, still the same chairs


def test_template_subsets_decode_exactly(gen):
    z = gen.sample_latent(3, seed=2).requires_grad_(True)
    idx = torch.randperm(gen.n_points, generator=torch.Generator().manual_seed(1))[: gen.n_points // 4]
    full = gen(z)
    sub = gen(z, template_idx=idx)
    torch.testing.assert_close(sub, full[:, idx], rtol=0, atol=1e-6)
    w = torch.randn(sub.shape, generator=torch.Generator().manual_seed(3))
    (g_sub,) = torch.autograd.grad((sub * w).sum(), z)
    (g_full,) = torch.autograd.grad((full[:, idx] * w).sum(), z)
    torch.testing.assert_close(g_sub, g_full, rtol=1e-4, atol=1e-6)


def test_a_legacy_checkpoint_loads_as_the_legacy_variant(tmp_path):
    """A checkpoint whose config has no ``pointwise`` (the weights shipped before it existed)
    decodes with the point statistics it was trained with."""
    torch.manual_seed(0)
    G = StyleSphereGenerator(StyleSphereConfig(**{**vars(SMALL_STYLE), "pointwise": False})).eval()
    path = tmp_path / "old.pt"
    save_generator(G, path)
    payload = torch.load(path, weights_only=True)
    conf = json.loads(payload["config"])
    del conf["pointwise"]
    payload["config"] = json.dumps(conf)
    torch.save(payload, path)
    H = load_generator(path)
    assert H.config.pointwise is False
    z = G.sample_latent(2, seed=1)
    with torch.no_grad():
        torch.testing.assert_close(H(z), G(z), rtol=0, atol=0)


def test_shipped_chair_decodes_a_subset_as_the_full_template():
    """G(z, template_idx=idx) == G(z)[:, idx] for the shipped chair generator, in value and in
    directional derivative (before, a subset was normalized on its own statistics)."""
    G = load_generator("chair")
    for p in G.parameters():
        p.requires_grad_(False)
    z = G.sample_latent(2, seed=9)
    idx = torch.randperm(G.n_points, generator=torch.Generator().manual_seed(0))[:128]
    with torch.no_grad():
        full, sub = G(z), G(z, template_idx=idx)
    torch.testing.assert_close(sub, full[:, idx], rtol=0, atol=1e-6)
    v = torch.randn(z.shape, generator=torch.Generator().manual_seed(1))
    _, d_full = torch.func.jvp(lambda x: G(x)[:, idx], (z,), (v,))
    _, d_sub = torch.func.jvp(lambda x: G(x, template_idx=idx), (z,), (v,))
    torch.testing.assert_close(d_sub, d_full, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("loss,disc", [("hinge", "sn"), ("ns", "plain")])
def test_stabilised_gan_trains_resumes_and_saves_its_average(tmp_path, loss, disc):
    """Hinge / non-saturating loss + R1 + a D without batch statistics + EMA: a run killed after
    its checkpoint and resumed ends exactly where an uninterrupted one does, and the saved
    generator is the EMA copy."""
    pool = _toy_pool()
    cfg = replace(_tiny_cfg("gan", 10), gan_loss=loss, discriminator=disc, r1_gamma=1.0, ema_decay=0.9)
    full = Trainer(cfg, pool, ["a"] * 6, tmp_path / "full.pt", {})
    full.run(progress=False)
    part = Trainer(cfg, pool, ["a"] * 6, tmp_path / "part.pt", {})
    part.run(progress=False, until=5)
    resumed = Trainer(cfg, pool, ["a"] * 6, tmp_path / "part.pt", {})
    assert resumed.load_state() and resumed.step == 5
    resumed.run(progress=False)
    for a, b in zip(full.G_ema.state_dict().values(), resumed.G_ema.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6)
    saved = load_generator(tmp_path / "full.pt")
    z = saved.sample_latent(2, seed=0)
    with torch.no_grad():
        assert torch.allclose(saved(z), full.G_ema(z), atol=1e-6)
        assert not torch.allclose(saved(z), full.G(z), atol=1e-4)  # the average, not the last G
    assert all(np.isfinite(h[1:]).all() for h in full.history)


def test_gan_options_are_checked(tmp_path):
    """Each setting's choices and bounds are its declaration's, checked where the config is
    written (or read: a config file's line names the file and the setting); the Trainer checks
    what depends on two settings."""
    pool = _toy_pool()
    with pytest.raises(InputError, match="r1_gamma"):
        Trainer(replace(_tiny_cfg("gan", 2), r1_gamma=1.0), pool, ["a"] * 6, tmp_path / "g.pt", {})
    with pytest.raises(InputError, match="ema_decay"):
        Trainer(replace(_tiny_cfg("gan", 2), ema_decay=1.0), pool, ["a"] * 6, tmp_path / "g.pt", {})
    with pytest.raises(ValueError, match=r"^Train gan_loss must be one of ls, hinge, ns, not 'wgan'$"):
        replace(_tiny_cfg("gan", 2), gan_loss="wgan")
    with pytest.raises(ValueError, match="Train discriminator must be one of spgan, sn, plain"):
        TrainConfig(discriminator="big")
    with pytest.raises(ValueError, match="Train recon_weight must be from 0 to 1000000, not -1.0"):
        TrainConfig(recon_weight=-1.0)
    for text, msg in (('{"gan_loss": "wgan"}', "cfg.json: Train gan_loss must be one of ls, hinge, ns, not 'wgan'"),
                      ('{"discriminator": 3}', "cfg.json: discriminator must be a string, not 3"),
                      ('{"ema_decay": 2}', "cfg.json: Train ema_decay must be from 0 to 1, not 2"),
                      ('{"generator": [1]}', "cfg.json: config: Train generator must be an object"),
                      ('{"init_from": 5}', "cfg.json: init_from must be a string, not 5")):
        with pytest.raises(InputError) as e:
            config_from_json(text, "cfg.json")
        assert str(e.value).startswith(msg), (text, str(e.value))


def test_gan_warm_start_begins_at_the_source_generator(tmp_path):
    pool = _toy_pool()
    src = Trainer(_tiny_cfg("vae", 3), pool, ["a"] * 6, tmp_path / "vae.pt", {})
    src.run(progress=False)
    vae = load_generator(tmp_path / "vae.pt")
    cfg = replace(_tiny_cfg("gan", 1), generator={}, init_from=str(tmp_path / "vae.pt"))
    tr = Trainer(cfg, pool, ["a"] * 6, tmp_path / "gan.pt", {})
    z = vae.sample_latent(3, seed=1)
    with torch.no_grad():
        assert torch.allclose(tr.G.eval()(z), vae(z))
    assert torch.allclose(tr.G.latent_loc, vae.latent_loc)  # samples like the VAE's training shapes
    tr.run(progress=False)
    gan = load_generator(tmp_path / "gan.pt")  # keeps the VAE's encoder as the projection's first guess
    pts = torch.from_numpy(pool[:2])
    assert torch.equal(gan.encoder(pts)[0], vae.encoder(pts)[0])
    assert gan.metadata["encoder"].startswith("from ")


def test_chamfer_anchor_keeps_a_fine_tune_reconstructing(tmp_path):
    """recon_weight: beside the adversarial loss, G(E(x)) is kept near x (E the VAE's frozen
    encoder). An anchored fine-tune reconstructs the training shapes better than the same
    fine-tune without the anchor, and its loss log carries the anchor's Chamfer distance."""
    pool = _toy_pool()
    src = Trainer(_tiny_cfg("vae", 40), pool, ["a"] * 6, tmp_path / "vae.pt", {})
    src.run(progress=False)
    vae = load_generator(tmp_path / "vae.pt")
    pts = torch.from_numpy(pool[:, :128])

    def recon_error(G):
        with torch.no_grad():
            return chamfer_distance(G.eval()(vae.encoder(pts)[0]), pts).mean().item()

    base = replace(_tiny_cfg("gan", 15), generator={}, init_from=str(tmp_path / "vae.pt"), lr_g=1e-2,
                   gan_loss="ns", discriminator="plain")
    free = Trainer(base, pool, ["a"] * 6, tmp_path / "free.pt", {})
    free.run(progress=False)
    anchored = Trainer(replace(base, recon_weight=30.0), pool, ["a"] * 6, tmp_path / "anchored.pt", {})
    anchored.run(progress=False)
    assert len(anchored.history[-1]) == 5 and anchored.history[-1][4] > 0
    assert recon_error(anchored.G) < 0.7 * recon_error(free.G)
    # the saved generator keeps the VAE's encoder and sampling prior
    saved = load_generator(tmp_path / "anchored.pt")
    assert torch.equal(saved.encoder(pts)[0], vae.encoder(pts)[0])
    assert torch.allclose(saved.latent_loc, vae.latent_loc)


def test_chamfer_anchor_needs_an_encoder(tmp_path):
    pool = _toy_pool()
    with pytest.raises(InputError, match="recon_weight"):
        Trainer(replace(_tiny_cfg("gan", 2), recon_weight=1.0), pool, ["a"] * 6, tmp_path / "g.pt", {})


def test_graph_budget_sets_the_latents_per_backward_and_refuses_bad_values(monkeypatch):
    G = load_generator("chair")
    small, large = graph_latents(G, 32), graph_latents(G, 512)
    assert 1 <= small < large  # more memory, more latents per pass
    monkeypatch.setenv("SHAPESPACE_GRAPH_MB", "512")
    assert graph_latents(G) == large
    for bad in ("lots", "1", "nan"):
        monkeypatch.setenv("SHAPESPACE_GRAPH_MB", bad)
        with pytest.raises(InputError, match="SHAPESPACE_GRAPH_MB"):
            graph_latents(G)


def test_subset_graphs_of_a_pointwise_generator_are_budgeted_by_their_points():
    """A pointwise StyleSphere's subset decode keeps about its share of a full decode's graph,
    so the budget holds that many more latents; the legacy variant's subsets are budgeted as
    full decodes (their point statistics keep the full template's activations)."""
    torch.manual_seed(0)
    for pointwise in (True, False):
        G = StyleSphereGenerator(StyleSphereConfig(**{**vars(SMALL_STYLE), "pointwise": pointwise})).eval()
        full, quarter = graph_latents(G, 16), graph_latents(G, 16, points=G.n_points // 4)
        if pointwise:
            assert 3.5 * full <= quarter <= 4.5 * full
            # what a quarter decode really keeps for its backward pass, measured the same way
            seen: dict[int, int] = {}

            def pack(t):
                seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
                return t

            idx = torch.arange(G.n_points // 4)
            sizes = []
            for b in (1, 2):
                seen.clear()
                z = G.sample_latent(b, seed=0).requires_grad_(True)
                with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
                    G(z, template_idx=idx)
                sizes.append(sum(seen.values()))
            assert sizes[1] - sizes[0] <= 0.3 * graph_bytes(G)
        else:
            assert quarter == full
