"""The adversarial objective's pieces: the discriminator choice, the per-shape losses and the
warm start of a generator from another's weights (``TrainConfig.init_from``). The loop that
uses them is ``train.Trainer``."""

from __future__ import annotations

import torch

from shapespace.errors import InputError
from shapespace.generators import load_generator
from shapespace.generators.spgan import PointDiscriminator, SPGANConfig, SPGANDiscriminator, SPGANGenerator
from shapespace.generators.style import StyleSphereConfig, StyleSphereGenerator
from shapespace.store.schema import dataclass_from_dict


def warm_start(cfg):
    """A fresh generator of ``cfg.init_from``'s architecture and config holding its weights
    (its sampling prior included, so a GAN fine-tune starts from the shapes it samples)."""
    src = load_generator(cfg.init_from)
    kind = getattr(src, "kind", "")
    if kind != cfg.architecture:
        raise InputError(cfg.init_from, f"is a {kind or type(src).__name__} generator, not {cfg.architecture}")
    if cfg.generator:
        raise InputError("--config", "generator overrides cannot be combined with init_from")
    cls, conf = (StyleSphereGenerator, StyleSphereConfig) if kind == "stylesphere" else (SPGANGenerator, SPGANConfig)
    G = cls(dataclass_from_dict(conf, src.config_dict(), str(cfg.init_from)), src.template.clone())
    if "latent_loc" in src._buffers:
        G.set_latent_prior(src.latent_loc, src.latent_scale_tril)
    # the VAE's encoder rides along as a submodule; the generator's own tensors are the rest
    G.load_state_dict({k: v for k, v in src.state_dict().items() if not k.startswith("encoder.")})
    return G


def make_discriminator(cfg) -> torch.nn.Module:
    if cfg.discriminator == "spgan":
        return SPGANDiscriminator(width=256)
    return PointDiscriminator(width=256, spectral=cfg.discriminator == "sn")


def gan_losses(kind: str, d_real: torch.Tensor, d_fake: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-shape discriminator losses on (B,) real and (B,) fake logits (the sum is D's loss)."""
    if kind == "ls":
        return 0.5 * (d_real - 1).pow(2), 0.5 * d_fake.pow(2)
    if kind == "hinge":
        return torch.relu(1 - d_real), torch.relu(1 + d_fake)
    return torch.nn.functional.softplus(-d_real), torch.nn.functional.softplus(d_fake)


def generator_loss(kind: str, d_fake: torch.Tensor) -> torch.Tensor:
    """Per-shape generator loss on (B,) fake logits."""
    if kind == "ls":
        return 0.5 * (d_fake - 1).pow(2)
    if kind == "hinge":
        return -d_fake
    return torch.nn.functional.softplus(-d_fake)
