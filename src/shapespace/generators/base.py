"""The generator contract every later stage relies on.

A generator G maps a latent z to a point cloud of N points whose i-th point corresponds across
all shapes (one output point per point of a fixed template). Any ``torch.nn.Module`` with the
members of :class:`Generator` plugs into the pipeline unchanged (a test builds a space with a
generator written in the test file).

Latent layouts (the SP-GAN paper's two uses of its latent):
- ``"global"``: one C-vector per shape, z of shape (B, C), broadcast to every template point;
- ``"per_point"``: a latent matrix, z of shape (B, N, C), one C-vector per template point (the
  layout the exploration-space paper optimises in).
Both built-in generators accept either shape in ``forward``; ``latent_mode`` only decides what
``latent_shape`` and ``sample_latent`` produce.
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Iterator, Mapping
from typing import Protocol, runtime_checkable

import torch
from torch import nn

from shapespace.errors import InputError

LATENT_MODES = ("global", "per_point")


@runtime_checkable
class Generator(Protocol):
    """What the pipeline really needs from a generator (checked by ``check_generator``).

    Any object with these members plugs in: a ``torch.nn.Module`` subclass provides
    ``parameters``, ``state_dict`` and ``__call__`` itself. ``device`` says where latents go
    (``decode``); ``state_dict`` is hashed into a space's manifest, so that a space is never
    evaluated or rebuilt with other weights than it was built with; ``parameters`` are frozen
    while latents are optimised. Decoding a template subset (``template_idx``) is optional:
    only :class:`SphereTemplateGenerator` subclasses are asked for it (``template_subset``).
    """

    n_points: int

    @property
    def latent_shape(self) -> tuple[int, ...]:  # (C,) or (N, C)
        ...

    @property
    def device(self) -> torch.device:
        ...

    def __call__(self, z: torch.Tensor) -> torch.Tensor:  # (B, *latent_shape) -> (B, N, 3)
        ...

    def sample_latent(self, n: int, seed: int | None = None) -> torch.Tensor:  # (n, *latent_shape)
        ...

    def parameters(self) -> Iterator[nn.Parameter]:
        ...

    def state_dict(self) -> Mapping[str, torch.Tensor]:
        ...


class SphereTemplateGenerator(nn.Module):
    """Shared plumbing for generators driven by a fixed template (a sphere sampling).

    Subclasses implement ``_decode(z, template)`` with template (N, 3) and z either (B, C) or
    (B, N, C), returning (B, N, 3).
    """

    #: written into checkpoints; subclasses override
    kind: str = "abstract"

    def __init__(self, template: torch.Tensor, latent_dim: int, latent_std: float, latent_mode: str):
        super().__init__()
        if latent_mode not in LATENT_MODES:
            raise ValueError(f"latent_mode must be one of {LATENT_MODES}, not {latent_mode!r}")
        # A buffer so it follows .to(device) and is saved with the weights.
        self.register_buffer("template", template.float().contiguous())
        self.latent_dim = int(latent_dim)
        self.latent_std = float(latent_std)
        self.latent_mode = latent_mode

    # -- contract -------------------------------------------------------------------------
    @property
    def n_points(self) -> int:
        return int(self.template.shape[0])

    @property
    def latent_shape(self) -> tuple[int, ...]:
        if self.latent_mode == "global":
            return (self.latent_dim,)
        return (self.n_points, self.latent_dim)

    @property
    def device(self) -> torch.device:
        return self.template.device

    @property
    def dtype(self) -> torch.dtype:
        return self.template.dtype

    def set_latent_prior(self, loc: torch.Tensor, scale_tril: torch.Tensor) -> None:
        """Sample from N(loc, L L^T) instead of N(0, latent_std^2): loc (C,), scale_tril (C, C)
        lower-triangular. A VAE's training latents fill its N(0, I) prior unevenly; sampling
        their fitted Gaussian instead gives samples like the training shapes. Saved with the
        weights (buffers)."""
        C = self.latent_dim
        if tuple(loc.shape) != (C,) or tuple(scale_tril.shape) != (C, C):
            raise ValueError(f"need loc ({C},) and scale_tril ({C}, {C})")
        for name, t in (("latent_loc", loc), ("latent_scale_tril", scale_tril)):
            t = t.detach().to(self.template.device, self.template.dtype)
            if name in self._buffers:
                self._buffers[name] = t
            else:
                self.register_buffer(name, t)

    def sample_latent(self, n: int, seed: int | None = None) -> torch.Tensor:
        """(n, *latent_shape) latents from the generator's prior: N(0, latent_std^2), or the
        Gaussian fitted to the training latents where one is set (``set_latent_prior``).

        In per-point mode one global draw is repeated over the points, as SP-GAN samples
        shapes; the matrix can then be edited point by point.
        """
        gen = torch.Generator().manual_seed(int(seed)) if seed is not None else None
        z = torch.randn(n, self.latent_dim, generator=gen)
        if "latent_loc" in self._buffers:
            z = self.latent_loc.cpu() + z @ self.latent_scale_tril.cpu().T
        else:
            z = z * self.latent_std
        if self.latent_mode == "per_point":
            z = z[:, None, :].expand(n, self.n_points, self.latent_dim).contiguous()
        return z.to(device=self.device, dtype=self.dtype)

    def to_latent_mode(self, z: torch.Tensor, mode: str | None = None) -> torch.Tensor:
        """Convert latents between layouts: (B, C) -> (B, N, C) repeats; (B, N, C) -> (B, C) averages."""
        mode = mode or self.latent_mode
        if mode == "per_point" and z.dim() == 2:
            return z[:, None, :].expand(z.shape[0], self.n_points, z.shape[1]).contiguous()
        if mode == "global" and z.dim() == 3:
            return z.mean(dim=1)
        return z

    def forward(self, z: torch.Tensor, template_idx: torch.Tensor | None = None) -> torch.Tensor:
        """(B, C) or (B, N, C) latents -> (B, N, 3) points.

        template_idx: optional (n,) indices of a template subset; the output is then (B, n, 3),
        exactly ``forward(z)[:, template_idx]`` (the subset's points as the full template
        decodes them: a random subset gives an unbiased estimate of any mean over the points,
        and of its gradient). It saves only the work that depends on the unselected points
        alone (for StyleSphere, the per-point tail: about a third of a decode).
        """
        if z.dim() == 1 or (z.dim() == 2 and self.latent_mode == "per_point" and z.shape[0] == self.n_points):
            raise ValueError(f"latent must be batched: expected (B, {self.latent_dim}) or "
                             f"(B, {self.n_points}, {self.latent_dim}), got {tuple(z.shape)}")
        if z.shape[-1] != self.latent_dim or (z.dim() == 3 and z.shape[1] != self.n_points) or z.dim() > 3:
            raise ValueError(f"latent must be (B, {self.latent_dim}) or (B, {self.n_points}, "
                             f"{self.latent_dim}), got {tuple(z.shape)}")
        z = z.to(self.template.dtype)
        if template_idx is None:
            return self._decode(z, self.template)
        return self._decode_subset(z, torch.as_tensor(template_idx, device=self.template.device))

    def _decode(self, z: torch.Tensor, template: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _decode_subset(self, z: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Exactly ``_decode(z, template)[:, idx]`` (B, n, 3): the points of a subset as the full
        template decodes them. Points interact (normalization over the points, a pooled global
        feature, kNN), so a subset decoded on its own would be another shape; this default
        decodes everything and selects. Subclasses may skip work that only the unselected
        points need (``StyleSphereGenerator`` skips their tail)."""
        return self._decode(z, self.template)[:, idx]

    def config_dict(self) -> dict:  # pragma: no cover - abstract
        """JSON-serialisable constructor arguments (everything but the weights)."""
        raise NotImplementedError


