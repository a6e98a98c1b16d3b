"""What ``evaluate`` measured, typed: the records of metrics.json.

``evaluate`` returns an :class:`Evaluation`, a frozen dataclass over ``store.records.Record``
with a record per experiment; metrics.json is its ``to_dict()`` (the same JSON, key for key and
in the same order, as when the result was a dict), and ``Evaluation.from_dict(json, where)``
reads it back, checking every field: a damaged file is one InputError line naming the field
(``metrics.json: damaged metrics (metrics.energy.phi is missing or of the wrong type)``).

  metrics key        record              holds
  phi, geodesics     PhiSummary,         the space's manifest summaries (``space.storage.summary``)
                     GeodesicsSummary
  local_smoothness   LocalSmoothness     table 2: a MethodSmoothness per method, the diagnosis
  energy             EnergyTotals        figure 7: Dirichlet energy of Phi, harmonic, barycentric
  remapping          Remapping           table 3: SwitchJumps with and without remapping
  switch_blend       SwitchBlend         3b: BlendSide (JumpStats of images and Chamfer) without / with
  shapeflow          ShapeFlowTraining   the baseline's training (None: not trained)
  shape_to_shape     ShapeToShape        table 1: a ShapeToShapeRow per method (EMD, KID [ci], FD)
  lambda_sweep       LambdaSweep         experiment 6: a LambdaRow per lambda
  control            Control             ``control="warp"``: WarpControl, the warped sibling's numbers

Left as JSON (``dict``): ``config`` and ``shapeflow.config`` (``EvalConfig``'s and
``ShapeFlowConfig``'s fields as ``dataclasses.asdict`` gives them: declared once, by those
dataclasses) and ``control.warp.warp`` (``generators.warp.warp_generator``'s arguments, ``run.WARP``);
``seconds`` is a ``dict[str, float]`` (experiment -> seconds).

Beyond ``Record``: a result's float may be NaN where there was nothing to measure (the mean of
no switches), in the fields a record names in ``NAN``; a field without a default that is None
is written as null (``fd`` where no FD is defined), one with a default is left out (an
experiment that did not run); a field whose JSON key is a Python keyword (``with``,
``lambda``) is declared as ``with_`` and named in ``KEYS``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from shapespace.evaluation.result_base import Result
from shapespace.space.storage.summary import GeodesicsSummary, PhiSummary
from shapespace.store.files import read_json

__all__ = ["BlendRatio", "BlendSide", "ChordDiagnosis", "Control", "EnergyTotals", "Evaluation", "JumpStats",
           "KidDifference", "KidSettings", "LambdaRow", "LambdaSweep", "LocalSmoothness", "MethodSmoothness",
           "RemapSpaces", "Remapping", "ShapeFlowTraining", "ShapeToShape", "ShapeToShapeRow", "SmoothnessDiagnosis",
           "SwitchBlend", "SwitchJumps", "TStar", "VariantEnergy", "WarpControl"]

# -- 1. local smoothness (table 2) ---------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class MethodSmoothness(Result):
    """One method's path energies: mean, max and the mean ratios to Z-linear and its own chord."""

    WHAT = "local smoothness of a method"
    mean: float
    max: float
    mean_ratio_to_linear: float
    mean_ratio_to_own_chord: float


@dataclass(frozen=True, kw_only=True)
class ChordDiagnosis(Result):
    """Ratio to the own chord = (length ratio)^2 x (speed factor / the chord's speed factor)."""

    WHAT = "chord diagnosis"
    length_ratio_squared: float
    speed_factor: float
    chord_speed_factor: float


@dataclass(frozen=True, kw_only=True)
class VariantEnergy(Result):
    """A variant of ours on the same paths: its mean energy and its mean ratio to ours."""

    WHAT = "variant energy"
    mean: float
    mean_ratio_to_ours: float


@dataclass(frozen=True, kw_only=True)
class SmoothnessDiagnosis(Result):
    """Why a straight 2D path costs more than its chord (the 2D methods), and the variants of
    ours (None: not measured; ``ours_unremapped`` needs the space without remapping)."""

    WHAT = "smoothness diagnosis"
    ours: ChordDiagnosis
    harmonic: ChordDiagnosis
    barycentric: ChordDiagnosis
    ours_decoded: VariantEnergy | None = None
    ours_fine_path: VariantEnergy | None = None
    barycentric_decoded: VariantEnergy | None = None
    ours_unremapped: VariantEnergy | None = None
    extra: dict[str, Any] | None = None


