"""Command-line options turned into library settings.

Every option is applied with ``dataclasses.replace`` on the preset the user chose (``--quick``,
``--paper``, or a ``--config`` file), so an option changes its own field and nothing else.
Help strings read their defaults from the dataclasses.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace

import torch

from shapespace.errors import InputError
from shapespace.landmarks.collection import IngestConfig
from shapespace.landmarks.projection import ProjectionConfig, has_encoder
from shapespace.space.config import SpaceConfig
from shapespace.space.fem import FEMConfig
from shapespace.store.files import read_json

DEVICES = "cpu, cuda, cuda:N or auto"

log = logging.getLogger(__name__)


def threads(args: argparse.Namespace) -> None:
    """Apply --threads (torch's intra-op threads) if given."""
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)


def device(name: str) -> str:
    """A torch device name that exists on this machine ('auto': CUDA if present, else CPU)."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return name
    if name == "cuda" or (name.startswith("cuda:") and name[5:].isascii() and name[5:].isdigit()):
        if not torch.cuda.is_available():
            raise InputError("--device", "CUDA is not available on this machine (use cpu or auto)")
        if ":" in name and int(name[5:]) >= torch.cuda.device_count():
            raise InputError("--device", f"no CUDA device {name[5:]} (this machine has {torch.cuda.device_count()})")
        return name
    raise InputError("--device", f"unknown device {name!r} (expected {DEVICES})")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 written in ASCII digits."""
    t = text.strip()
    if not (t.isascii() and t.isdigit()) or int(t) < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return int(t)


def count(text: str) -> int:
    """argparse type: an integer >= 0 written in ASCII digits, at most 10^6."""
    t = text.strip()
    if not (t.isascii() and t.isdigit()) or int(t) > 1_000_000:
        raise argparse.ArgumentTypeError(f"expected a whole number from 0 to 1000000, got {text!r}")
    return int(t)


def int_in(lo: int, hi: int):
    """argparse type: an integer from ``lo`` to ``hi`` written in ASCII digits."""

    def parse(text: str) -> int:
        t = text.strip()
        if not (t.isascii() and t.isdigit()) or not lo <= int(t) <= hi:
            raise argparse.ArgumentTypeError(f"expected a whole number from {lo} to {hi}, got {text!r}")
        return int(t)

    parse.__name__ = f"int from {lo} to {hi}"  # argparse names the type in its errors
    return parse


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def fit_bound(text: str) -> float:
    """argparse type: a projection fit bound, a fraction of the bounding-box diagonal in (0, 1]."""
    v = finite_float(text)
    if not 0 < v <= 1:
        raise argparse.ArgumentTypeError(f"expected a fit above 0 and at most 1 (of the bbox diagonal), got {text!r}")
    return v


def projection_options(args: argparse.Namespace, base: ProjectionConfig) -> ProjectionConfig:
    """``base`` with --iterations / --restarts applied. A new iteration count keeps the
    preset's coarse-to-fine schedule in proportion (the same number of point doublings)."""
    kw: dict = {}
    if getattr(args, "iterations", None) is not None:
        n = args.iterations
        kw["iterations"] = n
        kw["double_every"] = max(1, round(n * base.double_every / max(base.iterations, 1)))
    if getattr(args, "restarts", None) is not None:
        kw["restarts"] = args.restarts
    return replace(base, **kw)


def space_config(args: argparse.Namespace) -> SpaceConfig:
    """The preset (``--paper`` / ``--quick`` / ``--config FILE`` / the default) with every
    option of ``build`` applied on top of it."""
    if args.config:
        if args.paper or args.quick:
            raise InputError("--config", "give either a config file or --paper/--quick, not both")
        cfg = SpaceConfig.from_dict(read_json(args.config), args.config)
    else:
        cfg = SpaceConfig.paper() if args.paper else SpaceConfig.quick() if args.quick else SpaceConfig()
    opts: dict = {"projection": projection_options(args, cfg.projection)}
    if args.phi:
        opts["phi"] = {"method": args.phi}
    if args.elements is not None:
        if args.elements < 10:
            raise InputError("--elements", "must be at least 10")
        opts["fem"] = {"elements": args.elements}
    if args.no_remap:
        opts["remap"] = False
    if args.smoothing is not None:
        if args.smoothing < 0:
            raise InputError("--smoothing", "must be >= 0")
        opts["flow"] = {"smoothing": args.smoothing}
    if getattr(args, "preserve_detail", False):
        opts["flow"] = {**opts.get("flow", {}), "preserve_detail": True}
    return cfg.with_options(**opts)


