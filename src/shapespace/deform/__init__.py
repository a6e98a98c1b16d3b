"""Mesh deformation (paper section 5, supplement A.5, A.7, B).

- ``flow``       the smoothing thin-plate-spline flow that advects mesh vertices along
                 corresponding clouds (exact, and the fast center-subset / grouped variants)
- ``paths``      deformations along latent paths, and walks that switch meshes at landmarks
- ``switching``  switch points on an edge and the remapping of its polyline
"""

from shapespace.deform.flow import TPS, FlowConfig, advect, flow_for, scipy_flow, tps_eval, tps_fit, tps_fit_subset
from shapespace.deform.paths import Deformation, WalkSegment, deform_between, path_clouds, walk_clouds, walk_latent_path
from shapespace.deform.switching import SwitchConfig, remap_polyline, switch_point, switch_points

__all__ = ["TPS", "Deformation", "FlowConfig", "SwitchConfig", "WalkSegment", "advect", "deform_between",
           "flow_for", "path_clouds", "remap_polyline", "scipy_flow", "switch_point", "switch_points", "tps_eval", "tps_fit",
           "tps_fit_subset", "walk_clouds", "walk_latent_path"]
