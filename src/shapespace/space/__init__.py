"""The exploration space (paper sections 4-6, supplement A): its settings, the stage table
that builds it, the finite-element triangulation, the map Phi, the ``.space`` directory, the
loaded ``Space`` and its exports.

- ``config``      ``SpaceConfig``: every setting, presets, checked JSON round trip
- ``build``       the pipeline as a table of resumable stages (``build_space``, ``derive_space``)
- ``fem``         Triangle mesh of the space, P1 energy, harmonic extension, point location
- ``phi``         the Dirichlet-energy-minimising map Phi (nodal, or the paper's MLP)
- ``manifest``    ``Manifest``: the typed ``manifest.json``, checked and upgraded when read
- ``directory``   ``SpaceDir``: the ``.space`` directory, the only code that knows its files
- ``space``       ``Space``: load, query, deform, walk
- ``export``      frames, arrays, walk files and pictures of deformations and walks
"""

from shapespace.space.build import STAGE_NAMES, STAGES, build_space, derive_space, space_dir
from shapespace.space.config import SpaceConfig
from shapespace.space.directory import SpaceDir
from shapespace.space.export import Export, export_deformation, export_walk, read_walk, write_walk
from shapespace.space.fem import FEMConfig, FEMesh, triangulate
from shapespace.space.inputs import generator_hash, mesh_hash
from shapespace.space.manifest import FORMAT, VERSION, GeneratorRecord, LandmarkRecord, Manifest, UpdateRecord
from shapespace.space.phi import PhiConfig, fit_phi
from shapespace.space.space import Space, resample_path

__all__ = ["FORMAT", "STAGES", "STAGE_NAMES", "VERSION", "Export", "FEMConfig", "FEMesh", "GeneratorRecord",
           "LandmarkRecord", "Manifest", "PhiConfig", "Space", "SpaceConfig", "SpaceDir", "UpdateRecord",
           "build_space", "derive_space", "export_deformation", "export_walk", "fit_phi", "generator_hash",
           "mesh_hash", "read_walk", "resample_path", "space_dir", "triangulate", "write_walk"]
