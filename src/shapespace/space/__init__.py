"""The exploration space (paper sections 4-6, supplement A): its settings, the stage table
that builds it, the finite-element triangulation, the map Phi, the ``.space`` directory, the
loaded ``Space`` and its exports.

- ``config``  ``SpaceConfig``: every setting, presets, checked JSON round trip
- ``build``   the pipeline as a table of resumable stages (``build_space``)
- ``fem``     Triangle mesh of the space, P1 energy, harmonic extension, point location
- ``phi``     the Dirichlet-energy-minimising map Phi (nodal, or the paper's MLP)
- ``store``   the ``.space`` directory: the only code that knows its files
- ``space``   ``Space``: load, query, deform, walk
- ``export``  frames, arrays, walk files and pictures of deformations and walks
"""

from shapespace.space.build import STAGE_NAMES, STAGES, build_space, generator_hash, mesh_hash
from shapespace.space.config import SpaceConfig
from shapespace.space.export import Export, export_deformation, export_walk, read_walk, write_walk
from shapespace.space.fem import FEMConfig, FEMesh, triangulate
from shapespace.space.phi import PhiConfig, fit_phi
from shapespace.space.space import Space, resample_path
from shapespace.space.store import FORMAT, VERSION, SpaceStore

__all__ = ["FORMAT", "STAGES", "STAGE_NAMES", "VERSION", "Export", "FEMConfig", "FEMesh", "PhiConfig", "Space",
           "SpaceConfig", "SpaceStore", "build_space", "export_deformation", "export_walk", "fit_phi",
           "generator_hash", "mesh_hash", "read_walk", "resample_path", "triangulate", "write_walk"]
