"""The exploration space: a built ``.space`` loaded for queries, deformations and walks.

Inference needs no generator: the cloud at a point x of the space is the barycentric
interpolation of the cached node clouds of the FEM element containing x (supplement A.6), and
the mesh shown is that of the nearest landmark (its Voronoi cell; with remapped edges the cell
boundaries are the switch points).

Shapes: n landmarks, V FEM nodes, N generator points, S latent shape, P query points,
T+1 frames.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh

from shapespace.deform.flow import FlowConfig, advect
from shapespace.deform.paths import WALK_STEPS, Deformation, WalkSegment, walk_clouds
from shapespace.errors import InputError
from shapespace.generators.base import Generator
from shapespace.mapping.dirichlet import cloud_energy
from shapespace.mapping.fem import FEMesh
from shapespace.meshes import Mesh
from shapespace.render import html_figure, png_bytes, space_map
from shapespace.space.build import build_space, derive_space, space_dir
from shapespace.space.config import SpaceConfig
from shapespace.space.locate import Location, locate_mesh
from shapespace.space.storage.checks import check_arrays
from shapespace.space.storage.directory import SpaceDir
from shapespace.space.storage.inputs import parse_point
from shapespace.space.storage.manifest import GeneratorRecord, Manifest, UpdateRecord
from shapespace.space.storage.summary import SpaceSummary
from shapespace.store.records import Record
from shapespace.store.stages import StageResult, StageRun

log = logging.getLogger(__name__)

#: side in pixels of the map a notebook shows for a space (``Space._repr_png_``)
MAP_REPR_SIZE = 384
#: the longest flow step bringing a landmark's mesh to a point (``Space.mesh_at``), of the
#: diameter: the explorer's step (``SessionConfig.step``), without its cap for interactivity;
#: the step of a walk across the whole diameter in the default number of steps
MESH_AT_STEP = 1.0 / WALK_STEPS


def resample_path(points: np.ndarray, steps: int) -> np.ndarray:
    """A 2D polyline (P, 2) -> (steps+1, 2) points evenly spaced by arc length."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
        raise InputError("path", f"need 2D points (P, 2), got shape {p.shape}")
    if steps < 1:
        raise InputError("steps", "must be at least 1")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(p[:1], steps + 1, axis=0)
    u = np.linspace(0, s[-1], steps + 1)
    return np.column_stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])])


