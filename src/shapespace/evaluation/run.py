"""``evaluate``: run the experiments on a space and write the report (``shapespace eval``).

Writes out/index.md (``report.report_markdown``), out/metrics.json (the numbers, the settings
and the seconds per experiment) and the pictures energy_maps.png, shape_to_shape.png,
walks.png, teaser.png and point_clouds.png. Each experiment draws from its own seeded random
generator (``EvalConfig.seed`` + its number), so they do not depend on each other's draws.

Table 3 needs the same landmarks built with and without remapping: the other one is built (or
resumed) next to the space (``siblings.remap_sibling``: only its switch points, Phi and cache
are computed). Table 1's ShapeFlow baseline is trained on the landmarks once and cached
beside the space (``<name>.shapeflow/``, ``evaluation.shapeflow``; resumable).
``control="warp"`` also builds the space of the same landmarks under a warped generator G o f
(``siblings.warp_sibling``) and reports its local smoothness and energies beside this space's
(``Evaluation.control.warp``).

``evaluate`` returns an ``evaluation.result.Evaluation`` (a record per experiment), and
metrics.json is its ``to_dict()``; ``Evaluation.read(path)`` reads one back, checked.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable, TypeVar

import numpy as np

from shapespace.errors import InputError
from shapespace.evaluation.classifier import PointNetClassifier, load_classifier
from shapespace.evaluation.config import EvalConfig
from shapespace.evaluation.experiments import (
    energy_totals,
    lambda_sweep,
    local_smoothness,
    nodal_maps,
    random_polylines,
    random_walks,
    remapping,
)
from shapespace.evaluation.figures import (
    energy_maps,
    point_cloud_grid,
    shape_to_shape_filmstrips,
    teaser,
    walk_filmstrips,
)
from shapespace.evaluation.report import report_markdown
from shapespace.evaluation.result import (
    Control,
    EnergyTotals,
    Evaluation,
    LambdaSweep,
    LocalSmoothness,
    Remapping,
    ShapeFlowTraining,
    ShapeToShape,
    SwitchBlend,
    WarpControl,
)
from shapespace.evaluation.shape_to_shape import shape_to_shape
from shapespace.evaluation.shapeflow import shapeflow_path, train_shapeflow
from shapespace.evaluation.siblings import remap_sibling, warp_sibling
from shapespace.evaluation.switch_blend import switch_blend
from shapespace.generators.base import Generator
from shapespace.generators.warp import warp_generator
from shapespace.render import save_png
from shapespace.space import Space
from shapespace.space.export import space_camera
from shapespace.space.storage.summary import GeodesicsSummary, PhiSummary
from shapespace.store.atomic import write_bytes, write_json

__all__ = ["CONTROLS", "WARP", "evaluate"]

R = TypeVar("R")

CONTROLS = ("warp",)
#: the warp of the control (``generators.warp.warp_generator``'s arguments)
WARP = {"couplings": 3, "alpha": 1.0, "beta": 3.0, "seed": 0}


def _phi_summary(space: Space) -> PhiSummary:
    """The space's Phi summary as the report shows it (its method, levels and seconds)."""
    s = space.manifest.summary.phi
    return PhiSummary(method=s.method, levels=s.levels, seconds=s.seconds)


def _geodesics_summary(space: Space) -> GeodesicsSummary:
    return space.manifest.summary.geodesics


