"""Training a generator on a folder of meshes or on a procedural family.

Two objectives share the data pipeline, the checkpointing and the resume logic:

- ``"gan"``: SP-GAN's least-squares adversarial objective with its PointNet discriminator,
  latents z ~ N(0, 0.2^2) broadcast to all points (the authors' setting). What is known to
  stabilise point-cloud GANs is available beside it: hinge or non-saturating loss
  (``gan_loss``), an R1 penalty on the real shapes (``r1_gamma``), a spectrally normalised
  discriminator without batch statistics (``discriminator="sn"``), an exponential moving
  average of G (``ema_decay``: the average is what is saved), and a warm start from another
  generator's weights (``init_from``, e.g. the shipped VAE's decoder).
- ``"vae"``: the same sphere-template generator used as the decoder of a variational
  auto-encoder (PointNet encoder, Chamfer reconstruction + KL to N(0, I)).

Training state (weights, optimisers, step, loss log) is checkpointed atomically every
``checkpoint_every`` steps beside the output file (``OUT.train.pt``); every step's randomness
is seeded from (seed, step), so a resumed run continues exactly as an uninterrupted one.

Under ``torchrun`` the same loop runs data-parallel (``distributed``): each process trains on
its share of every global batch, the gradients are summed into the full-batch gradient, and
process 0 alone writes the data cache, the checkpoints and the generator. The result is the
single-process result up to floating-point rounding, for any number of processes, and a
training state resumes under any number of processes.
"""

from __future__ import annotations

import copy
import io
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.devices import device_problem
from shapespace.errors import InputError
from shapespace.generators import distributed, load_generator
from shapespace.generators.adversarial import gan_losses, generator_loss, make_discriminator, warm_start
from shapespace.generators.base import template_subset
from shapespace.generators.checkpoint import save_generator
from shapespace.generators.data import build_point_pool, fit_latent_prior
from shapespace.generators.encoder import PointEncoder
from shapespace.generators.spgan import SPGANConfig, SPGANGenerator
from shapespace.generators.style import StyleSphereConfig, StyleSphereGenerator
from shapespace.geometry import chamfer_distance
from shapespace.store.atomic import write_bytes, write_npz
from shapespace.store.files import loads_json
from shapespace.store.schema import MAX_POINTS, MAX_SEED, check_fields, dataclass_from_dict, option

log = logging.getLogger(__name__)

TRAIN_STATE_FORMAT = "shapespace-train-state"
OBJECTIVES = ("vae", "gan")
ARCHITECTURES = ("stylesphere", "spgan")
GAN_LOSSES = ("ls", "hinge", "ns")
DISCRIMINATORS = ("spgan", "sn", "plain")


