"""Geometry kernels on point sets and meshes (batched (B, N, 3) tensors like pytorch3d).

- ``points``  surface sampling, farthest point sampling, nearest neighbors, Chamfer distance,
              the dense-correspondence distance
- ``emd``     Earth Mover's distance (exact, assignment, Sinkhorn approximation)
"""

from shapespace.geometry.emd import emd, emd_approx, emd_assignment
from shapespace.geometry.points import (
                                        chamfer_distance,
                                        chamfer_terms,
                                        correspondence_distance,
                                        farthest_point_sampling,
                                        nearest_neighbors,
                                        pairwise_correspondence_distance,
                                        sample_surface,
                                        sample_surface_torch,
                                        surface_barycentrics,
)

__all__ = ["chamfer_distance", "chamfer_terms", "correspondence_distance", "emd", "emd_approx", "emd_assignment",
           "farthest_point_sampling", "nearest_neighbors", "pairwise_correspondence_distance", "sample_surface",
           "sample_surface_torch", "surface_barycentrics"]
