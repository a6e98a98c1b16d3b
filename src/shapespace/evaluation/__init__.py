"""The paper's evaluations (section 7) on any space, as one report (``shapespace eval``).

- ``config``       ``EvalConfig``: counts, seeds and sizes of every experiment
- ``experiments``  the experiments' numbers (section 7's tables 2 and 3, figures 7 and 10, the
                   lambda sweep), with the space's stored results read through ``Space``
- ``shape_to_shape`` experiment 4 (table 1): EMD, coverage, KID and FD of landmark-to-landmark
                   deformations, with the source and the generator's own cloud as bounds
- ``shapeflow``    the ShapeFlow baseline of table 1, trained on the landmarks, cached beside the space
- ``distribution`` KID and FD with bootstrap intervals against the other fold's landmarks
- ``switch_blend`` experiment 3b (beyond the paper): the jump at switches with and without the
                   cross-fade, in images and in Chamfer distance
- ``figures``      the report's pictures (energy maps, filmstrips, teaser, clouds)
- ``report``       the markdown report, with the paper's numbers as data (``PAPER``)
- ``classifier``   the PointNet classifier whose features KID and FD compare
- ``siblings``     the same landmarks built without remapping, or under a warped generator
- ``run``          ``evaluate``: all of it into one folder
"""

from shapespace.evaluation.classifier import (
                                              ClassifierTrainConfig,
                                              PointNetClassifier,
                                              features,
                                              frechet_distance,
                                              load_classifier,
)
from shapespace.evaluation.config import EvalConfig
from shapespace.evaluation.distribution import kernel_inception_distance
from shapespace.evaluation.experiments import (
                                              energy_totals,
                                              lambda_sweep,
                                              local_smoothness,
                                              nodal_maps,
                                              random_paths,
                                              random_walks,
                                              remapping,
)
from shapespace.evaluation.figures import energy_maps, teaser, walk_filmstrips
from shapespace.evaluation.report import PAPER, report_markdown
from shapespace.evaluation.run import evaluate
from shapespace.evaluation.shape_to_shape import mesh_cloud, shape_to_shape
from shapespace.evaluation.siblings import remap_sibling, warp_sibling

__all__ = ["PAPER", "ClassifierTrainConfig", "EvalConfig", "PointNetClassifier", "energy_maps", "energy_totals",
           "evaluate", "features", "frechet_distance", "kernel_inception_distance", "lambda_sweep", "load_classifier",
           "local_smoothness", "mesh_cloud", "nodal_maps", "random_paths", "random_walks", "remap_sibling", "remapping",
           "report_markdown", "shape_to_shape", "teaser", "walk_filmstrips", "warp_sibling"]
