"""Generators G: latent z -> (B, N, 3) point clouds with dense correspondence.

>>> from shapespace.generators import load_generator
>>> G = load_generator("chair")            # shipped default, trained on procedural chairs
>>> pts = G(G.sample_latent(4, seed=0))    # (4, 2048, 3)
"""

from __future__ import annotations

from pathlib import Path

import torch

from shapespace.errors import InputError
from shapespace.generators.base import (
    LATENT_MODES,
    Generator,
    SphereTemplateGenerator,
    check_generator,
    decode,
    graph_latents,
    template_subset,
)
from shapespace.generators.checkpoint import load_checkpoint, read_checkpoint, save_generator
from shapespace.generators.spgan import SPGANConfig, SPGANDiscriminator, SPGANGenerator, load_spgan_state_dict
from shapespace.generators.style import StyleSphereConfig, StyleSphereGenerator
from shapespace.generators.template import fibonacci_sphere, load_template_xyz

WEIGHTS_DIR = Path(__file__).parent / "weights"
DEFAULT_NAMES = ("chair", "table", "airplane", "chair-gan")  # chair-gan: adversarial fine-tune of chair
#: the defaults shipped before the pointwise StyleSphere (2026-12-18), kept under their own names
#: so that spaces built with them still evaluate (``space.inputs.space_generator`` finds them)
LEGACY_NAMES = ("chair-v1", "table-v1", "airplane-v1", "chair-gan-v1")


def default_generator_path(name: str) -> Path:
    return WEIGHTS_DIR / f"{name}.pt"


def available_defaults() -> list[str]:
    """Names of the shipped generators present in this installation (the defaults, then the
    earlier defaults kept under ``-v1`` names)."""
    return [n for n in DEFAULT_NAMES + LEGACY_NAMES if default_generator_path(n).is_file()]


def load_generator(name_or_path: str | Path, device: str | torch.device | None = None,
                   latent_mode: str | None = None):
    """A generator by default name (``chair``, ``table``, ``airplane``) or checkpoint path.

    device: where to put it (default CPU); latent_mode: override ``"global"``/``"per_point"``.
    """
    p = Path(name_or_path)
    if str(name_or_path) in DEFAULT_NAMES + LEGACY_NAMES:
        p = default_generator_path(str(name_or_path))
        if not p.is_file():
            raise InputError(name_or_path, "default generator weights are not installed (see scripts/train_defaults.sh)")
    elif not p.exists():
        raise InputError(name_or_path, f"no such generator (a checkpoint file or one of {', '.join(DEFAULT_NAMES)})")
    gen = load_checkpoint(p)
    if latent_mode is not None:
        if latent_mode not in LATENT_MODES:
            raise InputError("latent_mode", f"must be one of {LATENT_MODES}")
        gen.latent_mode = latent_mode
    if device is not None:
        gen = gen.to(device)
    return gen


def import_spgan(path: str | Path, template: str | Path | None = None) -> SPGANGenerator:
    """Load the authors' SP-GAN generator weights (``.pth``) into an :class:`SPGANGenerator`.

    template: their ``template/balls/N.xyz`` file; without it a Fibonacci sphere of 2048 points
    is used (the authors' exact sphere sampling matters for reproducing their outputs).
    """
    payload = read_checkpoint(path)
    tpl = load_template_xyz(template) if template is not None else None
    return load_spgan_state_dict(payload, tpl, source=str(path))


__all__ = [
    "Generator", "SphereTemplateGenerator", "check_generator", "LATENT_MODES", "decode", "graph_latents", "template_subset",
    "SPGANConfig", "SPGANGenerator", "SPGANDiscriminator", "load_spgan_state_dict", "import_spgan",
    "StyleSphereConfig", "StyleSphereGenerator", "fibonacci_sphere", "load_template_xyz",
    "load_generator", "save_generator", "load_checkpoint", "available_defaults", "DEFAULT_NAMES", "LEGACY_NAMES",
]
