"""ShapeFlow (Jiang et al., NeurIPS 2020), the paper's strongest baseline in table 1, sized for a CPU.

A learned deformation space over the landmarks: every landmark i has a latent code c_i (an
auto-decoder: the codes are trained with the network, no encoder), and a velocity network
v(x, c) conditioned on a latent code. The deformation from shape i to shape j goes through the
hub (the latent origin): along the latent segment from c_i to 0, then from 0 to c_j. On the leg
from the hub to c, with s in [0, 1] and latent s c,

    dx/ds = |c| a v(x, s c)            (a: a learned scale)

and the leg from c to the hub is the same ODE integrated backwards, so i -> hub is the inverse
of hub -> i and every deformation is a composition of two invertible flows (ShapeFlow's
hub-and-spoke). Training minimises the symmetric Chamfer distance between the deformed source
samples and the target samples over random landmark pairs, with ShapeFlow's regularisers
available here: mirror symmetry of the velocity field (about the working frame's x = 0 plane,
left-right for a shape facing -z) and an L2 prior on the codes (the auto-decoder's).

How it is smaller than the published model (stated in docs/evaluation.md too): a 4-layer MLP
velocity network of width 64 instead of the published IM-NET-style network of width 512 on
512-d codes; 32-d codes; fixed-step RK4 (2 steps per leg in training, 8 at evaluation)
backpropagated directly, instead of an adaptive dopri5 solver with the adjoint method; 256
points per shape per step and some 1500 steps on the space's own landmarks instead of days of
GPU training on thousands of ShapeNet shapes; no divergence-free (volume-conserving) variant.

Trained once per space and cached beside it (``<name>.shapeflow/``: ``model.pt``, a state dict
with the optimiser's state, ``torch.load(weights_only=True)``; ``state.json``), written
atomically every ``checkpoint_every`` steps, so a killed training resumes where it stopped.

Shapes: n landmarks, B pairs, P points, d code width, T+1 frames, V mesh vertices.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from shapespace.geometry import chamfer_distance, sample_surface
from shapespace.store.atomic import write_bytes, write_json
from shapespace.store.schema import MAX_ITERATIONS, MAX_POINTS, MAX_SEED, check_fields, option

__all__ = ["ShapeFlow", "ShapeFlowConfig", "shapeflow_path", "train_shapeflow"]

log = logging.getLogger(__name__)
FORMAT = "shapespace-shapeflow"


@dataclass
class ShapeFlowConfig:
    """The baseline's size and training, each setting declared with its bounds (``option``)."""

    # widths: the published model's are 512 (codes and network)
    code_dim: int = option(32, lo=1, hi=1024, help="width of every landmark's latent code")
    width: int = option(64, lo=1, hi=4096, help="hidden width of the velocity MLP")
    layers: int = option(4, lo=1, hi=64, help="hidden layers of the velocity MLP")
    steps: int = option(1500, lo=1, hi=MAX_ITERATIONS, help="training steps")
    batch: int = option(8, lo=1, hi=4096, help="landmark pairs per step")
    points: int = option(256, lo=1, hi=MAX_POINTS,
                         help="points per shape per step (fresh random subsets of the samples)")
    samples: int = option(4096, lo=1, hi=MAX_POINTS, help="surface samples kept per landmark")
    # Adam's steps past 1 diverge at once
    lr: float = option(1e-3, lo=0, hi=1, above=True, help="Adam step of the velocity network")
    code_lr: float = option(3e-3, lo=0, hi=1, above=True, help="Adam step of the codes")
    # each RK4 step is four evaluations of the network on every point, backpropagated
    ode_steps: int = option(2, lo=1, hi=1000, help="RK4 steps per leg in training")
    eval_ode_steps: int = option(8, lo=1, hi=1000, help="RK4 steps per leg when deforming meshes")
    code_reg: float = option(1e-3, lo=0, hi=1e6, help="weight of the codes' L2 prior (mean |c|^2)")
    symmetric: bool = option(True, help="mirror-symmetric velocity field about x = 0")
    checkpoint_every: int = option(100, lo=1, hi=MAX_ITERATIONS, help="training steps between checkpoints")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the codes, the network and every step's draws")

    def __post_init__(self):
        check_fields(self)


