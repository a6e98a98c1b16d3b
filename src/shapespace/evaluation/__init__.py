"""The paper's evaluations (section 7) on any space, as one report (``shapespace eval``).

- ``experiments``  the five experiments' numbers (``EvalConfig``; section 7's tables 1-3,
                   figures 7 and 10), with the space's stored results read through ``Space``
- ``figures``      the report's pictures (energy maps, filmstrips, teaser, clouds)
- ``report``       the markdown report, with the paper's numbers as data (``PAPER``)
- ``classifier``   the PointNet classifier whose features give Frechet distances
- ``siblings``     the same landmarks built without remapping, or under a warped generator
- ``run``          ``evaluate``: all of it into one folder
"""

from shapespace.evaluation.classifier import (
                                              ClassifierTrainConfig,
                                              PointNetClassifier,
                                              features,
                                              frechet_distance,
                                              kernel_inception_distance,
                                              load_classifier,
)
from shapespace.evaluation.experiments import (
                                              EvalConfig,
                                              energy_totals,
                                              lambda_sweep,
                                              local_smoothness,
                                              mesh_cloud,
                                              nodal_maps,
                                              random_paths,
                                              random_walks,
                                              remapping,
                                              shape_to_shape,
)
from shapespace.evaluation.figures import energy_maps, teaser, walk_filmstrips
from shapespace.evaluation.report import PAPER, report_markdown
from shapespace.evaluation.run import evaluate
from shapespace.evaluation.siblings import remap_sibling, warp_sibling

__all__ = ["PAPER", "ClassifierTrainConfig", "EvalConfig", "PointNetClassifier", "energy_maps", "energy_totals",
           "evaluate", "features", "frechet_distance", "kernel_inception_distance", "lambda_sweep", "load_classifier",
           "local_smoothness", "mesh_cloud", "nodal_maps", "random_paths", "random_walks", "remap_sibling", "remapping",
           "report_markdown", "shape_to_shape", "teaser", "walk_filmstrips", "warp_sibling"]
