"""Every setting of a space, as typed dataclasses with the paper's (or the CPU's) defaults.

``SpaceConfig()`` is the CPU default, ``SpaceConfig.paper()`` the paper's counts and
``SpaceConfig.quick()`` the demo's (minutes for a dozen landmarks). Options are applied to a
preset with ``dataclasses.replace`` (``with_options``), so an option never resets what the
preset chose. ``to_dict`` / ``from_dict`` round-trip through the manifest's JSON; ``from_dict``
checks every field (name, type, bounds) and says which one is wrong.

Each field is declared once, with its help, bounds and command-line name (``store.schema.option``);
``shapespace build`` offers every one of them. A field declared ``display`` (the flow's detail
settings and device) says how the space is shown, not what it is: the stages see it at its
default and no stage hash depends on it (``identity_config``), so ``build --preserve-detail`` on a
built space reruns nothing and the space then shows its deformations with detail preserved.

The flow's smoothing lambda lives once, in ``flow``: the switch points are computed with the
same flow the space shows.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from typing import Any

from shapespace.deform.flow import FlowConfig
from shapespace.deform.switching import SwitchConfig
from shapespace.errors import InputError
from shapespace.landmarks.embedding import EmbeddingConfig
from shapespace.landmarks.geodesics import GeodesicConfig
from shapespace.landmarks.projection import ProjectionConfig, quick_config
from shapespace.mapping.fem import FEMConfig
from shapespace.mapping.phi import PhiConfig
from shapespace.store.schema import check_fields, dataclass_from_dict, display_defaults, field_default, identity, option


@dataclass
class SpaceConfig:
    """Every parameter of a space, with the CPU defaults (``paper()``: the paper's counts)."""

    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    # chunks bound a kill's loss and the memory of one batch
    projection_chunk: int = option(8, lo=1, hi=1024, help="meshes projected (and checkpointed) together")
    embedding: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    geodesics: GeodesicConfig = field(default_factory=GeodesicConfig)
    geodesic_chunk: int = option(16, lo=1, hi=4096, help="edges optimised (and checkpointed) together")
    switch: SwitchConfig = field(default_factory=SwitchConfig)
    remap: bool = option(True, help="remap every edge so its switch point is at t = 0.5 (--no-remap: keep the "
                                    "geodesics' own parametrization)")
    fem: FEMConfig = field(default_factory=FEMConfig)
    phi: PhiConfig = field(default_factory=PhiConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)  # switch points and the deformations shown

    def __post_init__(self):
        check_fields(self)

    @classmethod
    def paper(cls) -> SpaceConfig:
        return cls(projection=ProjectionConfig.paper(), geodesics=GeodesicConfig.paper(),
                   fem=FEMConfig(elements=15000), phi=PhiConfig(method="mlp"))

    @classmethod
    def quick(cls) -> SpaceConfig:
        """Minutes for a dozen landmarks: the demo's settings (short fits, coarse FEM)."""
        return cls(projection=quick_config(iterations=120, double_every=40, restarts=2),
                   geodesics=GeodesicConfig(init_nodes=8, max_nodes=16, iterations=20, tol=3e-3),
                   switch=SwitchConfig(steps=60, samples=1024),
                   fem=FEMConfig(elements=800),
                   phi=PhiConfig(coarse_elements=300, coarse_iterations=80, iterations=20))

    @classmethod
    def preset(cls, name: str) -> SpaceConfig:
        presets = {"default": cls, "paper": cls.paper, "quick": cls.quick}
        if name not in presets:
            raise InputError("preset", f"unknown preset {name!r} (have {', '.join(presets)})")
        return presets[name]()

    def with_options(self, **options: Any) -> SpaceConfig:
        """A copy with nested options applied on top of this config: ``fem={"elements": 800}``,
        ``remap=False``; each sub-config is ``replace``d, so the rest of it is kept."""
        kw: dict[str, Any] = {}
        for key, value in options.items():
            current = getattr(self, key)
            kw[key] = replace(current, **value) if is_dataclass(current) and isinstance(value, dict) else value
        return replace(self, **kw)

    def to_dict(self) -> dict:
        return asdict(self)

    def identity(self) -> SpaceConfig:
        """This config with every display setting at its default: what the stages compute from
        (``identity_config`` is the same for a stored dict, as the stage hashes see it)."""
        return identity(self)

    @classmethod
    def from_manifest(cls, d: object, source: str = "manifest.json") -> SpaceConfig:
        """The config a space was built with, from its manifest: settings that did not exist
        when it was built take the value every build then used (``_BUILT_BEFORE``), not today's
        default (a user's config file, ``from_dict``, takes today's defaults)."""
        if isinstance(d, dict):
            d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}
            for (sub, name), value in _BUILT_BEFORE.items():
                if isinstance(d.get(sub), dict):
                    d[sub].setdefault(name, value)
        return cls.from_dict(d, source)

    @classmethod
    def from_dict(cls, d: object, source: str = "config") -> SpaceConfig:
        """A config from its JSON dict (``to_dict``, a manifest's ``config`` or a user's file);
        missing fields take the defaults, anything wrong is an InputError naming the field."""
        return dataclass_from_dict(cls, migrate_config(d), source)


