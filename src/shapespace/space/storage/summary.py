"""What each stage of a space summarised, typed: the manifest's ``summary`` section.

Each stage function of ``space.build`` returns one of these records beside its arrays; the
manifest holds them in a :class:`SpaceSummary` (a field per stage, None until it has run) and
checks them when it is read (``store.records.Record``). Fields added since a version was
written default to None (spaces built before them say nothing there).

  stage       record               holds
  projection  ProjectionSummary    fit (mean, max, per landmark) of the bbox diagonal
  embedding   EmbeddingSummary     triangle quality, before and after the quality step
  geodesics   GeodesicsSummary     edges, geodesic / straight-line energy ratios
  switch      SwitchSummary        whether edges were remapped, where the switch points are
  fem         FEMSummary           nodes, elements, element area, the thinnest facet's free nodes
  phi         PhiSummary           solver, where and why each level stopped (PhiLevel)
  cache       CacheSummary         Dirichlet energies of Phi, the baseline and the harmonic map
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from shapespace.store.records import Record


@dataclass(frozen=True)
class ProjectionSummary(Record):
    WHAT = "projection summary"
    fit_mean: float
    fit_max: float
    fit: dict[str, float]  # landmark name -> its fit
    #: where the latents came from when they were not projected here (a warped sibling's)
    source: str | None = None
    #: what another version wrote beside these fields (kept, written back)
    extra: dict[str, Any] | None = None


@dataclass(frozen=True)
class TriangleQuality(Record):
    """``landmarks.triangulation.triangle_quality``: minimum angles (deg), area spread, slivers."""

    WHAT = "triangle quality"
    triangles: int
    min_angle_deg: float
    mean_min_angle_deg: float
    area_cv: float
    slivers_below_20deg: int


@dataclass(frozen=True)
class EmbeddingSummary(TriangleQuality):
    """The final triangulation's quality, and how the embedding got there (an update's: the
    landmarks it ``placed``; a removal's: the quality alone)."""

    WHAT = "embedding summary"
    knn_preserved: float | None = None
    before_regularization: TriangleQuality | None = None
    regularization: dict[str, float] | None = None  # steps, backtracks, loss at start and end
    snapped_to_hull: tuple[int, ...] | None = None
    placed: tuple[int, ...] | None = None

    #: what another version wrote beside these fields (kept, written back)
    extra: dict[str, Any] | None = None

    @classmethod
    def of(cls, quality: dict[str, Any]) -> EmbeddingSummary:
        """From the dict ``landmarks.embedding`` reports (``Embedding.quality``)."""
        return cls.from_dict(quality, "embedding")


@dataclass(frozen=True)
class GeodesicsSummary(Record):
    WHAT = "geodesics summary"
    edges: int
    ratio_mean: float  # geodesic / straight-line energy
    ratio_min: float
    ratio_max: float
    #: what another version wrote beside these fields (kept, written back)
    extra: dict[str, Any] | None = None


@dataclass(frozen=True)
class SwitchSummary(Record):
    WHAT = "switch summary"
    remap: bool | None = None  # None: written before it was recorded (then it remapped)
    t_star_mean: float | None = None
    at_range_end: int | None = None  # switch points at an end of the search range
    #: what another version wrote beside these fields (kept, written back)
    extra: dict[str, Any] | None = None


@dataclass(frozen=True)
class FEMSummary(Record):
    WHAT = "fem summary"
    nodes: int
    elements: int
    boundary_nodes: int
    element_area: float | None = None  # None: written before it was recorded
    min_facet_free_nodes: int | None = None  # 0: a facet where Phi cannot bend
    #: what another version wrote beside these fields (kept, written back)
    extra: dict[str, Any] | None = None


@dataclass(frozen=True)
class FacetStop(Record):
    """One facet's nodal solve at one level of Phi."""

    WHAT = "Phi facet record"
    facet: int
    free_nodes: int
    iterations: int
    energy_start: float
    energy_end: float
    stopped: str
    relative_decrease: float | None = None


@dataclass(frozen=True)
class PhiLevel(Record):
    """Where and why one level of Phi's optimisation stopped (``mapping.phi``)."""

    WHAT = "Phi level record"
    level: str
    iterations: int
    stopped: str
    free_nodes: int | None = None
    iterations_total: int | None = None
    evaluations: int | None = None
    gradients: int | None = None
    nodes_decoded: int | None = None
    energy_start: float | None = None
    energy_end: float | None = None
    relative_decrease: float | None = None  # the largest facet's over its last ``patience`` iterations
    tol: float | None = None
    patience: int | None = None
    max_iterations: int | None = None
    facets: tuple[FacetStop, ...] | None = None
    template_points: int | None = None
    seconds: float | None = None
    #: what another version wrote beside these fields (kept, written back)
    extra: dict[str, Any] | None = None


@dataclass(frozen=True)
class PhiUpdate(Record):
    """An update's Phi: facets solved again (their boundary changed) and kept as stored."""

    WHAT = "Phi update record"
    facets_solved: int
    facets_kept: int


@dataclass(frozen=True)
class PhiSummary(Record):
    WHAT = "phi summary"
    method: str
    levels: tuple[PhiLevel, ...] = ()
    seconds: float | None = None
    update: PhiUpdate | None = None
    #: what another version wrote beside these fields (kept, written back)
    extra: dict[str, Any] | None = None


@dataclass(frozen=True)
class CacheSummary(Record):
    """Dirichlet energies over the space: Phi's, the barycentric baseline's, the harmonic
    extension's of the same boundary values (spaces cached before it: None)."""

    WHAT = "cache summary"
    energy: float
    baseline_energy: float
    energy_ratio: float
    harmonic_energy: float | None = None
    harmonic_ratio: float | None = None
    #: what another version wrote beside these fields (kept, written back)
    extra: dict[str, Any] | None = None


@dataclass(frozen=True)
class SpaceSummary(Record):
    """A summary per stage of the build's table; None: not finished, or it said nothing."""

    WHAT = "summary"
    projection: ProjectionSummary | None = None
    embedding: EmbeddingSummary | None = None
    geodesics: GeodesicsSummary | None = None
    switch: SwitchSummary | None = None
    fem: FEMSummary | None = None
    phi: PhiSummary | None = None
    cache: CacheSummary | None = None

    def with_stage(self, stage: str, value: Record | None) -> SpaceSummary:
        """This summary with ``stage``'s replaced (None: removed; the meshes and distances
        stages summarise nothing)."""
        if stage not in {f.name for f in fields(self)}:
            if value is not None:
                raise ValueError(f"stage {stage!r} has no summary field")
            return self
        return replace(self, **{stage: value})

    def only(self, stages) -> SpaceSummary:
        """The summaries of ``stages`` alone (a sibling keeps those of the stages it copies)."""
        return SpaceSummary(**{f.name: getattr(self, f.name) for f in fields(self) if f.name in set(stages)})


__all__ = ["CacheSummary", "EmbeddingSummary", "FEMSummary", "FacetStop", "GeodesicsSummary", "PhiLevel", "PhiSummary",
           "PhiUpdate", "ProjectionSummary", "SpaceSummary", "SwitchSummary", "TriangleQuality"]