def check_generator(obj: object) -> None:
    """Raise TypeError unless ``obj`` satisfies the generator contract (duck-typed)."""
    missing = [a for a in ("n_points", "latent_shape", "device", "sample_latent", "parameters", "state_dict")
               if not hasattr(obj, a)]
    if missing or not callable(obj):
        raise TypeError(f"{type(obj).__name__} is not a generator: missing {missing or ['__call__']}")


def template_subset(generator: Generator, k: int, gen: torch.Generator | None = None) -> torch.Tensor | None:
    """Random (k,) template indices for ``generator(z, template_idx=...)``, or None (decode all
    points) when k <= 0, k >= N, or the generator neither is a :class:`SphereTemplateGenerator`
    nor says ``decodes_subsets = True`` (a user's module need not support subsets).

    Subsets are decoded exactly (``G(z, idx) == G(z)[:, idx]``), so a mean over a random subset
    is an unbiased estimate of the mean over all points. It costs the subset's share of a full
    decode for a generator that decodes its points independently (``decodes_pointwise``: the
    pointwise StyleSphere), most of a full decode otherwise (the legacy StyleSphere, whose point
    statistics need every point); ``benchmarks/subset_decoding.py`` prints both."""
    n = generator.n_points
    subsets = isinstance(generator, SphereTemplateGenerator) or getattr(generator, "decodes_subsets", False)
    if k <= 0 or k >= n or not subsets:
        return None
    return torch.randperm(n, generator=gen)[:k].to(generator.device)