@dataclass
class TrainConfig:
    """Training settings. Defaults are those the shipped weights were trained with."""

    # every setting is declared once (``store.schema.option``) and checked where it is written
    # (``__post_init__``), by the command line and by config files; the Trainer checks only what
    # a declaration cannot say (two settings together, an excluded upper bound, the run's
    # processes). A step is a batch's decode and loss.
    objective: str = option("vae", choices=OBJECTIVES, help="training objective")
    architecture: str = option("stylesphere", choices=ARCHITECTURES, help="generator architecture")
    generator: dict = option(factory=dict, cli=False,
                             help="overrides of the architecture's config (StyleSphereConfig or SPGANConfig fields)")
    steps: int = option(3000, lo=1, hi=10_000_000, help="training steps")
    batch_size: int = option(12, lo=1, hi=4096, help="shapes per batch")
    # learning rates: Adam's steps past 1 diverge at once
    lr: float = option(1e-3, lo=0, hi=1, above=True, help="VAE learning rate (generator + encoder); cosine-decayed "
                                                          "to lr_min")
    lr_min: float = option(5e-5, lo=0, hi=1, help="the VAE's final learning rate")
    lr_g: float = option(1e-4, lo=0, hi=1, above=True, help="GAN generator learning rate (SP-GAN: Adam(0.5, 0.99))")
    lr_d: float = option(1e-4, lo=0, hi=1, above=True, help="GAN discriminator learning rate")
    # on the per-dimension mean KL: ~10% of a good Chamfer, so fits stay sharp
    kl_weight: float = option(1e-4, lo=0, hi=1e6, help="weight of the VAE's KL term")
    n_shapes: int = option(1024, lo=1, hi=100_000, help="procedural families: training shapes to generate")
    data_seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the generated training shapes")
    points: int = option(2048, lo=1, hi=MAX_POINTS, help="points per training target (resampled from the pool "
                                                         "each step)")
    template_points: int = option(1024, lo=0, hi=MAX_POINTS, help="random template subset decoded per step (0: all)")
    pool_points: int = option(8192, lo=1, hi=1 << 20, help="surface samples kept per shape")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the training")
    checkpoint_every: int = option(100, lo=1, hi=10_000_000, help="steps between checkpoints")
    device: str = option("cpu", cli=False, help="torch device (cpu, cuda, cuda:N or auto)")
    # GAN only
    gan_loss: str = option("ls", choices=GAN_LOSSES,
                           help="GAN loss: ls (SP-GAN's least squares), hinge, ns (non-saturating logistic)")
    discriminator: str = option("spgan", choices=DISCRIMINATORS,
                                help="GAN discriminator: spgan (PointNet with BatchNorm), sn (spectral norm, no "
                                     "BatchNorm), plain (neither)")
    r1_gamma: float = option(0.0, lo=0, hi=1e6, help='R1 penalty gamma/2 E|grad_x D(x)|^2 on real shapes (not with '
                                                    '"spgan")')
    ema_decay: float = option(0.0, lo=0, hi=1, help="EMA of G's weights, saved instead of G (0: off; below 1)")
    init_from: str = option("", help="a generator whose weights start G (same architecture; empty: none)")
    # Chamfer anchor beside the adversarial loss: recon_weight * CD(G(E(x)), x) on the real batch,
    # E the init_from VAE's encoder (frozen): keeps thin parts together and the latent meaningful
    recon_weight: float = option(0.0, lo=0, hi=1e6, help="weight of the Chamfer anchor on the real batch")

    def __post_init__(self):
        check_fields(self)
        if not isinstance(self.generator, dict) or not all(isinstance(k, str) for k in self.generator):
            raise ValueError(f"Train generator must be an object of the architecture's settings, not "
                             f"{self.generator!r}")
        problem = device_problem(self.device)  # spelling; whether this machine has it: resolve_device
        if problem:
            raise ValueError(f"Train device {problem}")


def make_generator(cfg: TrainConfig):
    if cfg.init_from:
        return warm_start(cfg)
    if cfg.architecture == "stylesphere":
        gcfg = StyleSphereConfig(**cfg.generator)
        if cfg.objective == "gan" and "latent_std" not in cfg.generator:
            gcfg.latent_std = 0.2
        return StyleSphereGenerator(gcfg)
    gcfg = SPGANConfig(**cfg.generator)
    if cfg.objective == "vae" and "latent_std" not in cfg.generator:
        gcfg.latent_std = 1.0
    return SPGANGenerator(gcfg)


# -- the loop --------------------------------------------------------------------------------