@dataclass(frozen=True, kw_only=True)
class LocalSmoothness(Result):
    """Experiment 1 (``experiments.local_smoothness``): a row per method (``part(name)``)."""

    WHAT = "local smoothness"
    ours: MethodSmoothness
    harmonic: MethodSmoothness
    barycentric: MethodSmoothness
    z_linear: MethodSmoothness
    z_opt: MethodSmoothness
    paths: int
    path_nodes: int
    z_opt_nodes: int
    ours_below_linear: float
    ours_below_opt: float
    diagnosis: SmoothnessDiagnosis | None = None
    extra: dict[str, Any] | None = None

    def method(self, name: str) -> MethodSmoothness:
        """The row of method ``name`` ("ours", "harmonic", "barycentric", "z_linear", "z_opt")."""
        r = self.part(name)
        if not isinstance(r, MethodSmoothness):
            raise KeyError(name)
        return r


# -- 2. energy over the space (figure 7) --------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class EnergyTotals(Result):
    """Experiment 2 (``experiments.energy_totals``): the harmonic extension's None without the
    nodal maps."""

    WHAT = "energy totals"
    phi: float
    barycentric: float
    ratio: float  # Phi / barycentric
    harmonic: float | None = None
    phi_over_harmonic: float | None = None
    harmonic_over_barycentric: float | None = None
    extra: dict[str, Any] | None = None


# -- 3. remapping (table 3) and the switch blend ------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SwitchJumps(Result):
    """``experiments.switch_jumps``: the Chamfer distance at every switch of the walks (mean and
    max NaN where no walk switched)."""

    WHAT = "switch jumps"
    NAN = frozenset({"mean", "max"})
    mean: float
    max: float
    switches: int
    walks: int
    distances: tuple[float, ...]


@dataclass(frozen=True, kw_only=True)
class RemapSpaces(Result):
    WHAT = "remapping spaces"
    KEYS = {"with_": "with"}
    with_: str
    without: str


@dataclass(frozen=True, kw_only=True)
class TStar(Result):
    """The switch points of the space with remapping: mean t*, how many at an end of the range."""

    WHAT = "switch points"
    mean: float
    at_range_end: int
    edges: int


@dataclass(frozen=True, kw_only=True)
class Remapping(Result):
    """Experiment 3 (``experiments.remapping``); ``switches_lower_with`` None where the two
    spaces' walks did not switch as often or not at all."""

    WHAT = "remapping"
    KEYS = {"with_": "with"}
    with_: SwitchJumps
    without: SwitchJumps
    spaces: RemapSpaces
    switches_lower_with: float | None
    t_star: TStar
    extra: dict[str, Any] | None = None


@dataclass(frozen=True, kw_only=True)
class JumpStats(Result):
    """One measure (image or Chamfer) of the switch blend: NaN where nothing was measured;
    ``predicted`` (the blended side only) what the dissolve alone gives."""

    WHAT = "jump statistics"
    NAN = frozenset({"mean", "max", "motion", "predicted"})
    mean: float
    max: float
    jumps: tuple[float, ...]
    motion: float
    predicted: float | None = None


@dataclass(frozen=True, kw_only=True)
class BlendSide(Result):
    WHAT = "switch blend side"
    blend_frames: int
    switches: int
    image: JumpStats
    chamfer: JumpStats


@dataclass(frozen=True, kw_only=True)
class BlendRatio(Result):
    """The mean jump with the blend over the one without (NaN where there was none without)."""

    WHAT = "switch blend ratio"
    NAN = frozenset({"image", "chamfer"})
    image: float
    chamfer: float


@dataclass(frozen=True, kw_only=True)
class SwitchBlend(Result):
    """Experiment 3b (``switch_blend.switch_blend``)."""

    WHAT = "switch blend"
    KEYS = {"with_": "with"}
    without: BlendSide
    with_: BlendSide
    ratio: BlendRatio
    walks: int
    steps: int
    size: tuple[int, ...]
    extra: dict[str, Any] | None = None


# -- 4. shape to shape (table 1) ----------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ShapeFlowTraining(Result):
    """The ShapeFlow baseline's training (``shapeflow.train_shapeflow``'s info) and its cache."""

    WHAT = "shapeflow training"
    path: str
    steps: int
    resumed_at: int
    seconds: float
    loss_start: float | None
    loss_end: float | None
    config: dict  # ShapeFlowConfig's fields
    extra: dict[str, Any] | None = None


@dataclass(frozen=True, kw_only=True)
class KidDifference(Result):
    """A method's KID minus ours, its 95% interval and whether that excludes 0."""

    WHAT = "KID difference"
    value: float
    ci: tuple[float, ...]
    excludes_zero: bool


@dataclass(frozen=True, kw_only=True)
class ShapeToShapeRow(Result):
    """One row of table 1: EMD at t = 1, coverage, KID [95%] and FD [95%] (None: undefined)."""

    WHAT = "shape-to-shape row"
    emd_mean: float
    emd_max: float
    coverage: float
    kid: float
    kid_ci: tuple[float, ...]
    fd: float | None
    fd_ci: tuple[float, ...] | None
    kid_minus_ours: KidDifference | None = None  # None: ours itself