class ShapeFlow(nn.Module):
    """Codes (n, d) and the velocity network v(x, c): (B, P, 3), (B, d) -> (B, P, 3)."""

    def __init__(self, n: int, config: ShapeFlowConfig | None = None):
        super().__init__()
        cfg = config or ShapeFlowConfig()
        self.config = cfg
        g = torch.Generator().manual_seed(cfg.seed)
        # codes start small and apart: every shape starts near the hub with its own direction
        self.codes = nn.Parameter(0.1 * torch.randn(n, cfg.code_dim, generator=g))
        layers: list[nn.Module] = [nn.Linear(3 + cfg.code_dim, cfg.width), nn.Softplus(beta=10)]
        for _ in range(cfg.layers - 1):
            layers += [nn.Linear(cfg.width, cfg.width), nn.Softplus(beta=10)]
        layers.append(nn.Linear(cfg.width, 3))
        self.net = nn.Sequential(*layers)
        self.scale = nn.Parameter(torch.tensor(1.0))

    def velocity(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """v(x, c): x (B, P, 3), c (B, d) -> (B, P, 3); mirror-equivariant when ``symmetric``
        (v(Mx) = M v(x), M the reflection x -> -x), so symmetric shapes stay symmetric."""
        def raw(p):
            return self.net(torch.cat([p, c[:, None].expand(-1, p.shape[1], -1)], -1))
        if not self.config.symmetric:
            return raw(x)
        m = x.new_tensor([-1.0, 1.0, 1.0])
        both = raw(torch.cat([x, x * m], 1))
        P = x.shape[1]
        return 0.5 * (both[:, :P] + both[:, P:] * m)

    def leg(self, x: torch.Tensor, c: torch.Tensor, s0: float, s1: float, n: int) -> torch.Tensor:
        """Integrate dx/ds = |c| a v(x, s c) from s0 to s1 (either way) with n RK4 steps:
        x (B, P, 3), c (B, d) -> (B, P, 3)."""
        if n == 0 or s0 == s1:
            return x
        speed = (c.norm(dim=-1) * self.scale)[:, None, None]
        h = (s1 - s0) / n

        def f(p, s):
            return speed * self.velocity(p, s * c)
        s = s0
        for _ in range(n):
            k1 = f(x, s)
            k2 = f(x + 0.5 * h * k1, s + 0.5 * h)
            k3 = f(x + 0.5 * h * k2, s + 0.5 * h)
            k4 = f(x + h * k3, s + h)
            x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
            s += h
        return x

    def deform(self, x: torch.Tensor, i: torch.Tensor, j: torch.Tensor, n: int) -> torch.Tensor:
        """Points x (B, P, 3) of shapes i (B,) carried to shapes j (B,) through the hub, n RK4
        steps per leg."""
        return self.leg(self.leg(x, self.codes[i], 1.0, 0.0, n), self.codes[j], 0.0, 1.0, n)

    @torch.no_grad()
    def frames(self, vertices, i: int, j: int, times) -> np.ndarray:
        """Vertices (V, 3) of shape i deformed towards shape j at ``times`` (increasing, in
        [0, 1]; t is the share of the latent path i -> hub -> j, by latent length) ->
        (len(times), V, 3). Each leg is split into ``eval_ode_steps`` RK4 steps."""
        x = torch.as_tensor(np.asarray(vertices), dtype=torch.float32)[None]
        ci, cj = self.codes[i:i + 1], self.codes[j:j + 1]
        li, lj = float(ci.norm()), float(cj.norm())
        split = li / max(li + lj, 1e-12)
        n = self.config.eval_ode_steps
        out, t_at = [], 0.0
        for t in np.asarray(times, dtype=np.float64):
            if t < t_at - 1e-12:
                raise ValueError("ShapeFlow.frames: times must increase")
            # the latent parameter of each leg at t: first leg s from 1 to 0, second 0 to 1
            for a, b, lo, hi in ((t_at, t, 0.0, split), (t_at, t, split, 1.0)):
                a, b = max(a, lo), min(b, hi)
                if b <= a:
                    continue
                w = hi - lo
                k = max(1, int(np.ceil(n * (b - a) / max(w, 1e-12))))
                if lo == 0.0:
                    x = self.leg(x, ci, 1 - a / max(w, 1e-12), 1 - b / max(w, 1e-12), k)
                else:
                    x = self.leg(x, cj, (a - lo) / max(w, 1e-12), (b - lo) / max(w, 1e-12), k)
            t_at = float(t)
            out.append(x[0].numpy().copy())
        return np.stack(out)


def shapeflow_path(space_path: str | Path) -> Path:
    """``<dir>/<name>.shapeflow`` next to the space ``<dir>/<name>.space``."""
    p = Path(space_path)
    stem = p.name[: -len(".space")] if p.name.endswith(".space") else p.name
    return p.with_name(stem + ".shapeflow")


def _key(meshes, cfg: ShapeFlowConfig) -> str:
    """What the trained model depends on: the landmark meshes and the settings (not ``steps``,
    so a longer training resumes a shorter one)."""
    h = hashlib.sha256(b"shapeflow-2")  # 2: per-step draws (a checkpoint of 1 is trained again)
    for m in meshes:
        h.update(np.ascontiguousarray(m.vertices, np.float32).tobytes())
        h.update(np.ascontiguousarray(m.faces, np.int64).tobytes())
    d = asdict(cfg)
    d.pop("steps")
    d.pop("checkpoint_every")
    h.update(json.dumps(d, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _save(out: Path, model: ShapeFlow, opt: torch.optim.Optimizer, step: int, key: str, losses: list[float]) -> None:
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "model": model.state_dict(), "optimizer": opt.state_dict()}, buf)
    write_bytes(out / "model.pt", buf.getvalue())
    write_json(out / "state.json", {"format": FORMAT, "key": key, "step": step, "config": asdict(model.config),
                                    "landmarks": int(model.codes.shape[0]), "loss": losses})


def _optimizer(model: ShapeFlow, cfg: ShapeFlowConfig) -> torch.optim.Optimizer:
    net = [p for n, p in model.named_parameters() if n != "codes"]
    return torch.optim.Adam([{"params": net, "lr": cfg.lr}, {"params": [model.codes], "lr": cfg.code_lr}])


def train_shapeflow(meshes, out: str | Path | None = None, config: ShapeFlowConfig | None = None,
                    progress: bool = True) -> tuple[ShapeFlow, dict]:
    """Train ShapeFlow on ``meshes`` (objects with ``vertices`` (V, 3) and ``faces`` (F, 3), in
    the space's working frame). With ``out`` the training is cached there: a finished model is
    loaded, an unfinished one resumed, one of other meshes or settings retrained. -> the model
    (eval mode, no grad) and {"steps", "loss_start", "loss_end", "resumed_at", "seconds"}."""
    cfg = config or ShapeFlowConfig()
    n = len(meshes)
    if n < 2:
        raise ValueError("ShapeFlow needs at least 2 landmarks")
    torch.manual_seed(cfg.seed)
    model = ShapeFlow(n, cfg)
    opt = _optimizer(model, cfg)
    key = _key(meshes, cfg)
    step, losses = 0, []
    out = Path(out) if out is not None else None
    if out is not None and (out / "state.json").is_file() and (out / "model.pt").is_file():
        try:
            st = json.loads((out / "state.json").read_text())
            if st.get("key") == key:
                d = torch.load(out / "model.pt", map_location="cpu", weights_only=True)
                model.load_state_dict(d["model"])
                opt.load_state_dict(d["optimizer"])
                step, losses = int(st["step"]), list(st.get("loss", []))
            else:
                log.info("%s: trained on other landmarks or settings; training again", out)
        except (OSError, ValueError, KeyError, RuntimeError) as e:
            log.warning("%s: unreadable checkpoint (%s); training again", out, type(e).__name__)
            model, step, losses = ShapeFlow(n, cfg), 0, []
            opt = _optimizer(model, cfg)
    resumed_at = step
    clouds = torch.from_numpy(np.stack([sample_surface(m.vertices, m.faces, cfg.samples, seed=101 + k)
                                        for k, m in enumerate(meshes)])).float()  # (n, S, 3)
    g = torch.Generator()
    t0 = time.time()
    model.train()
    bar = tqdm(total=cfg.steps, initial=min(step, cfg.steps), desc="training ShapeFlow", disable=not progress,
               leave=False)
    while step < cfg.steps:
        # each step's draws depend on the step alone, so a resumed training takes the same steps
        g.manual_seed(cfg.seed * 1_000_003 + step)
        i = torch.randint(0, n, (cfg.batch,), generator=g)
        j = (i + torch.randint(1, n, (cfg.batch,), generator=g)) % n  # j != i
        pick = lambda: torch.randint(0, cfg.samples, (cfg.batch, cfg.points), generator=g)  # noqa: E731
        src = torch.gather(clouds[i], 1, pick()[..., None].expand(-1, -1, 3))
        tgt = torch.gather(clouds[j], 1, pick()[..., None].expand(-1, -1, 3))
        moved = model.deform(src, i, j, cfg.ode_steps)
        fit = chamfer_distance(moved, tgt).mean()
        loss = fit + cfg.code_reg * model.codes.square().sum(-1).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        losses.append(round(float(fit.detach()), 7))
        bar.update(1)
        if out is not None and (step % cfg.checkpoint_every == 0 or step == cfg.steps):
            out.mkdir(parents=True, exist_ok=True)
            _save(out, model, opt, step, key, losses)
    bar.close()
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    head = losses[: max(1, min(20, len(losses)))]
    tail = losses[-max(1, min(20, len(losses))):]
    info = {"steps": step, "resumed_at": resumed_at, "seconds": round(time.time() - t0, 1),
            "loss_start": float(np.mean(head)) if losses else None, "loss_end": float(np.mean(tail)) if losses else None,
            "config": asdict(cfg)}
    return model, info