#: memory (MB) for the activations that decodes keep for a backward pass: the stages that
#: differentiate through G (projection, Phi) take as many latents at a time as fit in it
#: (``graph_latents``: 30 of the shipped StyleSphere). The saved tensors are what is counted;
#: a backward pass through them needs several times that at its peak (docs/space.md has a
#: 22-chair build's peaks). ``SHAPESPACE_GRAPH_MB`` overrides it, within GRAPH_MB_BOUNDS.
GRAPH_MB = 256
GRAPH_MB_BOUNDS = (16, 1 << 20)
_graph_bytes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def graph_bytes(generator: Generator) -> int:
    """Bytes a full decode of one latent keeps for its backward pass: the tensors autograd saves
    for a decode of two latents less those of one (each storage counted once, so the weights
    and what only the template determines cancel). Measured once per generator."""
    try:
        return _graph_bytes[generator]
    except (KeyError, TypeError):
        pass

    def saved(b: int) -> int:
        seen: dict[int, int] = {}

        def pack(t: torch.Tensor) -> torch.Tensor:
            st = t.untyped_storage()
            seen[st.data_ptr()] = st.nbytes()
            return t

        z = torch.as_tensor(generator.sample_latent(b, seed=0)).to(generator.device).requires_grad_(True)
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            generator(z)
        return sum(seen.values())

    n = max(saved(2) - saved(1), 1)
    try:
        _graph_bytes[generator] = n
    except TypeError:  # not weak-referenceable: measured again next time
        pass
    return n


def graph_latents(generator: Generator, budget_mb: float | None = None, points: int | None = None) -> int:
    """How many latents' decode graphs fit in ``budget_mb`` (default ``SHAPESPACE_GRAPH_MB`` or
    GRAPH_MB) -> >= 1. points: template points per decode (a subset); a generator whose points
    are decoded independently (``decodes_pointwise``) keeps a graph in proportion to them, any
    other one the full decode's."""
    if budget_mb is None:
        env = os.environ.get("SHAPESPACE_GRAPH_MB")
        try:
            budget_mb = float(env) if env else GRAPH_MB
        except ValueError:
            raise InputError("SHAPESPACE_GRAPH_MB", f"not a number: {env!r}") from None
    lo, hi = GRAPH_MB_BOUNDS
    if not lo <= budget_mb <= hi:
        raise InputError("SHAPESPACE_GRAPH_MB", f"{budget_mb:g} MB is outside [{lo}, {hi}]")
    per = graph_bytes(generator)
    if points is not None and getattr(generator, "decodes_pointwise", False):
        per = max(1, per * min(int(points), generator.n_points) // generator.n_points)
    return max(1, int(budget_mb * 2**20 // per))


def decode(generator: Generator, z: torch.Tensor, chunk: int = 64, **kwargs) -> torch.Tensor:
    """G(z) for a long (M, *latent_shape) batch, ``chunk`` latents at a time, on the generator's
    device -> (M, N, 3) there. Keeps autograd (wrap in ``torch.no_grad()`` when not needed)."""
    z = z.to(generator.device)
    return torch.cat([generator(z[i:i + chunk], **kwargs) for i in range(0, z.shape[0], chunk)])