class Trainer:
    """Holds models, optimisers and data; ``run()`` trains to ``cfg.steps`` with checkpoints."""

    def __init__(self, cfg: TrainConfig, pool: np.ndarray, names: list[str], out: Path, meta: dict):
        # each setting's choices and bounds are checked by its declaration (``TrainConfig``); left:
        # two settings together, an excluded upper bound, the run's processes
        if cfg.r1_gamma > 0 and cfg.discriminator == "spgan":
            raise InputError("r1_gamma", "the R1 penalty needs a discriminator without batch statistics "
                                         '(discriminator "sn" or "plain")')
        if cfg.ema_decay >= 1.0:
            raise InputError("ema_decay", "must be in [0, 1)")
        self.cfg, self.out, self.meta, self.names = cfg, Path(out), meta, names
        self.device = torch.device(cfg.device)
        # this process's rows of every global batch (all of them without torchrun)
        world = distributed.world_size()
        if cfg.batch_size < world:
            raise InputError("--batch-size", f"must be at least the number of processes ({world})")
        self.rows = distributed.shard(cfg.batch_size)
        self.is_main = distributed.is_main()
        torch.manual_seed(cfg.seed)  # initial weights: the same on every process
        self.G = make_generator(cfg).to(self.device)
        self.pool = torch.from_numpy(pool).to(self.device)
        if cfg.objective == "vae":
            self.E = PointEncoder(self.G.latent_dim).to(self.device)
            self.opt = torch.optim.Adam(list(self.G.parameters()) + list(self.E.parameters()), lr=cfg.lr)
            self.D = self.opt_d = None
        else:
            self.D = make_discriminator(cfg).to(self.device)
            self.opt = torch.optim.Adam(self.G.parameters(), lr=cfg.lr_g, betas=(0.5, 0.99))
            self.opt_d = torch.optim.Adam(self.D.parameters(), lr=cfg.lr_d, betas=(0.5, 0.99))
            self.E = None
            if cfg.recon_weight > 0:
                self.E = self._frozen_encoder()
        self.G_ema = None
        if cfg.ema_decay > 0:
            self.G_ema = copy.deepcopy(self.G).eval()
            for p in self.G_ema.parameters():
                p.requires_grad_(False)
        if world > 1:  # batch statistics of the global batch, not of this process's share
            for m in (self.G, self.D):
                if m is not None:
                    distributed.sync_batchnorm(m)
        self.step = 0
        self.history: list[list[float]] = []  # [step, loss, chamfer-or-d_loss, kl-or-g_loss(, recon)]

    def _frozen_encoder(self) -> PointEncoder:
        """The init_from generator's encoder, fixed: the Chamfer anchor's latents."""
        cfg = self.cfg
        enc = getattr(load_generator(cfg.init_from), "encoder", None) if cfg.init_from else None
        if enc is None:
            raise InputError("recon_weight", "needs init_from a generator that carries an encoder (a VAE)")
        enc = enc.to(self.device).eval()
        for p in enc.parameters():
            p.requires_grad_(False)
        return enc

    @property
    def state_path(self) -> Path:
        return self.out.with_name(self.out.name + ".train.pt")

    # -- checkpoints
    def save_state(self) -> None:
        state = {
            "format": TRAIN_STATE_FORMAT,
            "version": 1,
            "config": json.dumps(asdict(self.cfg)),
            "step": self.step,
            "G": self.G.state_dict(),
            "opt": self.opt.state_dict(),
            "history": torch.tensor(self.history, dtype=torch.float64),
        }
        if self.cfg.objective == "vae":
            state["E"] = self.E.state_dict()
        if self.D is not None:
            state["D"] = self.D.state_dict()
            state["opt_d"] = self.opt_d.state_dict()
        if self.G_ema is not None:
            state["G_ema"] = self.G_ema.state_dict()
        buf = io.BytesIO()
        torch.save(state, buf)
        write_bytes(self.state_path, buf.getvalue())

    def load_state(self, data: bytes | None = None) -> bool:
        """Resume from ``state_path`` if present (or from ``data``, its bytes as read by process
        0); InputError if it belongs to another config."""
        p = self.state_path
        if data is None and not p.is_file():
            return False
        try:
            st = torch.load(p if data is None else io.BytesIO(data), map_location=self.device, weights_only=True)
        except Exception as e:
            raise InputError(p, f"unreadable training state ({type(e).__name__}); delete it to restart") from None
        if not isinstance(st, dict) or st.get("format") != TRAIN_STATE_FORMAT:
            raise InputError(p, "not a shapespace training state")
        saved = json.loads(st["config"])
        mine = asdict(self.cfg)
        defaults = asdict(TrainConfig())  # a field an older state lacks had its default then
        diff = [k for k in mine if k not in ("steps", "checkpoint_every", "device")
                and saved.get(k, defaults[k]) != mine[k]]
        if diff:
            raise InputError(p, f"training state was made with different settings ({', '.join(diff)}); "
                                "delete it or use the same settings")
        self.G.load_state_dict(st["G"])
        self.opt.load_state_dict(st["opt"])
        if self.cfg.objective == "vae":
            self.E.load_state_dict(st["E"])
        if self.D is not None:
            self.D.load_state_dict(st["D"])
            self.opt_d.load_state_dict(st["opt_d"])
        if self.G_ema is not None:
            self.G_ema.load_state_dict(st["G_ema"])
        self.step = int(st["step"])
        self.history = st["history"].tolist()
        return True

    # -- one step
    def _batch(self, gen: torch.Generator) -> torch.Tensor:
        cfg = self.cfg
        S, P, _ = self.pool.shape
        # the whole batch is drawn on every process, so the generator's stream (and the rest of
        # the step's randomness) is the single process's; each keeps its rows
        idx = torch.randint(0, S, (cfg.batch_size,), generator=gen)[self.rows].to(self.device)
        pts = torch.randint(0, P, (cfg.batch_size, cfg.points), generator=gen)[self.rows].to(self.device)
        return self.pool[idx[:, None], pts]  # (B_r, points, 3): B_r = B without torchrun

    def _lr_scale(self) -> float:
        cfg = self.cfg
        if cfg.objective != "vae":
            return 1.0
        t = min(self.step / max(cfg.steps, 1), 1.0)
        lo = cfg.lr_min / cfg.lr
        return lo + (1 - lo) * 0.5 * (1 + math.cos(math.pi * t))

    def train_step(self) -> list[float]:
        cfg = self.cfg
        B = cfg.batch_size  # the global batch; this process computes rows self.rows of it
        gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + self.step)
        real = self._batch(gen)
        self.G.train()
        if cfg.objective == "vae":
            for g in self.opt.param_groups:
                g["lr"] = cfg.lr * self._lr_scale()
            mu, logvar = self.E(real)  # (B_r, C) each
            eps = torch.randn((B, mu.shape[1]), generator=gen)[self.rows].to(self.device)
            z = mu + eps * torch.exp(0.5 * logvar)
            fake = self.G(z, template_subset(self.G, self.cfg.template_points, gen))
            # batch_mean: this process's part of the full-batch mean (the mean itself without torchrun)
            cd = distributed.batch_mean(chamfer_distance(fake, real), B)
            kl = 0.5 * distributed.batch_mean(mu.pow(2) + logvar.exp() - 1.0 - logvar, B)
            loss = cd + cfg.kl_weight * kl
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            distributed.sum_gradients(self.opt)  # -> the full-batch gradient on every process
            self.opt.step()
            return distributed.sum_values([loss, cd, kl])
        z = self._prior(B, gen)[self.rows].to(self.device)
        sub = template_subset(self.G, self.cfg.template_points, gen)
        fake = self.G(z, sub)
        recon = torch.zeros((), device=self.device)
        if cfg.recon_weight > 0:  # before the real batch is cut to the subset's size
            with torch.no_grad():
                mu = self.E(real)[0]
            recon = distributed.batch_mean(chamfer_distance(self.G(mu, sub), real), B)
        if sub is not None:  # the same point count on both sides, so density gives nothing away
            real = real[:, :sub.shape[0]]
        self.D.train()
        r1 = cfg.r1_gamma > 0
        if r1:
            real = real.detach().requires_grad_(True)
        d_real = self.D(real)
        l_real, l_fake = gan_losses(cfg.gan_loss, d_real, self.D(fake.detach()))
        d_loss = distributed.batch_mean(l_real + l_fake, B)
        penalty = torch.zeros((), device=self.device)
        if r1:  # gamma/2 |grad_x D(x)|^2 on the real shapes (Mescheder et al. 2018)
            (grad,) = torch.autograd.grad(d_real.sum(), real, create_graph=True)
            penalty = distributed.batch_mean(0.5 * cfg.r1_gamma * grad.pow(2).sum(dim=(1, 2)), B)
        self.opt_d.zero_grad(set_to_none=True)
        (d_loss + penalty).backward()
        distributed.sum_gradients(self.opt_d)
        self.opt_d.step()
        for p in self.D.parameters():
            p.requires_grad_(False)
        g_loss = distributed.batch_mean(generator_loss(cfg.gan_loss, self.D(fake)), B)
        self.opt.zero_grad(set_to_none=True)
        (g_loss + cfg.recon_weight * recon).backward()
        distributed.sum_gradients(self.opt)
        self.opt.step()
        for p in self.D.parameters():
            p.requires_grad_(True)
        self._update_ema()
        if cfg.recon_weight > 0:  # a fifth column: the anchor's Chamfer distance
            return distributed.sum_values([d_loss + g_loss + cfg.recon_weight * recon, d_loss, g_loss, recon])
        return distributed.sum_values([d_loss + g_loss, d_loss, g_loss])

    def _prior(self, B: int, gen: torch.Generator) -> torch.Tensor:
        """(B, C) latents from G's prior, drawn from the step's generator (a set prior: the
        warm-started VAE's fitted Gaussian; else N(0, latent_std^2))."""
        z = torch.randn((B, self.G.latent_dim), generator=gen)
        if "latent_loc" in self.G._buffers:
            return self.G.latent_loc.cpu() + z @ self.G.latent_scale_tril.cpu().T
        return z * self.G.latent_std

    @torch.no_grad()
    def _update_ema(self) -> None:
        if self.G_ema is None:
            return
        for pe, p in zip(self.G_ema.parameters(), self.G.parameters()):
            pe.lerp_(p, 1.0 - self.cfg.ema_decay)
        for be, b in zip(self.G_ema.buffers(), self.G.buffers()):
            be.copy_(b)

    def run(self, progress: bool = True, until: int | None = None) -> None:
        """Train to ``cfg.steps`` (or stop early after step ``until``, as a kill would)."""
        cfg = self.cfg
        bar = tqdm(total=cfg.steps, initial=self.step, desc=f"train {cfg.objective}",
                   disable=not (progress and self.is_main))
        t0 = time.time()
        stop = cfg.steps if until is None else min(until, cfg.steps)
        while self.step < stop:
            vals = self.train_step()
            self.step += 1
            self.history.append([float(self.step)] + vals)
            bar.update(1)
            if self.step % 10 == 0:
                bar.set_postfix(loss=f"{vals[0]:.4g}", b=f"{vals[1]:.4g}", c=f"{vals[2]:.4g}")
            if (self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps) and self.is_main:
                self.save_state()  # process 0 only: every process holds the same state
        bar.close()
        if self.is_main:
            log.info("trained to step %d in %.0f s", self.step, time.time() - t0)
        if self.step >= cfg.steps and self.is_main:
            self.save_final()

    def save_final(self) -> None:
        self.G.eval()
        G = self.G_ema if self.G_ema is not None else self.G
        if self.cfg.objective == "vae":  # sample like the training shapes, not from the unevenly filled N(0, I)
            fit_latent_prior(self.G, self.E, self.pool)
        meta = dict(self.meta)
        meta.update({
            "objective": self.cfg.objective,
            "train_config": asdict(self.cfg),
            "steps_done": self.step,
            "final_losses": self.history[-1][1:] if self.history else None,
            "n_training_shapes": len(self.names),
        })
        encoder = self.E  # the VAE's own, or the anchor's (the starting generator's)
        if self.cfg.objective == "gan" and self.cfg.init_from:
            # a fine-tune keeps the starting generator's encoder: no longer exact for the new
            # weights, still a good first guess for projection (which refines it)
            if encoder is None:
                encoder = getattr(load_generator(self.cfg.init_from), "encoder", None)
            meta["encoder"] = None if encoder is None else f"from {self.cfg.init_from}, not retrained"
        save_generator(G, self.out, meta, encoder=encoder)