#: settings added since (sub-config, name) -> what spaces built before them did: Adam geodesics
#: (issue 24 made L-BFGS the default), every projection restart to the end, Phi without the
#: latent-metric preconditioner, Phi's and the L-BFGS geodesics' energies over all template points
_BUILT_BEFORE = {("geodesics", "method"): "adam", ("projection", "prune_at"): 0, ("phi", "metric_damping"): 0.0,
                 ("phi", "template_points"): 0, ("geodesics", "fixed_points"): 0,
                 ("geodesics", "metric_damping"): 0.0, ("fem", "facet_elements"): 0}

#: fields renamed since version 1 of the manifest: (sub-config, old name) -> new name
_RENAMED = {("flow", "centres"): "centers"}

#: settings retired since, (sub-config, name) -> the value every build stored: dropped when a
#: stored config is read, and hashed at that value, so spaces built before keep their hashes
#: (Phi's ``lr``: the nodal Adam step before the solver became L-BFGS)
_RETIRED = {("phi", "lr"): 0.01}


def identity_config(d: dict) -> dict:
    """A stored config dict as the stage hashes see it: every display setting
    (``Option.display``: how the space is shown, e.g. the flow's detail settings and device) at
    its default, so changing one reruns no stage, and the retired settings at the value they
    always had. Display settings enter at their defaults, not left out, so that spaces built
    before they were declared display keep their hashes (a display default, once changed,
    changes those hashes: keep them)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}
    for f in fields(SpaceConfig):
        sub, default = out.get(f.name), field_default(f)
        if isinstance(sub, dict) and is_dataclass(default):
            sub.update({k: v for k, v in display_defaults(type(default)).items() if k in sub})
    for (sub, name), value in _RETIRED.items():
        if isinstance(out.get(sub), dict):
            out[sub].setdefault(name, value)
    return out


def migrate_config(d: object) -> object:
    """A stored config dict brought to today's field names (version-1 manifests: the flow's
    ``centres``; the switch's own flow, whose lambda now lives once in ``flow``)."""
    if not isinstance(d, dict):
        return d
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}
    for (sub, old), new in _RENAMED.items():
        if isinstance(d.get(sub), dict) and old in d[sub]:
            d[sub].setdefault(new, d[sub].pop(old))
    if isinstance(d.get("switch"), dict):
        d["switch"].pop("flow", None)
    for sub, name in _RETIRED:
        if isinstance(d.get(sub), dict):
            d[sub].pop(name, None)
    return d


__all__ = ["SpaceConfig", "identity_config", "migrate_config"]
