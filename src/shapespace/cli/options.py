"""Command-line options turned into library settings, derived from the settings' declarations.

Every setting of a space is an option of ``build``, generated from its field's declaration
(``store.schema.option``: type, bounds, help, and its name where it is not ``--SECTION-FIELD``),
so the command line, a ``--config`` file and the explorer accept the same values; the other
commands' counts, sizes and ports are declared in ``options.RunOptions``, ``train-generator``'s
settings in ``TrainConfig`` and ``eval``'s in ``EvalConfig``. Every option is
applied with ``dataclasses.replace`` on the preset the user chose (``--quick``, ``--paper``, or a
``--config`` file), so an option changes its own field and nothing else. Help strings show the
chosen preset's values (``shapespace build --paper --help``).
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import MISSING, replace
from pathlib import Path
from typing import Any

import torch

from shapespace.deform.flow import FlowConfig
from shapespace.devices import DEVICES, resolve_device
from shapespace.errors import InputError
from shapespace.evaluation import EvalConfig
from shapespace.evaluation.shapeflow import ShapeFlowConfig
from shapespace.generators.train import TrainConfig, config_from_json
from shapespace.landmarks.collection import IngestConfig, mesh_input
from shapespace.landmarks.projection import ProjectionConfig, has_encoder
from shapespace.options import declared
from shapespace.space.config import SpaceConfig
from shapespace.store.files import read_json, read_text_file
from shapespace.store.schema import Setting, declared_in, parse_text, scalar_type, settings

PRESETS = ("quick", "paper")

log = logging.getLogger(__name__)


def threads(args: argparse.Namespace) -> None:
    """Apply --threads (torch's intra-op threads) if given."""
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)


def device(name: str | None, source: str = "--device") -> str:
    """A torch device name that exists on this machine (``devices.resolve_device``: the one
    check, for flags and settings files alike; None: the CPU)."""
    return resolve_device(name, source)


def fit_bound(text: str) -> float:
    """argparse type: a projection fit bound, a fraction of the bounding-box diagonal in (0, 1]."""
    try:
        v = float(text) if text.isascii() else float("nan")
    except ValueError:
        v = float("nan")
    if not 0 < v <= 1:
        raise argparse.ArgumentTypeError(f"expected a fit above 0 and at most 1 (of the bbox diagonal), got {text!r}")
    return v


