"""The evaluation's settings (``shapespace eval``): counts, seeds and sizes of every experiment.

Each field is declared once, with its bounds and help (``store.schema.option``), and checked
where it is written (``EvalConfig(paths=0)`` is a ValueError naming ``Eval paths``); a dict of
them is read by ``store.schema.dataclass_from_dict``. ``EvalConfig.quick()`` is ``eval
--quick``'s preset.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from shapespace.deform.flow import FlowConfig
from shapespace.deform.paths import WALK_STEPS
from shapespace.evaluation.shapeflow import ShapeFlowConfig
from shapespace.landmarks.geodesics import GeodesicConfig
from shapespace.options import MAX_STEPS, MAX_WALK_POINTS
from shapespace.store.schema import MAX_POINTS, MAX_SEED, check_fields, declared_in, option

#: the most paths, pairs or walks of one experiment: each is a flow of ``steps`` steps of a
#: landmark mesh (and, for paths and pairs, latent paths decoded and optimised), one after the
#: other, so 10 000 of them are hours on a CPU; the paper's experiments use a few dozen
MAX_RUNS = 10_000
#: the most lambdas of the sweep (experiment 6): each is a space's worth of walks and pairs again
MAX_LAMBDAS = 64


def _geodesic() -> GeodesicConfig:
    # Z-opt: 9 -> 17 nodes (path_nodes + 1), so it is scored on the same 16 segments
    return GeodesicConfig(iterations=120, subdivide_every=60, init_nodes=9, max_nodes=17)


@dataclass
class EvalConfig:
    """Every setting of the evaluation, with the report's defaults (``quick()``: ``eval --quick``)."""

    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the experiments' random draws")
    # experiment 1: local smoothness
    paths: int = option(24, lo=1, hi=MAX_RUNS, help="experiment 1: random straight paths in the space")
    path_nodes: int = option(16, lo=1, hi=1024, help="segments per path, for every method")
    path_scale: float = option(0.5, lo=0, hi=10, above=True,
                               help="path length, of its facet's bounding-box diagonal (shortened to stay inside)")
    geodesic: GeodesicConfig = option(factory=_geodesic, help="the Z-opt baseline's geodesic optimisation")
    # experiment 3: remapping
    remap_walks: int = option(8, lo=1, hi=MAX_RUNS, help="experiment 3: random walks per space")
    walk_points: int = option(4, lo=2, hi=MAX_WALK_POINTS, help="polyline points of each random walk")
    switch_samples: int = option(2048, lo=1, hi=MAX_POINTS,
                                 help="surface samples per mesh for the switch Chamfer distance")
    blend_frames: int = option(12, lo=0, hi=MAX_STEPS, help="experiment 3b: the cross-fade window at switches, in "
                                                           "frames")
    blend_walks: int = option(4, lo=1, hi=MAX_RUNS, help="experiment 3b: random walks with a cross-fade")
    # experiment 4: pairs within each of two landmark folds, pairs / 2 per fold (all of a fold's
    # ordered pairs when it has fewer)
    pairs: int = option(32, lo=1, hi=MAX_RUNS, help="experiment 4: shape-to-shape pairs (half in each fold)")
    samples: int = option(1024, lo=1, hi=MAX_POINTS, help="surface samples for EMD and features")
    steps: int = option(WALK_STEPS, lo=1, hi=MAX_STEPS, help="flow steps of deformations and walks")
    # a grid^3 volume of floats: 512 is half a gigabyte
    grid: int = option(64, lo=8, hi=512, help="marching-cubes resolution of the meshed-generator baseline")
    resamples: int = option(1000, lo=1, hi=100_000, help="bootstrap resamples of the KID / FD intervals")
    # the classifier's features are 256 wide (``classifier.PointNetClassifier``)
    fd_dim: int = option(8, lo=1, hi=256,
                         help="principal axes FD is computed on (only where every set is larger)")
    shapeflow: ShapeFlowConfig | None = option(factory=ShapeFlowConfig,
                                               help="the ShapeFlow baseline's training (None: no ShapeFlow row)")
    walks: int = option(3, lo=1, hi=MAX_RUNS, help="experiment 5: random walks shown as filmstrips")
    # experiment 6: the sweep of the flow's smoothing lambda, each in SP-GAN's frame (scaled to
    # the space's); each within the bounds of ``FlowConfig.smoothing``
    lambdas: tuple[float, ...] = option((5.0, 15.0, 50.0),
                                        help="experiment 6: smoothing lambdas swept (in SP-GAN's frame; none: no sweep)")
    sweep_pairs: int = option(4, lo=1, hi=MAX_RUNS, help="experiment 6: pairs deformed per lambda")
    sweep_walks: int = option(2, lo=1, hi=MAX_RUNS, help="experiment 6: walks per lambda")

    def __post_init__(self):
        check_fields(self)
        self.lambdas = tuple(self.lambdas)
        if len(self.lambdas) > MAX_LAMBDAS:
            raise ValueError(f"Eval lambdas must be at most {MAX_LAMBDAS}, not {len(self.lambdas)}")
        smoothing = declared_in(FlowConfig, "smoothing").decl
        for lam in self.lambdas:
            problem = smoothing.problem(lam)
            if problem:
                raise ValueError(f"Eval lambdas {problem}, not {lam!r}")

    @classmethod
    def quick(cls) -> EvalConfig:
        """``eval --quick``: fewer paths, pairs, walks and lambda-sweep runs, and fewer ShapeFlow
        training steps (300)."""
        cfg = cls()
        return replace(cfg, paths=8, pairs=8, remap_walks=4, walks=2, sweep_pairs=2, sweep_walks=1, blend_walks=2,
                       shapeflow=replace(cfg.shapeflow, steps=300))

    @property
    def switch_edges(self) -> int:
        """The former name of ``remap_walks`` (experiment 3 sampled edges before it walked)."""
        return self.remap_walks


__all__ = ["MAX_LAMBDAS", "MAX_RUNS", "EvalConfig"]
