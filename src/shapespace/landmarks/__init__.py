"""The landmark graph (paper 4.1, 4.4, supplement A.1-A.4, A.8): projecting meshes into G's
latent space, distances between the generated shapes, the 2D embedding, latent geodesics on
its edges, and picking landmarks from a large collection.

- ``projection``  z = argmin CD(G(z), P), coarse to fine, restarts, batched
- ``distances``   dense-correspondence distances between the G(z_i)
- ``embedding``   kNN triplet embedding + Delaunay regularisation with the hull pinned
- ``geodesics``   coarse-to-fine latent polylines of least path energy
- ``selection``   semi-random retrieval of landmarks from a collection (A.8)

The stages that run these on a set of meshes, resumably, are ``shapespace.space.build``
(``shapespace build --until geodesics`` stops after the landmark graph).
"""

from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.embedding import Embedding, EmbeddingConfig, embed_landmarks, triangle_edges
from shapespace.landmarks.geodesics import GeodesicConfig, linear_path, optimize_geodesics, polyline_at
from shapespace.landmarks.projection import ProjectionConfig, ProjectionResult, project

__all__ = ["Embedding", "EmbeddingConfig", "GeodesicConfig", "ProjectionConfig", "ProjectionResult",
           "embed_landmarks", "linear_path", "optimize_geodesics", "polyline_at", "project", "shape_distances",
           "triangle_edges"]
