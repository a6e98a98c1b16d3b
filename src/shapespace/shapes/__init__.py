"""Procedural shape families: the library's embedded default data.

Three categories of part-based triangle meshes whose topology varies from shape to shape
(different part counts, vertex and face counts), like artist-made models:

- ``chair``: four straight / splayed legs, sled or cantilever runners, office star base or
  tulip pedestal; rectangular, rounded, round or tapered seats; solid, raised, slatted or
  spindle backs; optional arms.
- ``table``: rectangular, rounded, round or oval tops on four (splayed) legs, pedestals,
  trestles or side panels; aprons, shelves, stretchers, drawer cabinets.
- ``airplane``: lofted fuselage, swept and tapered wings (low / mid / high), conventional,
  T, V or twin tails, none / 2 / 4 wing engines, rear engines or a nose propeller.

Every shape is deterministic in its integer seed and normalized into the working frame
(y up, -z forward, bounding box centered at the origin with longest side 1).
"""

from .family import CATEGORIES, PART_LABELS, ProceduralShape, export_family, family_seed, generate, generate_family

__all__ = ["CATEGORIES", "PART_LABELS", "ProceduralShape", "export_family", "family_seed", "generate", "generate_family"]
