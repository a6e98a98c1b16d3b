"""SP-GAN (Li et al. 2021): sphere-guided point-cloud generator and its discriminator.

Written from the published architecture; module and parameter names follow the authors' public
code (``Generation/Generator.py`` with its default config: ``nk=20`` so k=10 neighbours,
``nz=128``, no attention, no equalised lr, no offset, no point head), so their generator state
dict loads with :func:`load_spgan_state_dict`.

Data flow for B shapes, N template points, latent width C (all tensors channel-first inside):
  style  = head([template, z])                       (B, 128, N)   per-point style
  x1     = AdaIN(lrelu(EdgeConv1(template)), style)   (B, 64, N)
  x2     = AdaIN(lrelu(EdgeConv2(x1)), style)         (B, 128, N)
  g      = global_conv(max_N x2)                      (B, 512)      global feature
  points = tanh-tail([g broadcast, x2])               (B, 3, N)  -> returned as (B, N, 3)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

from shapespace.errors import InputError
from shapespace.generators.base import SphereTemplateGenerator
from shapespace.generators.template import fibonacci_sphere


@dataclass
class SPGANConfig:
    """Defaults are the authors' (``Generation/config.py``)."""

    n_points: int = 2048
    latent_dim: int = 128  # nz
    k: int = 10  # nk // 2 with nk = 20
    style_dim: int = 128  # "dim" in the reference code
    global_dim: int = 512
    use_head: bool = False  # an MLP on the template before EdgeConv1
    neg_slope: float = 0.01  # LeakyReLU inside blocks ("neg")
    neg_slope_2: float = 0.2  # LeakyReLU after each EdgeConv ("neg_2")
    latent_std: float = 0.2  # nv: the training noise is N(0, 0.2^2)
    latent_mode: str = "global"  # SP-GAN samples one z and tiles it (n_rand=False)


def knn_edge_features(x: torch.Tensor, k: int) -> torch.Tensor:
    """EdgeConv input: (B, C, N) features -> (B, 2C, N, k) of [x_i, x_j - x_i] over the k
    nearest neighbours j != i of i in feature space."""
    B, C, N = x.shape
    xt = x.transpose(1, 2)  # (B, N, C)
    with torch.no_grad():
        sq = (xt * xt).sum(-1)
        d = sq[:, :, None] + sq[:, None, :] - 2.0 * torch.bmm(xt, xt.transpose(1, 2))
        idx = d.topk(k + 1, dim=-1, largest=False).indices[:, :, 1:]  # drop self
    nbr = _gather_rows(xt, idx)
    center = xt[:, :, None, :].expand(B, N, k, C)
    edge = torch.cat([center, nbr - center], dim=-1)  # (B, N, k, 2C)
    return edge.permute(0, 3, 1, 2).contiguous()


