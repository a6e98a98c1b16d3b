"""StyleSphere: a small, fast sphere-template generator sized for laptop CPUs.

It keeps SP-GAN's structure -- a fixed sphere template, a style head on [template point,
latent], adaptive normalization, a global feature and a tanh tail -- but replaces the two
EdgeConv blocks (a kNN search over all points per layer, the slow part on a CPU) with per-point
layers on a positional encoding of the template. About 0.3 M parameters, and tens of times
faster per shape (``benchmarks/bench_generators.py`` prints both): later stages evaluate G tens
of thousands of times.

Two variants, chosen by ``StyleSphereConfig.pointwise``:

- ``pointwise=True`` (what training builds now): given z, every output point depends on its
  own template point only. The first normalization is over the template (z plays no part in
  it: its statistics are the same for every shape), the second normalizes each point over its
  channels (as StyleGAN's pixel norm), and the global feature is computed from z. So a subset
  decode runs on the subset alone and costs the subset's share of a full decode.
- ``pointwise=False`` (the weights shipped before 2026-12-18, still loadable): points also
  interact through the second AdaIN's statistics over the points and a mean-pooled global
  feature, so a subset decode needs the full template's statistics and saves only the tail
  (``benchmarks/subset_decoding.py``). Checkpoints without the field are this variant.

Decoding a template subset (``G(z, template_idx=idx)``) returns exactly ``G(z)[:, idx]``, in
value and in gradient, with either variant.

Shapes (B shapes, N template points, W width, S style width, C latent width, G global width):
  e      = embed(posenc(template))              (N, W)     shared by all shapes
  style  = head([template, z])                   (B, N, S)
  h1     = AdaIN_N(lrelu(L1 e), style)           (B, N, W)  statistics over the template
  h2     = AdaIN_W(lrelu(L2 h1), style)          (B, N, W)  pointwise: over each point's channels
         | AdaIN_N(lrelu(L2 h1), style)                     legacy: over the points
  g      = global(lrelu(Lz mean z))              (B, G)     pointwise: from z
         | global(mean_N h2)                                legacy: pooled
  points = tanh(tail([h2, g]))                   (B, N, 3)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

from shapespace.generators.base import SphereTemplateGenerator
from shapespace.generators.template import fibonacci_sphere


@dataclass
class StyleSphereConfig:
    n_points: int = 2048
    latent_dim: int = 128
    width: int = 128
    style_dim: int = 64  # half the width: the per-point style projection dominates the cost
    global_dim: int = 256
    pe_freqs: int = 4  # sinusoidal encoding of the template: frequencies 2^0 .. 2^(L-1)
    neg_slope: float = 0.2
    latent_std: float = 1.0  # the prior the latents were trained under (VAE: N(0, 1))
    latent_mode: str = "global"
    # every point decoded from its own template point and z alone (see the module docstring);
    # checkpoints written before the field existed are False
    pointwise: bool = True


class _PointAdaIN(nn.Module):
    """Normalization, then per-point scale/shift from the style. ``over="points"``: instance
    norm over the points of each shape; ``over="channels"``: each point over its own channels
    (no interaction between points)."""

    def __init__(self, channels: int, style_dim: int, over: str = "points"):
        super().__init__()
        self.over = over
        self.style = nn.Linear(style_dim, 2 * channels)
        with torch.no_grad():
            self.style.weight.mul_(0.1)
            self.style.bias.zero_()
            self.style.bias[:channels] = 1.0

    def forward(self, h: torch.Tensor, style: torch.Tensor) -> torch.Tensor:  # (B, N, W) or (N, W), (B, N, S)
        # statistics in one pass over h; normalize and modulate in one fused multiply-add. A
        # 2-d h is shared by the whole batch: normalized once, broadcast in the multiply-add.
        gamma, beta = self.style(style).chunk(2, dim=-1)
        return torch.addcmul(beta, gamma, normalize(h, h.dim() - 2 if self.over == "points" else -1))


def normalize(h: torch.Tensor, dim: int) -> torch.Tensor:
    """(h - mean) / std along ``dim`` (statistics in one pass over h)."""
    mu = h.mean(dim=dim, keepdim=True)
    var = (h * h).mean(dim=dim, keepdim=True) - mu * mu
    return (h - mu) * torch.rsqrt(var.clamp_min(0.0) + 1e-5)


class StyleSphereGenerator(SphereTemplateGenerator):
    """Default shapespace generator. ``forward(z)``: (B, C) or (B, N, C) -> (B, N, 3)."""

    kind = "stylesphere"

    def __init__(self, config: StyleSphereConfig | None = None, template: torch.Tensor | None = None):
        cfg = config or StyleSphereConfig()
        if template is None:
            template = fibonacci_sphere(cfg.n_points)
        # a copy with the template's point count: the caller's config is left as given, and
        # changing it later does not change this generator's
        cfg = replace(cfg, n_points=int(template.shape[0]))
        super().__init__(template, cfg.latent_dim, cfg.latent_std, cfg.latent_mode)
        self.config = cfg
        W, S, G = cfg.width, cfg.style_dim, cfg.global_dim
        pe_dim = 3 + 6 * cfg.pe_freqs
        self.embed = nn.Sequential(nn.Linear(pe_dim, W), nn.LeakyReLU(cfg.neg_slope), nn.Linear(W, W))
        # head layer 1 is split so a global z costs one (C x S) product per shape, not per point
        self.head_t = nn.Linear(3, S)
        self.head_z = nn.Linear(cfg.latent_dim, S, bias=False)
        self.head_2 = nn.Linear(S, S)
        self.l1, self.l2 = nn.Linear(W, W), nn.Linear(W, W)
        self.adain1 = _PointAdaIN(W, S)
        self.adain2 = _PointAdaIN(W, S, over="channels" if cfg.pointwise else "points")
        if cfg.pointwise:
            self.global_z = nn.Linear(cfg.latent_dim, W)
        self.global_mlp = nn.Sequential(nn.Linear(W, G), nn.LeakyReLU(cfg.neg_slope), nn.Linear(G, G))
        self.tail_h = nn.Linear(W, 128)
        self.tail_g = nn.Linear(G, 128, bias=False)
        self.tail = nn.Sequential(nn.LeakyReLU(cfg.neg_slope), nn.Linear(128, 64),
                                  nn.LeakyReLU(cfg.neg_slope), nn.Linear(64, 3))

    @property
    def decodes_pointwise(self) -> bool:
        """A subset decode costs the subset's share (``generators.base.graph_latents``)."""
        return bool(self.config.pointwise)

    def _posenc(self, t: torch.Tensor) -> torch.Tensor:
        freqs = (2.0 ** torch.arange(self.config.pe_freqs, device=t.device, dtype=t.dtype)) * math.pi
        a = t[:, :, None] * freqs  # (N, 3, L)
        return torch.cat([t, torch.sin(a).flatten(1), torch.cos(a).flatten(1)], dim=1)

    def _decode(self, z: torch.Tensor, t: torch.Tensor, idx: torch.Tensor | None = None) -> torch.Tensor:
        if self.config.pointwise:
            return self._decode_pointwise(z, t, idx)
        slope = self.config.neg_slope
        e = self.embed(self._posenc(t))  # (N, W)
        zs = self.head_z(z)  # (B, S) or (B, N, S)
        if zs.dim() == 2:
            zs = zs[:, None, :]
        style = F.leaky_relu(self.head_2(F.leaky_relu(self.head_t(t)[None] + zs, slope)), slope)
        h1 = self.adain1(F.leaky_relu(self.l1(e), slope), style)  # the template part is shared
        h2 = self.adain2(F.leaky_relu(self.l2(h1), slope), style)
        g = self.global_mlp(h2.mean(dim=1))  # (B, G): mean-pooled over the whole template
        if idx is not None:  # a subset: the statistics and g above are the full template's
            h2 = h2[:, idx]
        out = self.tail(self.tail_h(h2) + self.tail_g(g)[:, None, :])
        return torch.tanh(out)

    def _decode_pointwise(self, z: torch.Tensor, t: torch.Tensor, idx: torch.Tensor | None) -> torch.Tensor:
        """pointwise: the template part (embedding, first layer, its normalization over the
        template t) for all of t, shared by the batch; everything after it on the rows of
        ``idx`` alone (all of t when None)."""
        slope = self.config.neg_slope
        a = normalize(F.leaky_relu(self.l1(self.embed(self._posenc(t))), slope), 0)  # (N, W), no z in it
        zg = z.mean(dim=1) if z.dim() == 3 else z  # (B, C): the global feature's input
        if idx is not None:
            t, a = t[idx], a[idx]
            if z.dim() == 3:
                z = z[:, idx]
        zs = self.head_z(z)
        if zs.dim() == 2:
            zs = zs[:, None, :]
        style = F.leaky_relu(self.head_2(F.leaky_relu(self.head_t(t)[None] + zs, slope)), slope)
        gamma, beta = self.adain1.style(style).chunk(2, dim=-1)
        h1 = torch.addcmul(beta, gamma, a)
        h2 = self.adain2(F.leaky_relu(self.l2(h1), slope), style)  # each point over its channels
        g = self.global_mlp(F.leaky_relu(self.global_z(zg), slope))  # (B, G)
        out = self.tail(self.tail_h(h2) + self.tail_g(g)[:, None, :])
        return torch.tanh(out)

    def _decode_subset(self, z: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Exactly ``_decode(z, template)[:, idx]``. pointwise: the subset is decoded on its own
        (its template statistics are the full template's, which no latent changes). Legacy: the
        normalization statistics and the pooled feature depend on every template point, so they
        are computed on the full template (for each latent); only the tail, purely per point,
        runs on the subset alone."""
        return self._decode(z, self.template, idx)

    def config_dict(self) -> dict:
        return asdict(self.config)
