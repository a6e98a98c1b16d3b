"""What the test suite shares with the benchmarks and scripts: the tiny space settings here,
the explorer page's driver in :mod:`shapespace.testing.browser`. It ships with the package so
that ``benchmarks/`` and ``scripts/`` import it like the rest of shapespace, never from
``tests/`` (not a package, and pytest's own folder) by putting it on ``sys.path``."""

from __future__ import annotations

from shapespace.deform.switching import SwitchConfig
from shapespace.landmarks.geodesics import GeodesicConfig
from shapespace.landmarks.projection import quick_config
from shapespace.mapping.fem import FEMConfig
from shapespace.mapping.phi import PhiConfig
from shapespace.space import SpaceConfig


def tiny_space_config() -> SpaceConfig:
    """A space in seconds: short fits, a coarse FEM (tests check behaviour, not quality)."""
    return SpaceConfig(projection=quick_config(iterations=30, double_every=10, restarts=1, max_points=2048),
                       geodesics=GeodesicConfig(init_nodes=4, max_nodes=8, subdivide_every=6, iterations=6),
                       switch=SwitchConfig(steps=20, samples=512), fem=FEMConfig(elements=200),
                       phi=PhiConfig(coarse_elements=0, iterations=4))