def train_generator(source: str | Path, out: str | Path, cfg: TrainConfig | None = None,
                    resume: bool = False, up: str = "y", forward: str = "-z", progress: bool = True,
                    command: str | None = None) -> Trainer:
    """Train on ``source`` (category name or mesh folder) and write the generator to ``out``.

    With ``resume`` an existing ``OUT.train.pt`` continues where it stopped; without it an
    existing training state is an error (never silently overwritten).

    Started by ``torchrun`` (``WORLD_SIZE`` > 1), it joins the process group (gloo, or nccl on
    CUDA) and trains data-parallel; process 0 reads and writes the files, the others receive
    the data and the state from it.
    """
    cfg = cfg or TrainConfig()
    out = Path(out)
    data_path = out.with_name(out.name + ".data.npz")
    state_path = out.with_name(out.name + ".train.pt")

    def read_inputs() -> tuple[np.ndarray, list[str], bytes | None]:  # on process 0 only
        if state_path.exists() and not resume:
            raise InputError(state_path, "a training state exists; pass --resume to continue it or delete it")
        if resume and data_path.is_file():
            with np.load(data_path, allow_pickle=False) as d:
                pool, names = d["pool"], [str(n) for n in d["names"]]
        else:
            pool, names = build_point_pool(source, cfg.n_shapes, cfg.pool_points, cfg.data_seed, up=up,
                                            forward=forward)
            write_npz(data_path, pool=pool, names=np.array(names))
        return pool, names, (state_path.read_bytes() if resume and state_path.is_file() else None)

    device, created = distributed.init(cfg.device)
    finished = False
    try:
        if device != cfg.device:
            cfg = replace(cfg, device=device)  # cuda:LOCAL_RANK under torchrun
        pool, names, state = distributed.from_main(read_inputs)
        meta = {"source": str(source), "command": command}
        trainer = Trainer(cfg, pool, names, out, meta)
        if state is not None:
            trainer.load_state(state)  # every process from the same bytes
        trainer.run(progress=progress)
        finished = True
    finally:
        distributed.cleanup(created, finished)
    return trainer


def config_from_json(text: str, source: str = "--config") -> TrainConfig:
    """A TrainConfig from JSON text; every field checked (InputError naming ``source`` and the field)."""
    try:
        d = loads_json(text)
    except ValueError as e:
        raise InputError(source, f"not JSON ({e})") from None
    return dataclass_from_dict(TrainConfig, d, source)
