"""Self-describing generator checkpoints.

A checkpoint is one ``torch.save`` file holding only strings, ints and tensors (so it loads
with ``weights_only=True``, never running code):
  format: "shapespace-generator", version: 1, kind: "stylesphere" | "spgan",
  config: JSON text of the constructor arguments, metadata: JSON text (training provenance,
  metrics), state_dict: the weights (template included).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import torch

from shapespace.errors import InputError
from shapespace.generators.encoder import PointEncoder
from shapespace.generators.spgan import SPGANConfig, SPGANGenerator
from shapespace.generators.style import StyleSphereConfig, StyleSphereGenerator
from shapespace.store.atomic import write_bytes

FORMAT = "shapespace-generator"
VERSION = 1


def _kinds() -> dict:
    return {"spgan": (SPGANGenerator, SPGANConfig), "stylesphere": (StyleSphereGenerator, StyleSphereConfig)}


def checkpoint_bytes(generator, metadata: dict | None = None, encoder=None) -> bytes:
    """Serialise a built-in generator (config + weights + metadata) to checkpoint bytes.

    encoder: an optional :class:`~shapespace.generators.encoder.PointEncoder` stored beside it
    (defaults to ``generator.encoder`` when the generator carries one).
    """
    encoder = encoder if encoder is not None else getattr(generator, "encoder", None)
    state = {k: v.detach().cpu().clone() for k, v in generator.state_dict().items() if not k.startswith("encoder.")}
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "kind": generator.kind,
        "config": json.dumps(generator.config_dict()),
        "metadata": json.dumps(metadata or {}),
        "state_dict": state,
    }
    if encoder is not None:
        payload["encoder_config"] = json.dumps(encoder.config_dict())
        payload["encoder_state_dict"] = {k: v.detach().cpu().clone() for k, v in encoder.state_dict().items()}
    buf = io.BytesIO()
    torch.save(payload, buf)
    return buf.getvalue()


def save_generator(generator, path: str | Path, metadata: dict | None = None, encoder=None) -> None:
    """Write a checkpoint atomically (a killed save never leaves a half-written file)."""
    write_bytes(path, checkpoint_bytes(generator, metadata, encoder))


def read_checkpoint(path: str | Path) -> dict:
    """Load and validate the raw checkpoint dict; InputError (naming ``path``) if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such generator checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for foreign / damaged files
        raise InputError(path, f"not a readable torch checkpoint ({type(e).__name__})") from None
    if not isinstance(payload, dict):
        raise InputError(path, "not a generator checkpoint (top level is not a dict)")
    return payload


def generator_from_payload(payload: dict, source: str | Path):
    """Build the generator described by a validated payload (see :func:`read_checkpoint`)."""
    if payload.get("format") != FORMAT:
        raise InputError(source, "not a shapespace generator checkpoint (use `shapespace generator "
                                 "import-spgan` for an SP-GAN state dict)")
    version = payload.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise InputError(source, f"checkpoint version {version!r} is newer than this shapespace reads ({VERSION})")
    kinds = _kinds()
    kind = payload.get("kind")
    if kind not in kinds:
        raise InputError(source, f"unknown generator kind {kind!r}")
    cls, cfg_cls = kinds[kind]
    try:
        conf = json.loads(payload["config"])
        if kind == "stylesphere":
            conf.setdefault("pointwise", False)  # written before the pointwise variant existed
        cfg = cfg_cls(**conf)
        state = payload["state_dict"]
        gen = cls(cfg, template=state["template"])
        if "latent_loc" in state:
            gen.set_latent_prior(state["latent_loc"], state["latent_scale_tril"])
        gen.load_state_dict(state, strict=True)
        if "encoder_state_dict" in payload:
            enc = PointEncoder(**json.loads(payload["encoder_config"]))
            enc.load_state_dict(payload["encoder_state_dict"], strict=True)
            gen.encoder = enc.eval()
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        first = (str(e).splitlines() or [""])[0][:120]
        raise InputError(source, f"damaged generator checkpoint ({type(e).__name__}: {first})") from None
    bad = [k for k, v in gen.state_dict().items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:  # NaN weights would surface much later as a baffling error in the distances
        raise InputError(source, f"damaged generator checkpoint (non-finite weights in {bad[0]}"
                                 f"{f' and {len(bad) - 1} more tensors' if len(bad) > 1 else ''})")
    try:
        meta = json.loads(payload.get("metadata") or "{}")
    except (TypeError, ValueError):
        raise InputError(source, "damaged generator checkpoint (its metadata is not JSON)") from None
    gen.metadata = meta if isinstance(meta, dict) else {"value": meta}
    return gen.eval()


def load_checkpoint(path: str | Path):
    """Generator from a shapespace checkpoint file, on CPU, in eval mode."""
    return generator_from_payload(read_checkpoint(path), path)
