"""The exploration space (paper sections 4-6, supplement A): its settings, the stage table
that builds and updates it, the ``.space`` directory, the loaded ``Space`` and its exports
(the maths of the map Phi is ``shapespace.mapping``, below this package).

- ``config``      ``SpaceConfig``: every setting, presets, checked JSON round trip
- ``build``       the pipeline as a table of resumable stages (``build_space``, ``derive_space``)
- ``storage``     the ``.space`` on disk: ``Manifest``, ``SpaceDir``, the checks of its arrays and inputs
- ``update``      landmarks added or removed through the same stage table
- ``space``       ``Space``: load, query, deform, walk
- ``export``      frames, arrays, walk files and pictures of deformations and walks
"""

from shapespace.mapping.fem import FEMConfig, FEMesh, triangulate
from shapespace.mapping.phi import PhiConfig, fit_phi
from shapespace.space.build import STAGE_NAMES, STAGES, build_space, derive_space, space_dir
from shapespace.space.config import SpaceConfig
from shapespace.space.export import Export, export_deformation, export_walk, read_walk, write_walk
from shapespace.space.space import Space, resample_path
from shapespace.space.storage.directory import SpaceDir
from shapespace.space.storage.inputs import generator_hash, mesh_hash
from shapespace.space.storage.manifest import FORMAT, VERSION, GeneratorRecord, LandmarkRecord, Manifest, UpdateRecord

__all__ = ["FORMAT", "STAGES", "STAGE_NAMES", "VERSION", "Export", "FEMConfig", "FEMesh", "GeneratorRecord",
           "LandmarkRecord", "Manifest", "PhiConfig", "Space", "SpaceConfig", "SpaceDir", "UpdateRecord",
           "build_space", "derive_space", "export_deformation", "export_walk", "fit_phi", "generator_hash",
           "mesh_hash", "read_walk", "resample_path", "space_dir", "triangulate", "write_walk"]
