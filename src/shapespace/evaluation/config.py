"""The evaluation's settings (``shapespace eval``): counts, seeds and sizes of every experiment."""

from __future__ import annotations

from dataclasses import dataclass, field

from shapespace.evaluation.shapeflow import ShapeFlowConfig
from shapespace.landmarks.geodesics import GeodesicConfig


@dataclass
class EvalConfig:
    seed: int = 0
    paths: int = 24  # experiment 1
    path_nodes: int = 16  # segments per path, for every method
    path_scale: float = 0.5  # path length / the facet's bounding-box diagonal
    # Z-opt: 9 -> 17 nodes (path_nodes + 1), so it is scored on the same 16 segments
    geodesic: GeodesicConfig = field(default_factory=lambda: GeodesicConfig(iterations=120, subdivide_every=60,
                                                                            init_nodes=9, max_nodes=17))
    remap_walks: int = 8  # experiment 3: walks per space
    walk_points: int = 4  # polyline points of each of those walks
    switch_samples: int = 2048  # surface samples per mesh for the switch Chamfer distance
    blend_frames: int = 12  # experiment 3b: the cross-fade window at switches
    blend_walks: int = 4
    # experiment 4: pairs within each of two landmark folds, pairs / 2 per fold (all of a fold's
    # ordered pairs when it has fewer)
    pairs: int = 32
    samples: int = 1024  # surface samples for EMD and features
    steps: int = 180  # flow steps of deformations and walks
    grid: int = 64  # marching-cubes resolution of the meshed-generator baseline
    resamples: int = 1000  # bootstrap resamples of the KID / FD intervals
    fd_dim: int = 8  # principal axes FD is computed on (only where every set is larger)
    shapeflow: ShapeFlowConfig | None = field(default_factory=ShapeFlowConfig)  # None: no ShapeFlow row
    walks: int = 3  # experiment 5
    lambdas: tuple[float, ...] = (5.0, 15.0, 50.0)  # experiment 6, in SP-GAN's frame
    sweep_pairs: int = 4
    sweep_walks: int = 2

    @property
    def switch_edges(self) -> int:
        """The former name of ``remap_walks`` (experiment 3 sampled edges before it walked)."""
        return self.remap_walks


__all__ = ["EvalConfig"]
