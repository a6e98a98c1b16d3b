"""Mesh deformation (paper section 5, supplement A.5, A.7, B).

- ``flow``       the smoothing thin-plate-spline flow that advects mesh vertices along
                 corresponding clouds (exact, and the fast center-subset / grouped variants)
- ``paths``      deformations along latent paths, and walks that switch meshes at landmarks
                 (with an optional cross-fade window around each switch, ``blend_layers``)
- ``switching``  switch points on an edge and the remapping of its polyline
- ``detail``     detail-preserving positions (ARAP with the flow as soft targets), prefactored
                 per mesh; ``FlowConfig(preserve_detail=True)`` turns it on in ``advect``
"""

from shapespace.deform.detail import DetailSystem, cached_system, preserve_frames
from shapespace.deform.flow import TPS, FlowConfig, advect, flow_for, scipy_flow, tps_eval, tps_fit, tps_fit_subset
from shapespace.deform.paths import (
                                     Deformation,
                                     Layer,
                                     WalkSegment,
                                     blend_layers,
                                     deform_between,
                                     path_clouds,
                                     walk_clouds,
                                     walk_latent_path,
)
from shapespace.deform.switching import SwitchConfig, remap_polyline, switch_point, switch_points

__all__ = ["TPS", "Deformation", "DetailSystem", "FlowConfig", "Layer", "SwitchConfig", "WalkSegment", "advect", "blend_layers",
           "cached_system", "deform_between",
           "flow_for", "path_clouds", "preserve_frames", "remap_polyline", "scipy_flow", "switch_point", "switch_points", "tps_eval", "tps_fit",
           "tps_fit_subset", "walk_clouds", "walk_latent_path"]