def evaluate(space: Space, generator: Generator, out: str | Path, config: EvalConfig | None = None,
             classifier: PointNetClassifier | None = None, progress: bool = True,
             control: str | None = None) -> Evaluation:
    """Run the experiments on ``space`` (built with ``generator``); writes the report into
    ``out`` and returns what it measured (metrics.json is its ``to_dict()``). ``control``: None
    or "warp"."""
    if control is not None and control not in CONTROLS:
        raise InputError("--control", f"unknown control {control!r} (have {', '.join(CONTROLS)})")
    cfg = config or EvalConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for p in generator.parameters():
        p.requires_grad_(False)
    if classifier is None:
        classifier = load_classifier()
    cam = space_camera(space)
    seconds: dict[str, float] = {}

    def timed(name: str, fn: Callable[[], R]) -> R:
        t0 = time.time()
        r = fn()
        seconds[name] = round(time.time() - t0, 1)
        return r

    def rng(k: int) -> np.random.Generator:
        return np.random.default_rng(cfg.seed + k)

    sibling = timed("remap_sibling", lambda: remap_sibling(space, generator, progress))
    with_r, without = (space, sibling) if space.config.remap else (sibling, space)
    maps = timed("nodal_maps", lambda: nodal_maps(space, generator))
    smoothness = LocalSmoothness.from_dict(timed("local_smoothness", lambda: local_smoothness(
        space, generator, cfg, rng(0), maps, without if space is with_r else None, progress)), "local smoothness")
    img, energy = timed("energy", lambda: energy_maps(space, maps=maps))
    save_png(out / "energy_maps.png", img)
    remap = Remapping.from_dict(timed("remapping", lambda: remapping(with_r, without, cfg, rng(1), progress)),
                                "remapping")
    blend = SwitchBlend.from_dict(timed("switch_blend", lambda: switch_blend(
        space, random_polylines(space, cfg.blend_walks, cfg.walk_points, rng(5)), cfg.steps, cfg.blend_frames,
        samples=cfg.samples, seed=cfg.seed, progress=progress)), "switch blend")
    sflow, training = None, None
    if cfg.shapeflow is not None:
        sflow, sinfo = timed("shapeflow_training", lambda: train_shapeflow(
            space.meshes, shapeflow_path(space.path), cfg.shapeflow, progress))
        training = ShapeFlowTraining.from_dict({"path": str(shapeflow_path(space.path)), **sinfo}, "shapeflow")
    s2s, examples = timed("shape_to_shape",
                          lambda: shape_to_shape(space, generator, classifier, cfg, rng(2), progress, sflow))
    save_png(out / "shape_to_shape.png", shape_to_shape_filmstrips(space, examples, cfg.steps, cam))
    strips = timed("walks", lambda: walk_filmstrips(space, random_walks(space, cfg, rng(3)), cfg.steps, cam))
    save_png(out / "walks.png", strips)
    sweep = LambdaSweep.from_dict(timed("lambda_sweep", lambda: lambda_sweep(space, cfg, rng(4), progress)),
                                  "lambda sweep")
    ctrl = None
    if control == "warp":
        gw = warp_generator(generator, **WARP)
        ws = timed("warp_sibling", lambda: warp_sibling(space, gw, progress))
        wmaps = timed("warp_nodal_maps", lambda: nodal_maps(ws, gw))
        ctrl = Control(warp=WarpControl(
            space=str(ws.path), warp=dict(WARP), phi=_phi_summary(ws), geodesics=_geodesics_summary(ws),
            local_smoothness=LocalSmoothness.from_dict(timed("warp_local_smoothness", lambda: local_smoothness(
                ws, gw, cfg, rng(0), wmaps, None, progress)), "warp local smoothness"),
            energy=EnergyTotals.from_dict(energy_totals(ws, wmaps), "warp energy")))
    save_png(out / "teaser.png", timed("teaser", lambda: teaser(space, cam)))
    save_png(out / "point_clouds.png", point_cloud_grid(space, generator, cam))
    # the settings as metrics.json holds them (lists, not tuples), so a result read back is equal
    settings = json.loads(json.dumps(asdict(cfg)))
    ev = Evaluation(space=str(space.path), landmarks=len(space.names), config=settings, phi=_phi_summary(space),
                    geodesics=_geodesics_summary(space), local_smoothness=smoothness,
                    energy=EnergyTotals.from_dict(energy, "energy"), remapping=remap, switch_blend=blend,
                    shapeflow=training, shape_to_shape=ShapeToShape.from_dict(s2s, "shape to shape"),
                    lambda_sweep=sweep, control=ctrl, seconds=seconds)
    write_json(out / "metrics.json", ev.to_dict())
    write_bytes(out / "index.md", report_markdown(ev).encode("utf-8"))
    return ev