def _gather_rows(xt: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(B, N, C) rows gathered by (B, N, k) indices -> (B, N, k, C) without an N x N x C copy."""
    B, N, C = xt.shape
    k = idx.shape[-1]
    flat = (idx + torch.arange(B, device=idx.device)[:, None, None] * N).reshape(-1)
    return xt.reshape(B * N, C)[flat].reshape(B, N, k, C)


class AdaptivePointNorm(nn.Module):
    """Instance-normalize features per channel, then scale/shift them with a per-point style."""

    def __init__(self, channels: int, style_dim: int):
        super().__init__()
        self.norm = nn.InstanceNorm1d(channels)
        self.style = nn.Conv1d(style_dim, channels * 2, 1)
        # gamma starts at 1, beta at 0, as in the reference
        nn.init.normal_(self.style.weight)
        with torch.no_grad():
            self.style.bias.zero_()
            self.style.bias[:channels] = 1.0

    def forward(self, x: torch.Tensor, style: torch.Tensor) -> torch.Tensor:
        gamma, beta = self.style(style).chunk(2, dim=1)
        return gamma * self.norm(x) + beta


class EdgeBlock(nn.Module):
    """EdgeConv with learned, softmax-normalized neighbour weights: (B, Fin, N) -> (B, Fout, N)."""

    def __init__(self, fin: int, fout: int, k: int, neg: float = 0.01):
        super().__init__()
        self.k = k
        self.conv_w = nn.Sequential(
            nn.Conv2d(fin, fout // 2, 1), nn.BatchNorm2d(fout // 2), nn.LeakyReLU(neg, inplace=True),
            nn.Conv2d(fout // 2, fout, 1), nn.BatchNorm2d(fout), nn.LeakyReLU(neg, inplace=True),
        )
        self.conv_x = nn.Sequential(
            nn.Conv2d(2 * fin, fout, 1), nn.BatchNorm2d(fout), nn.LeakyReLU(neg, inplace=True),
        )
        self.conv_out = nn.Conv2d(fout, fout, (1, k))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = x.shape[1]
        e = knn_edge_features(x, self.k)  # (B, 2Fin, N, k)
        w = F.softmax(self.conv_w(e[:, c:]), dim=-1)  # weights from the offsets x_j - x_i
        return self.conv_out(self.conv_x(e) * w).squeeze(3)


class SPGANGenerator(SphereTemplateGenerator):
    """The SP-GAN generator. ``forward(z)``: (B, C) or (B, N, C) -> (B, N, 3)."""

    kind = "spgan"

    def __init__(self, config: SPGANConfig | None = None, template: torch.Tensor | None = None):
        cfg = config or SPGANConfig()
        if template is None:
            template = fibonacci_sphere(cfg.n_points)
        # a copy with the template's point count: the caller's config is left as given, and
        # changing it later does not change this generator's
        cfg = replace(cfg, n_points=int(template.shape[0]))
        super().__init__(template, cfg.latent_dim, cfg.latent_std, cfg.latent_mode)
        self.config = cfg
        d, neg = cfg.style_dim, cfg.neg_slope
        self.head = nn.Sequential(
            nn.Conv1d(3 + cfg.latent_dim, d, 1), nn.LeakyReLU(neg, inplace=True),
            nn.Conv1d(d, d, 1), nn.LeakyReLU(neg, inplace=True),
        )
        self.global_conv = nn.Sequential(
            nn.Linear(d, d), nn.BatchNorm1d(d), nn.LeakyReLU(neg, inplace=True),
            nn.Linear(d, cfg.global_dim), nn.BatchNorm1d(cfg.global_dim), nn.LeakyReLU(neg, inplace=True),
        )
        self.tail = nn.Sequential(
            nn.Conv1d(cfg.global_dim + d, 256, 1), nn.LeakyReLU(neg, inplace=True),
            nn.Conv1d(256, 64, 1), nn.LeakyReLU(neg, inplace=True),
            nn.Conv1d(64, 3, 1), nn.Tanh(),
        )
        if cfg.use_head:
            self.pc_head = nn.Sequential(
                nn.Conv1d(3, d // 2, 1), nn.LeakyReLU(inplace=True),
                nn.Conv1d(d // 2, d, 1), nn.LeakyReLU(inplace=True),
            )
            self.EdgeConv1 = EdgeBlock(d, d, cfg.k, neg)
            self.adain1 = AdaptivePointNorm(d, d)
        else:
            self.EdgeConv1 = EdgeBlock(3, 64, cfg.k, neg)
            self.adain1 = AdaptivePointNorm(64, d)
        self.EdgeConv2 = EdgeBlock(self.adain1.norm.num_features, d, cfg.k, neg)
        self.adain2 = AdaptivePointNorm(d, d)
        self.lrelu1 = nn.LeakyReLU(cfg.neg_slope_2)
        self.lrelu2 = nn.LeakyReLU(cfg.neg_slope_2)

    def _decode(self, z: torch.Tensor, template: torch.Tensor) -> torch.Tensor:
        B, N = z.shape[0], template.shape[0]
        tpl = template[None].expand(B, N, 3)
        if z.dim() == 2:
            z = z[:, None, :].expand(B, N, z.shape[-1])
        style = self.head(torch.cat([tpl, z], dim=-1).transpose(1, 2))  # (B, d, N)
        pc = tpl.transpose(1, 2)
        if self.config.use_head:
            pc = self.pc_head(pc)
        x1 = self.adain1(self.lrelu1(self.EdgeConv1(pc)), style)
        x2 = self.adain2(self.lrelu2(self.EdgeConv2(x1)), style)
        g = self.global_conv(x2.max(dim=2).values)  # (B, 512)
        out = self.tail(torch.cat([g[:, :, None].expand(B, g.shape[1], N), x2], dim=1))
        return out.transpose(1, 2)

    def config_dict(self) -> dict:
        return asdict(self.config)


class SPGANDiscriminator(nn.Module):
    """SP-GAN's PointNet discriminator: (B, N, 3) points -> (B,) realism logits."""

    def __init__(self, width: int = 1024, neg: float = 0.01):
        super().__init__()
        self.mlps = nn.Sequential(
            nn.Conv1d(3, 64, 1), nn.BatchNorm1d(64), nn.LeakyReLU(neg, inplace=True),
            nn.Conv1d(64, 128, 1), nn.BatchNorm1d(128), nn.LeakyReLU(neg, inplace=True),
            nn.Conv1d(128, 256, 1), nn.BatchNorm1d(256), nn.LeakyReLU(neg, inplace=True),
        )
        self.fc2 = nn.Sequential(nn.Conv1d(256, width, 1), nn.BatchNorm1d(width), nn.LeakyReLU(neg, inplace=True))
        self.mlp = nn.Sequential(
            nn.Linear(width, 512), nn.LeakyReLU(neg, inplace=True),
            nn.Linear(512, 256), nn.LeakyReLU(neg, inplace=True),
            nn.Linear(256, 64), nn.LeakyReLU(neg, inplace=True),
            nn.Linear(64, 1),
        )

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        f = self.fc2(self.mlps(points.transpose(1, 2)))
        return self.mlp(f.max(dim=2).values).squeeze(1)


class PointDiscriminator(nn.Module):
    """A PointNet discriminator without batch statistics, spectrally normalised or not:
    (B, N, 3) points -> (B,) realism logits.

    Each layer's Lipschitz constant is held near 1 (spectral norm), which keeps the
    discriminator from winning outright as SP-GAN's BatchNorm one did on our data; without
    BatchNorm each shape's logit depends on that shape alone, which an R1 penalty (a gradient
    per real shape) needs; ``spectral=False`` leaves the Lipschitz control to that penalty
    alone (as StyleGAN2 does). Max- and mean-pooled point features both feed the head, so a
    thin part moved out of place and a change of point density are both visible.

    ``gain`` scales the input points: a 1-Lipschitz network of coordinates in [-1, 1] can
    separate two shapes by no more than their point distances (about 0.1 for a blob against a
    chair), which kept the logits near 0 and the losses at chance for hundreds of steps; without
    spectral norm, PyTorch's default initialisation shrinks such small inputs layer by layer to
    the same effect. (SP-GAN's BatchNorm discriminator learns fast for another reason: the
    statistics of an all-real and an all-fake batch give the batch away, not the shapes.)
    """

    def __init__(self, width: int = 256, neg: float = 0.2, gain: float = 10.0, spectral: bool = True):
        super().__init__()
        self.gain = float(gain)
        sn = nn.utils.parametrizations.spectral_norm if spectral else (lambda m: m)
        self.points = nn.Sequential(
            sn(nn.Conv1d(3, 64, 1)), nn.LeakyReLU(neg),
            sn(nn.Conv1d(64, 128, 1)), nn.LeakyReLU(neg),
            sn(nn.Conv1d(128, width, 1)), nn.LeakyReLU(neg),
        )
        self.head = nn.Sequential(
            sn(nn.Linear(2 * width, 256)), nn.LeakyReLU(neg),
            sn(nn.Linear(256, 64)), nn.LeakyReLU(neg),
            sn(nn.Linear(64, 1)),
        )

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        f = self.points(self.gain * points.transpose(1, 2))  # (B, W, N)
        return self.head(torch.cat([f.max(dim=2).values, f.mean(dim=2)], dim=1)).squeeze(1)


def load_spgan_state_dict(state: dict, template: torch.Tensor | None = None, source: str = "state dict") -> SPGANGenerator:
    """Build an SPGANGenerator from the authors' generator state dict.

    Accepts a bare state dict, or a checkpoint dict holding one under ``G_model``/``G``/
    ``state_dict``; strips a DataParallel ``module.`` prefix; infers ``nz``, ``k`` and
    ``use_head`` from tensor shapes. Every tensor of the file must be used and every tensor of
    the generator (but the template, which their checkpoints do not hold) must be in it; else
    :class:`~shapespace.errors.InputError` naming ``source``.
    """
    for key in ("G_model", "G", "generator", "state_dict"):
        if isinstance(state.get(key), dict):
            state = state[key]
            break
    state = {k[7:] if k.startswith("module.") else k: v for k, v in state.items() if torch.is_tensor(v)}
    if "head.0.weight" not in state or "tail.4.weight" not in state:
        raise InputError(source, "not an SP-GAN generator state dict (no head.0 / tail.4 weights)")
    if any(k.startswith("attn.") for k in state) or any(k.endswith("weight_orig") for k in state):
        raise InputError(source, "SP-GAN variants with attention or equalised lr are not supported")
    cfg = SPGANConfig(
        latent_dim=int(state["head.0.weight"].shape[1]) - 3,
        style_dim=int(state["head.0.weight"].shape[0]),
        k=int(state["EdgeConv1.conv_out.weight"].shape[-1]),
        global_dim=int(state["global_conv.3.weight"].shape[0]),
        use_head="pc_head.0.weight" in state,
    )
    g = SPGANGenerator(cfg, template)  # its point count is the template's
    own = g.state_dict()
    missing = [k for k in own if k not in state and k != "template"]
    if missing:
        raise InputError(source, f"SP-GAN state dict lacks {len(missing)} tensors, e.g. {missing[0]}")
    extra = sorted(k for k in state if k not in own)
    if extra:  # every tensor of the file must land somewhere: leftovers mean another variant
        raise InputError(source, f"SP-GAN state dict has {len(extra)} tensors this generator does not use, "
                                 f"e.g. {extra[0]} (another variant of the architecture?)")
    bad = [k for k in own if k in state and own[k].shape != state[k].shape]
    if bad:
        raise InputError(source, f"tensor {bad[0]} has shape {tuple(state[bad[0]].shape)}, "
                                 f"expected {tuple(own[bad[0]].shape)}")
    g.load_state_dict({k: state[k] for k in own if k != "template"} | {"template": g.template}, strict=True)
    return g.eval()
