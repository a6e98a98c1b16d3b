"""``evaluate``: run the five experiments on a space and write the report (``shapespace eval``).

Writes out/index.md (``report.report_markdown``), out/metrics.json (the numbers, the settings
and the seconds per experiment) and the pictures energy_maps.png, shape_to_shape.png,
walks.png, teaser.png and point_clouds.png. Each experiment draws from its own seeded random
generator (``EvalConfig.seed`` + its number), so they do not depend on each other's draws.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable, TypeVar

import numpy as np

from shapespace.evaluation.classifier import PointNetClassifier, load_classifier
from shapespace.evaluation.experiments import EvalConfig, local_smoothness, random_walks, remapping, shape_to_shape
from shapespace.evaluation.figures import (
    energy_maps,
    point_cloud_grid,
    shape_to_shape_filmstrips,
    teaser,
    walk_filmstrips,
)
from shapespace.evaluation.report import report_markdown
from shapespace.generators.base import Generator
from shapespace.render import save_png
from shapespace.space import Space
from shapespace.space.export import space_camera
from shapespace.store.atomic import write_bytes, write_json

__all__ = ["evaluate"]

R = TypeVar("R")


def evaluate(space: Space, generator: Generator, out: str | Path, config: EvalConfig | None = None,
             classifier: PointNetClassifier | None = None, progress: bool = True) -> dict:
    """Run the five experiments on ``space`` (built with ``generator``); writes the report into
    ``out`` and returns its metrics (as written to metrics.json)."""
    cfg = config or EvalConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for p in generator.parameters():
        p.requires_grad_(False)
    if classifier is None:
        classifier = load_classifier()
    cam = space_camera(space)
    seconds, metrics = {}, {"space": str(space.path), "landmarks": len(space.names), "config": asdict(cfg)}

    def timed(name: str, fn: Callable[[], R]) -> R:
        t0 = time.time()
        r = fn()
        seconds[name] = round(time.time() - t0, 1)
        return r

    def rng(k: int) -> np.random.Generator:
        return np.random.default_rng(cfg.seed + k)

    metrics["local_smoothness"] = timed("local_smoothness",
                                        lambda: local_smoothness(space, generator, cfg, rng(0), progress))
    img, metrics["energy"] = timed("energy", lambda: energy_maps(space))
    save_png(out / "energy_maps.png", img)
    metrics["remapping"] = timed("remapping", lambda: remapping(space, generator, cfg, rng(1), progress))
    s2s, examples = timed("shape_to_shape",
                          lambda: shape_to_shape(space, generator, classifier, cfg, rng(2), progress))
    metrics["shape_to_shape"] = s2s
    save_png(out / "shape_to_shape.png", shape_to_shape_filmstrips(space, examples, cfg.steps, cam))
    strips = timed("walks", lambda: walk_filmstrips(space, random_walks(space, cfg, rng(3)), cfg.steps, cam))
    save_png(out / "walks.png", strips)
    save_png(out / "teaser.png", timed("teaser", lambda: teaser(space, cam)))
    save_png(out / "point_clouds.png", point_cloud_grid(space, generator, cam))
    metrics["seconds"] = seconds
    write_json(out / "metrics.json", metrics)
    write_bytes(out / "index.md", report_markdown(metrics).encode("utf-8"))
    return metrics