def out_path(text: str) -> str:
    """argparse type of ``--out``: a path, not an empty string (which would mean "here")."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got an empty one")
    return text


# -- options from declarations ------------------------------------------------------------------


def arg_type(s: Setting):
    """argparse type of a declared setting: the text parsed and checked against its declaration."""

    def parse(text: str) -> Any:
        try:
            return parse_text(s.type, s.decl, text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    parse.__name__ = s.path  # argparse names the type in some of its errors
    return parse


def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    return f"{value:g}" if isinstance(value, float) else str(value)


def add_declared(p, s: Setting, *flags: str, shown: Any = MISSING, label: str = "default", **kw) -> None:
    """Add the declared setting ``s`` as ``flags`` to ``p`` (a parser or group): its type,
    bounds, choices and help from the declaration, followed by ``(LABEL SHOWN)`` (default: the
    declared default). ``kw`` goes to argparse (e.g. ``default``, ``dest``, ``metavar``)."""
    value = s.default if shown is MISSING else shown
    text = (kw.pop("help", None) or s.decl.help).replace("%", "%%")
    if value is not None:
        text += f" ({label} {_shown(value)})"
    kind = scalar_type(s.type)
    if kind is bool:
        p.add_argument(*flags, action=argparse.BooleanOptionalAction, help=text, **kw)
    elif s.decl.choices:
        p.add_argument(*flags, choices=s.decl.choices, help=text, **kw)
    else:
        kw.setdefault("metavar", {int: "N", float: "X"}.get(kind))
        p.add_argument(*flags, type=arg_type(s), help=text, **kw)


def run_option(p, name: str, *flags: str, **kw) -> None:
    """Add the run option ``name`` (``options.RunOptions``) as ``flags`` (default
    ``--NAME``), with the declared default unless ``kw`` gives one."""
    s = declared(name)
    kw.setdefault("default", s.default)
    add_declared(p, s, *(flags or (f"--{name.replace('_', '-')}",)), shown=kw["default"], **kw)


def _setting(cls: type, path: str) -> Setting:
    return next(s for s in settings(cls) if s.path == path)


def setting_flag(s: Setting) -> str:
    """The option of a space setting: its declared name, else ``--SECTION-FIELD``."""
    return s.decl.flag or "--" + s.path.replace(".", "-").replace("_", "-")


def space_settings() -> list[Setting]:
    """The settings of a space the command line offers, in declaration order."""
    return [s for s in settings(SpaceConfig) if s.decl.cli]


def _dest(s: Setting) -> str:
    return setting_flag(s)[2:].replace("-", "_")


def _value(cfg: Any, path: str) -> Any:
    for name in path.split("."):
        cfg = getattr(cfg, name)
    return cfg


def preset_of(argv: list[str]) -> str:
    """The preset an argument list names (for the help's values): "paper", "quick" or "default"."""
    return next((p for p in PRESETS if f"--{p}" in argv), "default")


# -- a space's settings -------------------------------------------------------------------------


def _schedule(base: ProjectionConfig, iterations: int) -> int:
    """``double_every`` for a new iteration count, keeping ``base``'s coarse-to-fine schedule in
    proportion (the same number of point doublings)."""
    return max(1, round(iterations * base.double_every / max(base.iterations, 1)))


def projection_options(args: argparse.Namespace, base: ProjectionConfig) -> ProjectionConfig:
    """``base`` with --iterations / --restarts applied. A new iteration count keeps the
    preset's coarse-to-fine schedule in proportion (the same number of point doublings)."""
    kw: dict = {}
    if getattr(args, "iterations", None) is not None:
        kw.update(iterations=args.iterations, double_every=_schedule(base, args.iterations))
    if getattr(args, "restarts", None) is not None:
        kw["restarts"] = args.restarts
    try:
        return replace(base, **kw)
    except ValueError as e:
        raise InputError("/".join(f"--{k}" for k in kw if k != "double_every"), str(e)) from None


def space_config(args: argparse.Namespace) -> SpaceConfig:
    """The preset (``--paper`` / ``--quick`` / ``--config FILE`` / the default) with every
    option of ``build`` applied on top of it."""
    chosen = [p for p in PRESETS if getattr(args, p, False)]
    if args.config and chosen:
        raise InputError("--config", "give either a config file or --paper/--quick, not both")
    if len(chosen) > 1:
        raise InputError("--paper", "give one preset, --quick or --paper, not both")
    if args.config:
        cfg = SpaceConfig.from_dict(read_json(args.config, "config file"), args.config)
    else:
        cfg = SpaceConfig.preset(chosen[0] if chosen else "default")
    opts: dict[str, Any] = {}
    given: dict[str, list[str]] = {}
    for s in space_settings():
        value = getattr(args, _dest(s), None)
        if value is None:
            continue
        section, _, name = s.path.rpartition(".")
        given.setdefault(section, []).append(setting_flag(s))
        if section:
            opts.setdefault(section, {})[name] = value
        else:
            opts[name] = value
    proj = opts.get("projection", {})
    if "iterations" in proj and "double_every" not in proj:
        proj["double_every"] = _schedule(cfg.projection, proj["iterations"])
    for section, value in opts.items():  # a section at a time: an error names its options
        try:
            cfg = cfg.with_options(**{section: value})
        except ValueError as e:
            raise InputError("/".join(given.get(section, given.get("", []))), str(e)) from None
    return cfg


def space_args(p: argparse.ArgumentParser, preset: str = "default") -> None:
    """The options of ``build`` (and ``landmarks``) that choose a space's settings: the presets,
    a config file and every declared setting of ``SpaceConfig``, its help showing ``preset``'s
    value."""
    p.add_argument("--quick", action="store_true", help="short fits and a coarse FEM (the demo's settings)")
    p.add_argument("--paper", action="store_true", help="the paper's (slow) settings")
    p.add_argument("--config", help="JSON file of a full SpaceConfig (as in a manifest's config)")
    shown = SpaceConfig.preset(preset)
    label = "default" if preset == "default" else f"with --{preset}:"
    groups: dict[str, Any] = {}
    for s in space_settings():
        section = s.path.rpartition(".")[0]
        if section not in groups:
            groups[section] = p.add_argument_group(f"{section or 'space'} settings")
        add_declared(groups[section], s, setting_flag(s), dest=_dest(s), default=None, shown=_value(shown, s.path),
                     label=label)


def projection_args(p: argparse.ArgumentParser) -> None:
    """--iterations and --restarts of a projection outside a build (deform, select)."""
    for path in ("iterations", "restarts"):
        s = _setting(ProjectionConfig, path)
        add_declared(p, s, setting_flag(s), default=None)


# -- deformations, training and the evaluation --------------------------------------------------


def steps_arg(p: argparse.ArgumentParser) -> None:
    """``deform --steps``: the run option, its default left to the command (a walk file's steps
    where it has them), the declared default named in its help."""
    s = declared("steps")
    run_option(p, "steps", default=None, help=f"{s.decl.help} (default {s.default}, or the walk file's)")


def preserve_detail_arg(p: argparse.ArgumentParser) -> None:
    """``deform --preserve-detail`` (mesh to mesh): the flow's own setting, as ``build`` offers it."""
    s = declared_in(FlowConfig, "preserve_detail")
    add_declared(p, s, setting_flag(s), default=s.default, help="mesh to mesh: " + s.decl.help)


#: the settings of ``TrainConfig`` that ``train-generator`` offers as options (the others: a
#: ``--config`` file), each as ``--NAME``
TRAIN_OPTIONS = ("objective", "architecture", "steps", "batch_size", "n_shapes", "seed", "checkpoint_every")


def train_args(p: argparse.ArgumentParser) -> None:
    """The options of ``train-generator`` that choose its settings, from their declarations, and
    ``--config``; an option not given (None) keeps the config file's value, or the default."""
    for name in TRAIN_OPTIONS:
        add_declared(p, declared_in(TrainConfig, name), "--" + name.replace("_", "-"), default=None)
    p.add_argument("--config", help="JSON file of TrainConfig fields")


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The ``--config`` file's settings (or the defaults) with the options given applied."""
    if args.config:
        cfg = config_from_json(read_text_file(args.config, what="training config"), args.config)
    else:
        cfg = TrainConfig()
    return replace(cfg, **{k: getattr(args, k) for k in TRAIN_OPTIONS if getattr(args, k) is not None})


def eval_args(p: argparse.ArgumentParser) -> None:
    """The options of ``eval`` that choose its settings: ``--seed``, the ``--quick`` preset
    (``EvalConfig.quick``) and ``--shapeflow-steps`` (the declaration's bounds, and 0 for no
    ShapeFlow row)."""
    add_declared(p, declared_in(EvalConfig, "seed"), "--seed", default=EvalConfig().seed)
    p.add_argument("--quick", action="store_true", help="fewer paths, pairs and walks (and ShapeFlow steps)")
    s = declared_in(ShapeFlowConfig, "steps")
    add_declared(p, replace(s, decl=replace(s.decl, lo=0)), "--shapeflow-steps", default=None, shown=None,
                 help=f"training steps of the ShapeFlow baseline, cached beside the space (default {s.default}, "
                      f"--quick {EvalConfig.quick().shapeflow.steps}; 0: no ShapeFlow row)")


# -- collections, meshes and devices ------------------------------------------------------------


def collection_args(p: argparse.ArgumentParser) -> None:
    """How ``select`` reads and projects a collection."""
    a = ProjectionConfig.amortised()
    p.add_argument("--projection", choices=["amortised", "full"], default="amortised",
                   help="collection projection: the generator's encoder + a few refinement steps (fast; needs a "
                        "generator with an encoder, else the full projection is used), or the full projection")
    run_option(p, "refine_steps", default=a.iterations)
    projection_args(p)  # the full path's
    for name in ("max_faces", "max_file_mb"):
        s = _setting(IngestConfig, name)
        add_declared(p, s, "--" + name.replace("_", "-"), default=s.default)
    run_option(p, "chunk")
    ray_arg(p)


def ray_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run the work that splits by mesh, edge or facet as Ray tasks (select: the collection's "
                        "projection; build: projection, geodesics, switch points, Phi's facets, the cache's decode "
                        "of the FEM nodes): 'local' (a Ray instance on this machine), 'auto' (the cluster this machine "
                        "joined) or a head address (host:6379); needs pip install 'shapespace[ray]'")


def collection_projection(args: argparse.Namespace, generator) -> ProjectionConfig:
    """--projection / --refine-steps (or --iterations / --restarts for the full path)."""
    if args.projection == "amortised" and has_encoder(generator):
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


def mesh_input_args(p: argparse.ArgumentParser) -> None:
    """--up, --forward (how input meshes are oriented) and --device, shared by the subcommands.
    An input written ``PATH:AXIS`` has its own forward axis (``mesh_inputs``)."""
    for name in ("up", "forward"):
        s = _setting(IngestConfig, name)
        extra = {"help": s.decl.help + "; an input written PATH:AXIS (e.g. chairs/:+x) faces AXIS instead"} \
            if name == "forward" else {}
        add_declared(p, s, f"--{name}", default=s.default, **extra)
    device_arg(p)


def mesh_inputs(args: argparse.Namespace, texts: list[str]) -> list[tuple[Path, str]]:
    """The mesh inputs ``texts`` of a command, ``PATH`` or ``PATH:AXIS``, as (path, forward axis):
    AXIS where given, else ``--forward`` (``collection.mesh_input``: a string that exists as a
    path is that path, ':' and all). InputError naming an input whose axis is not one; folders
    are walked later (``collection.find_mesh_inputs``)."""
    return [mesh_input(t, args.forward) for t in texts]


def device_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default=None, help=f"{DEVICES} (default: cpu, or a config file's device)")
    run_option(p, "threads", help=f"CPU threads for torch (default {torch.get_num_threads()} here; results are "
                                  "reproducible bit for bit for the same thread count)")


def check_out(out: str | Path, inputs: list[str], what: str = "the space", inside: bool = False) -> None:
    """``--out`` is not one of the input folders, nor a folder that holds one (the output's
    files would be written among the meshes), nor with ``inside`` a folder within one (the
    mesh files ``select`` copies there would join the collection); InputError naming it."""
    o = Path(out).resolve()
    for i in inputs:
        q = Path(i).resolve()
        if q == o or o in q.parents:
            raise InputError("--out", f"{out} holds the input meshes ({i}): give {what} a folder of its own")
        if inside and q in o.parents:
            raise InputError("--out", f"{out} is inside the input folder {i}: its meshes would join the "
                                      f"collection; give {what} a folder outside it")


__all__ = ["TRAIN_OPTIONS", "add_declared", "arg_type", "check_out", "collection_args", "collection_projection",
           "device", "device_arg", "eval_args", "fit_bound", "ingest_options", "mesh_input_args", "mesh_inputs", "out_path",
           "preserve_detail_arg", "preset_of", "projection_args", "projection_options", "run_option", "setting_flag",
           "space_args", "space_config", "space_settings", "steps_arg", "threads", "train_args", "train_config"]