def projection_args(p: argparse.ArgumentParser) -> None:
    d = ProjectionConfig()
    p.add_argument("--iterations", type=positive_int,
                   help=f"projection iterations (default {d.iterations}; the preset's schedule is kept)")
    p.add_argument("--restarts", type=positive_int, help=f"projection restarts (default {d.restarts})")


def collection_args(p: argparse.ArgumentParser) -> None:
    """How ``select`` reads and projects a collection."""
    i, a = IngestConfig(), ProjectionConfig.amortised()
    p.add_argument("--projection", choices=["amortised", "full"], default="amortised",
                   help="collection projection: the generator's encoder + a few refinement steps (fast; needs a "
                        "generator with an encoder, else the full projection is used), or the full projection")
    p.add_argument("--refine-steps", type=int, default=a.iterations,
                   help=f"refinement steps after the encoder (default {a.iterations}; 0: the encoder alone)")
    projection_args(p)  # the full path's
    p.add_argument("--max-faces", type=positive_int, default=i.max_faces,
                   help=f"skip meshes with more faces (default {i.max_faces})")
    p.add_argument("--max-file-mb", type=finite_float, default=i.max_file_mb,
                   help=f"skip files larger than this, unread (default {i.max_file_mb:g} MB)")
    p.add_argument("--chunk", type=positive_int, default=32, help="meshes per resumable chunk (default 32)")
    ray_arg(p)


def ray_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run the chunked work (projection, geodesics) as Ray tasks: 'local' (a Ray instance on "
                        "this machine), 'auto' (the cluster this machine joined) or a head address (host:6379); "
                        "needs pip install 'shapespace[ray]'")


def collection_projection(args: argparse.Namespace, generator) -> ProjectionConfig:
    """--projection / --refine-steps (or --iterations / --restarts for the full path)."""
    if args.projection == "amortised" and has_encoder(generator):
        if args.refine_steps < 0:
            raise InputError("--refine-steps", "must be >= 0")
        for opt in ("iterations", "restarts"):
            if getattr(args, opt, None) is not None:
                raise InputError(f"--{opt}", "is a setting of the full projection (add --projection full); the "
                                            "amortised one takes --refine-steps")
        return ProjectionConfig.amortised(args.refine_steps)
    if args.projection == "amortised":
        log.warning("generator %s has no encoder: the collection gets the full projection", args.generator)
    return projection_options(args, ProjectionConfig())


def ingest_options(args: argparse.Namespace) -> IngestConfig:
    return IngestConfig(max_file_mb=args.max_file_mb, max_faces=args.max_faces, up=args.up, forward=args.forward)


def space_args(p: argparse.ArgumentParser) -> None:
    """The options of ``build`` (and ``landmarks``) that choose a space's settings."""
    c = SpaceConfig()
    p.add_argument("--quick", action="store_true", help="short fits and a coarse FEM (the demo's settings)")
    p.add_argument("--paper", action="store_true", help="the paper's (slow) settings")
    p.add_argument("--config", help="JSON file of a full SpaceConfig (as in a manifest's config)")
    p.add_argument("--phi", choices=["nodal", "mlp"], help=f"how Phi is optimized (default {c.phi.method})")
    p.add_argument("--elements", type=int, help=f"FEM elements over the space (default {FEMConfig().elements})")
    p.add_argument("--no-remap", action="store_true", help="keep the geodesics' own parametrization")
    p.add_argument("--smoothing", type=finite_float,
                   help=f"RBF smoothing lambda of the flow (default {c.flow.smoothing:g})")
    p.add_argument("--preserve-detail", action="store_true",
                   help="keep the mesh's local shape (thin parts, detail) while it follows the flow: an "
                        "as-rigid-as-possible solve with the flow's positions as soft targets (slower)")
    projection_args(p)


def mesh_input_args(p: argparse.ArgumentParser) -> None:
    """--up, --forward (how input meshes are oriented) and --device, shared by the subcommands."""
    p.add_argument("--up", choices=["y", "z"], default="y", help="up axis of the input meshes")
    p.add_argument("--forward", choices=["-z", "+z", "+x", "-x"], default="-z",
                   help="the way the input meshes face once y is up (turned to -z)")
    device_arg(p)


def device_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="cpu", help=DEVICES)
    p.add_argument("--threads", type=positive_int,
                   help=f"CPU threads for torch (default {torch.get_num_threads()} here; results are "
                        "reproducible bit for bit for the same thread count)")


__all__ = ["device", "device_arg", "finite_float", "fit_bound", "mesh_input_args", "positive_int", "projection_args",
           "projection_options", "space_args", "space_config"]
