"""The maths of the map Phi from the 2D space to latent space (paper section 4.3, supplement A.3):
the space's finite-element triangulation and the Dirichlet energy of generated clouds on it,
and the solvers that minimise it. Arrays and tensors in, arrays and tensors out: no files.

- ``mesher``     a convex polygon meshed into near-equilateral triangles
- ``fem``        ``FEMesh``: the Triangle mesh of the space, P1 energy, harmonic extension, point location
- ``dirichlet``  the energy of generated clouds on the FEM (nodal and per element, in facet batches)
- ``phi``        ``fit_phi``: the Dirichlet-energy-minimising map (nodal L-BFGS per facet, or the paper's MLP)

Shapes: V FEM nodes, T elements, N generator points, S latent shape.
"""

from shapespace.mapping.fem import FEMConfig, FEMesh, triangulate
from shapespace.mapping.phi import PhiConfig, fit_phi

__all__ = ["FEMConfig", "FEMesh", "PhiConfig", "fit_phi", "triangulate"]