@dataclass
class Space:
    """A built exploration space.

    names (n,); meshes (n,) ``Mesh`` in the working frame; positions (n, 2); triangles (T, 3);
    edges (E, 2); latents (n, *S); edge_nodes (E, K+1, *S) the (remapped) edge polylines;
    fem; phi (V, *S) nodal latents; clouds (V, N, 3) G at the nodes; config (the settings it
    was built with); manifest (``space.manifest.Manifest``: its generator, landmarks, stage
    records and summaries, history); directory (the only code that knows its files).
    """

    names: list[str]
    meshes: list[Mesh]
    positions: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    latents: torch.Tensor
    edge_nodes: torch.Tensor
    fem: FEMesh
    phi: torch.Tensor
    clouds: torch.Tensor
    config: SpaceConfig
    manifest: Manifest
    directory: SpaceDir | None = None

    # -- building and loading -------------------------------------------------------------------

    @classmethod
    def build(cls, meshes: list[Mesh], generator: Generator, out: str | Path, config: SpaceConfig | None = None,
              generator_id: str | None = None, progress: bool = True, provenance: dict | None = None,
              executor=None, starts=None) -> Space:
        """Build (or resume, or update) the space of ``meshes`` under ``generator`` in ``out``
        (``executor``, ``starts``: see ``build_space``)."""
        build_space(meshes, generator, out, config, generator_id, progress, provenance, executor=executor,
                    starts=starts)
        return cls.load(out)

    @classmethod
    def load(cls, path: str | Path) -> Space:
        """The space at ``path``, checked completely: its manifest (``SpaceDir.read_manifest``;
        an older version is read as today's), every stage finished, up to date and its file the
        one recorded, every array against the manifest; InputError naming what is wrong."""
        d = space_dir(path)
        if d.update_pending():  # an add or remove was killed while committing: finish it
            with d.lock():
                d.finish_update()
        man = d.read_manifest()
        d.check_finished(man)
        arrays = {s: d.arrays(s) for s in ("meshes", "projection", "embedding", "switch", "fem", "phi", "cache")}
        check_arrays(man, d, arrays)
        emb, fem = arrays["embedding"], FEMesh.from_arrays(arrays["fem"])
        return cls(man.names, d.meshes(man.landmarks, arrays["meshes"]), emb["positions"],
                   emb["triangles"], emb["edges"], torch.from_numpy(arrays["projection"]["latents"]),
                   torch.from_numpy(arrays["switch"]["nodes"]), fem, torch.from_numpy(arrays["phi"]["latents"]),
                   torch.from_numpy(arrays["cache"]["clouds"]), man.space_config(str(d.manifest_path)), man, d)

    def derive(self, generator: Generator, out: str | Path, config: SpaceConfig, keep: tuple[str, ...],
               runs: dict[str, Callable[[StageRun], StageResult]] | None = None, generator_id: str | None = None,
               progress: bool = True) -> Space:
        """A sibling of this space in ``out``: its landmarks under ``generator`` and ``config``,
        the stages ``keep`` copied, the rest computed (``runs``: functions replacing some
        stages'), under ``out``'s lock as a build (``space.build.derive_space``)."""
        if self.directory is None:
            raise InputError("space", "this space was not loaded from a directory")
        derive_space(self.directory, self.manifest, self.meshes, generator, out, config, keep, runs, generator_id,
                     progress)
        return Space.load(out)

    @property
    def path(self) -> Path | None:
        return self.directory.path if self.directory is not None else None

    @property
    def flow(self) -> FlowConfig:
        """The flow the space shows its deformations with (and computed its switch points with)."""
        return self.config.flow

    # -- stored results other than the ones loaded above ---------------------------------------

    def geodesics(self) -> dict[str, np.ndarray]:
        """The edges' geodesics before remapping: nodes (E, K+1, *S), energy and linear_energy (E,)."""
        return self.arrays("geodesics")

    def switch_points(self) -> dict[str, np.ndarray]:
        """t_star (E,) where each edge's shown mesh switches (0.5 without remapping), nodes."""
        return self.arrays("switch")

    def energy_density(self) -> dict[str, np.ndarray]:
        """Per-element Dirichlet energy density (n_elements,) of G(Phi) ("phi") and of the
        barycentric-latent baseline ("baseline"), those the cache stored."""
        c = self.arrays("cache")
        return {k: c[f] for k, f in (("phi", "density"), ("baseline", "baseline_density")) if f in c}

    def baseline_latents(self) -> torch.Tensor:
        """(V, *S) the barycentric-latent baseline at the FEM nodes."""
        return torch.from_numpy(self.arrays("phi")["baseline"])

    def arrays(self, stage: str) -> dict[str, np.ndarray]:
        """Every array a stage stored, by stage name (``space.build``'s table says what each holds)."""
        if self.directory is None:
            raise InputError("space", "this space was not loaded from a directory")
        return self.directory.arrays(stage)

    # -- queries --------------------------------------------------------------------------------

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.positions.min(axis=0), self.positions.max(axis=0)

    def landmark(self, key: str | int) -> int:
        """Index of a landmark given by name, file name or index."""
        if isinstance(key, (int, np.integer)) or (isinstance(key, str) and key.isascii() and key.isdigit()):
            i = int(key)
            if 0 <= i < len(self.names):
                return i
        for i, (n, m) in enumerate(zip(self.names, self.meshes)):
            if str(key) in (n, Path(m.source).name, m.source):
                return i
        raise InputError(str(key), f"no such landmark (have {', '.join(self.names)})")

    def resolve(self, key) -> tuple[np.ndarray, int | None]:
        """A target given as a landmark (name, file name, index) or a point ("x,y" or (2,)) ->
        its 2D point (2,) inside the space, and the landmark index (None for a point)."""
        if isinstance(key, str) and "," in key:
            p = parse_point(key)
            if p is None and key not in self.names:
                raise InputError(key, "expected a 2D point as x,y or a landmark name")
            key = key if p is None else p
        if isinstance(key, (str, int, np.integer)):
            k = self.landmark(key)
            return self.positions[k].copy(), k
        p = np.asarray(key, dtype=np.float64).reshape(-1)
        if p.shape != (2,) or not np.isfinite(p).all():
            raise InputError(str(key), "a point must be two finite coordinates x,y")
        self.fem.locate(p[None])  # outside the space: InputError
        return p, None

    def point(self, key) -> np.ndarray:
        """A 2D point (2,) from 'x,y', a (2,) array or a landmark name/index."""
        return self.resolve(key)[0]

    def clouds_at(self, x, clamp: bool = False) -> torch.Tensor:
        """(P, 2) points -> (P, N, 3) generated clouds (barycentric in the FEM element)."""
        return self.fem.interpolate(self.clouds, np.atleast_2d(x), clamp)

    def latents_at(self, x, clamp: bool = False) -> torch.Tensor:
        """(P, 2) points -> (P, *S) latents Phi(x)."""
        return self.fem.interpolate(self.phi, np.atleast_2d(x), clamp)

    def segment_clouds(self, a: np.ndarray, b: np.ndarray, step: float, max_steps: int | None = None) -> torch.Tensor:
        """Clouds (L+1, N, 3) along the straight 2D segment a -> b (2,), in steps of at most
        ``step`` (capped at ``max_steps``: longer steps then), clamped into the space. The one
        lead-in of the package: walks, the explorer and exports bring a landmark's mesh to a
        point along such a segment from the landmark."""
        n = max(1, int(np.ceil(np.linalg.norm(np.asarray(b) - np.asarray(a)) / max(step, 1e-12))))
        if max_steps is not None:
            n = min(n, max(1, int(max_steps)))
        return self.clouds_at(resample_path(np.stack([a, b]), n), clamp=True)

    @property
    def diameter(self) -> float:
        """The longest side of the landmarks' 2D bounding box (1 for a degenerate layout): the
        unit of the explorer's steps and blend band."""
        return float(np.ptp(self.positions, axis=0).max()) or 1.0

    def nearest_landmark(self, x) -> np.ndarray:
        """(P, 2) -> (P,) the landmark whose Voronoi cell contains each point."""
        x = np.atleast_2d(x)
        return ((x[:, None, :] - self.positions[None]) ** 2).sum(-1).argmin(axis=1)

    def locate(self, mesh: Mesh, generator: Generator | None = None) -> Location:
        """Where ``mesh`` (working frame) sits in the space: its point (2,), the landmark whose
        cell holds it and how well the space fits it there (``space.locate``; with the
        space's generator, also its own projection's fit)."""
        return locate_mesh(self, mesh, generator)

    def energy(self) -> float:
        """The Dirichlet energy of G(Phi) over the space (from the cached node clouds)."""
        return float((cloud_energy(self.fem, self.clouds.numpy()) * self.fem.area).sum())

    def mesh_at(self, x) -> tuple[int, np.ndarray]:
        """The mesh the space shows at ``x`` (a landmark, "x,y" or a point (2,); outside the
        space: InputError): (k, vertices (V_k, 3) float64, working frame), k the landmark whose
        Voronoi cell holds x, its mesh brought from its own position to x along the straight
        segment (``segment_clouds``, steps of at most ``MESH_AT_STEP`` of the diameter), as the
        explorer shows it after a switch. At a landmark: its own mesh, unchanged."""
        p, k = self.resolve(x)
        if k is None:
            k = int(self.nearest_landmark(p)[0])
        m = self.meshes[k]
        if np.array_equal(p, self.positions[k]):  # no flow at all, not a zero-length one
            return k, m.vertices.copy()
        lead = self.segment_clouds(self.positions[k], p, MESH_AT_STEP * self.diameter)
        v = advect(m.vertices, lead, self.flow, return_frames=False, faces=m.faces, rest=m.vertices)
        return k, v.detach().cpu().numpy().astype(np.float64)

    def to_trimesh(self, x) -> trimesh.Trimesh:
        """The mesh shown at ``x`` (see ``mesh_at``) as a ``trimesh.Trimesh`` in its landmark
        file's own frame: vertices (V_k, 3), faces (F_k, 3) of landmark k's mesh, not processed
        (``process=False``: vertex i is vertex i of the landmark's mesh)."""
        k, v = self.mesh_at(x)
        m = self.meshes[k]
        return trimesh.Trimesh(vertices=m.normalization.invert(v), faces=m.faces, process=False)

    # -- notebooks ------------------------------------------------------------------------------

    def _repr_png_(self) -> bytes | None:
        """Jupyter's picture of a space: its map (``render.space_map``), ``MAP_REPR_SIZE``
        pixels square, as PNG; None (the text repr) if it cannot be drawn, since an exception
        in a repr would hide the object from the user."""
        try:
            return png_bytes(space_map(self, size=MAP_REPR_SIZE))
        except Exception:  # noqa: BLE001 - a repr never raises; the log says why
            log.debug("no picture of the space", exc_info=True)
            return None

    def _repr_html_(self) -> str | None:
        """Jupyter's card: where the space is, its landmarks and generator, and the map (drawn
        again rather than kept: it takes a few tens of milliseconds, and a kept one could
        outlive an edit of the landmarks)."""
        try:
            lo, hi = self.bounds
            more = len(self.names) - 12  # a long list of names would push the map out of view
            names = ", ".join(self.names[:12]) + (f", ... ({more} more)" if more > 0 else "")
            rows = [("path", self.path), ("landmarks", f"{len(self.names)}: {names}"),
                    ("generator", self.manifest.generator.id),
                    ("FEM", f"{self.fem.n_nodes} nodes, {len(self.fem.elements)} elements"),
                    ("bounds", f"x {lo[0]:.3f}..{hi[0]:.3f}, y {lo[1]:.3f}..{hi[1]:.3f}")]
            return html_figure("Space", rows, self._repr_png_())
        except Exception:  # noqa: BLE001 - as in _repr_png_
            log.debug("no HTML card of the space", exc_info=True)
            return None

    # -- deformations ---------------------------------------------------------------------------

    def deform(self, source: str | int, target, steps: int = WALK_STEPS, flow: FlowConfig | None = None) -> Deformation:
        """Shape to shape: the source landmark's mesh along the straight 2D path to ``target``
        (a landmark, "x,y" or a point (2,)), without switching meshes. Frames (steps+1, V, 3)."""
        s = self.landmark(source)
        b, _ = self.resolve(target)
        x = resample_path(np.stack([self.positions[s], b]), steps)
        clouds = self.clouds_at(x)
        m = self.meshes[s]
        frames = advect(m.vertices, clouds, flow or self.flow, faces=m.faces)
        return Deformation(frames.float(), self.meshes[s].faces, clouds, self.meshes[s], points=x)

    def walk(self, points, steps: int = WALK_STEPS, flow: FlowConfig | None = None, blend: int = 0) -> list[WalkSegment]:
        """A free-form walk along the 2D polyline ``points`` (P, 2), resampled to ``steps`` + 1
        points by arc length; the mesh shown switches at Voronoi boundaries, each landmark's
        mesh being brought to the walk by a lead-in from its landmark (``segment_clouds``).
        ``blend``: frames of the cross-fade around each switch (``deform.blend_layers``)."""
        x = resample_path(np.asarray(points, dtype=np.float64), steps)
        clouds = self.clouds_at(x)  # InputError if any point is outside the space
        step = max(np.linalg.norm(np.diff(x, axis=0), axis=1).mean(), 1e-6)

        def lead(k: int, s: int) -> torch.Tensor:
            return self.segment_clouds(self.positions[k], x[s], step)

        return walk_clouds(self.meshes, clouds, self.nearest_landmark(x), lead, flow or self.flow, blend=blend)

    def info(self) -> SpaceInfo:
        """What the space is (``shapespace info``; ``to_dict()``: what ``info --json`` prints)."""
        m = self.manifest
        return SpaceInfo(str(self.path), len(self.names), tuple(self.names), m.generator, int(len(self.triangles)),
                         int(len(self.edges)), self.fem.n_nodes, int(len(self.fem.elements)),
                         tuple(tuple(float(v) for v in b) for b in self.bounds), m.summary, m.seconds(),
                         tuple(m.history))


@dataclass(frozen=True)
class SpaceInfo(Record):
    """A space at a glance: where it is, its landmarks, generator, sizes, 2D bounds ((lo, hi)
    of x and y), what each stage summarised, the seconds each took, and its updates."""

    WHAT = "space info"
    path: str
    landmarks: int
    names: tuple[str, ...]
    generator: GeneratorRecord
    triangles: int
    edges: int
    fem_nodes: int
    fem_elements: int
    bounds: tuple[tuple[float, ...], ...]
    summary: SpaceSummary
    stage_seconds: dict[str, float | None]
    history: tuple[UpdateRecord, ...] = ()


__all__ = ["Space", "SpaceInfo", "resample_path"]