@dataclass(frozen=True, kw_only=True)
class KidSettings(Result):
    """``distribution.kid_table``'s settings: resamples, FD's axes (None: no FD), kernel scale."""

    WHAT = "KID settings"
    resamples: int
    fd_dim: int | None
    fd_defined: bool
    kernel_scale: float
    folds: int


@dataclass(frozen=True, kw_only=True)
class ShapeToShape(Result):
    """Experiment 4 (``shape_to_shape.shape_to_shape``): a row per method of ``methods``
    (``row(name)``; ``shapeflow`` None when it was not trained)."""

    WHAT = "shape to shape"
    pairs: tuple[tuple[int, ...], ...]
    folds: tuple[tuple[int, ...], ...]
    shapes_scored: int
    reference: tuple[int, ...]
    feature_dim: int
    distribution: KidSettings
    methods: tuple[str, ...]
    source: ShapeToShapeRow
    ours: ShapeToShapeRow
    z_linear: ShapeToShapeRow
    generator_meshed: ShapeToShapeRow
    shapeflow: ShapeToShapeRow | None = None
    generator_target: ShapeToShapeRow
    extra: dict[str, Any] | None = None

    def row(self, name: str) -> ShapeToShapeRow:
        """The row of method ``name`` (one of ``methods``)."""
        r = self.part(name)
        if not isinstance(r, ShapeToShapeRow):
            raise KeyError(name)
        return r

    def rows(self) -> dict[str, ShapeToShapeRow]:
        """Method -> its row, in the order of ``methods`` (those this version has a row for)."""
        known = {f.name for f in fields(self)}
        return {k: getattr(self, k) for k in self.methods
                if k in known and isinstance(getattr(self, k), ShapeToShapeRow)}


# -- 6. the flow's smoothing lambda -------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class LambdaRow(Result):
    """One lambda of the sweep (the switch jumps NaN where no walk switched)."""

    WHAT = "lambda sweep row"
    KEYS = {"lambda_": "lambda"}
    NAN = frozenset({"switch_mean", "switch_max"})
    lambda_: float  # the working frame's
    lambda_spgan: float
    is_space_default: bool
    switch_mean: float
    switch_max: float
    switches: int
    emd_mean: float
    chamfer_left: float


@dataclass(frozen=True, kw_only=True)
class LambdaSweep(Result):
    """Experiment 6 (``experiments.lambda_sweep``)."""

    WHAT = "lambda sweep"
    r2: float
    frame: str
    pairs: tuple[tuple[int, ...], ...]
    walks: int
    rows: tuple[LambdaRow, ...]
    extra: dict[str, Any] | None = None


# -- the control, and the whole -----------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class WarpControl(Result):
    """The same landmarks under a warped generator G o f: its space, the warp's arguments, its
    Phi and geodesics, local smoothness and energies."""

    WHAT = "warp control"
    space: str
    warp: dict  # generators.warp.warp_generator's arguments
    phi: PhiSummary
    geodesics: GeodesicsSummary
    local_smoothness: LocalSmoothness
    energy: EnergyTotals
    extra: dict[str, Any] | None = None


@dataclass(frozen=True, kw_only=True)
class Control(Result):
    WHAT = "control"
    warp: WarpControl | None = None
    extra: dict[str, Any] | None = None


@dataclass(frozen=True, kw_only=True)
class Evaluation(Result):
    """Everything ``evaluate`` measured on a space (metrics.json); None: the experiment did not
    run (ShapeFlow not trained, no control) or the file is older than it."""

    WHAT = "metrics"
    space: str
    landmarks: int
    config: dict  # EvalConfig's fields, as ``dataclasses.asdict`` gives them
    phi: PhiSummary
    geodesics: GeodesicsSummary
    local_smoothness: LocalSmoothness
    energy: EnergyTotals
    remapping: Remapping
    switch_blend: SwitchBlend | None = None
    shapeflow: ShapeFlowTraining | None = None
    shape_to_shape: ShapeToShape
    lambda_sweep: LambdaSweep | None = None
    control: Control | None = None
    seconds: dict[str, float]  # experiment -> seconds
    extra: dict[str, Any] | None = None

    @classmethod
    def read(cls, path: str | Path) -> Evaluation:
        """metrics.json at ``path`` (InputError naming it: unreadable, not JSON, or a field wrong)."""
        return cls.from_dict(read_json(path, "metrics file"), path)

    @property
    def warp(self) -> WarpControl | None:
        """The warp control (None: not run)."""
        return self.control.warp if self.control is not None else None
