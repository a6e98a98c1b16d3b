"""Deformations along latent paths and walks that switch meshes (paper sections 5.1, 6).

A latent path (K+1, *S) is decoded into corresponding clouds and the mesh is advected along
them (``flow.advect``). A walk shows, at each frame, the mesh of the nearest landmark; when it
changes, the new landmark's own mesh is brought to the walk by a lead-in (clouds from its own
shape to the walk's) and then follows the walk.

Vocabulary used across the package: a *latent path* is a polyline in latent space; *points*
are positions in the 2D space; a *walk* is a deformation whose shown mesh switches between
landmarks (``walk_clouds``: given its clouds; ``walk_latent_path``: along a latent path).

Shapes: V mesh vertices, N cloud points, T steps, K+1 latent nodes, S the latent shape.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from shapespace.deform.flow import FlowConfig, advect, flow_for
from shapespace.errors import InputError
from shapespace.generators.base import Generator, decode
from shapespace.landmarks.geodesics import GeodesicConfig, linear_path, optimize_geodesics, resample_polyline
from shapespace.landmarks.projection import ProjectionConfig, project
from shapespace.meshes import Mesh
from shapespace.render import Camera, filmstrip, fit_camera, html_figure, png_bytes, render_mesh

log = logging.getLogger(__name__)

#: flow steps of a deformation or a walk by default (the one place this default is written:
#: ``options.RunOptions.steps`` declares it for the command line and the explorer, whose page
#: gets it from the server)
WALK_STEPS = 180

#: frames the notebook's filmstrip of a deformation shows, and each tile's side in pixels
FILM_FRAMES = 6
FILM_TILE = 160


def path_clouds(generator: Generator, nodes: torch.Tensor, steps: int, chunk: int = 32) -> torch.Tensor:
    """Decode a latent polyline (K+1, *latent_shape), resampled to ``steps`` + 1 evenly spaced
    parameter values, into corresponding clouds (steps+1, N, 3)."""
    z = resample_polyline(nodes[None], steps + 1)[0]
    with torch.no_grad():
        return decode(generator, z, chunk).cpu()


@dataclass
class Deformation:
    """A mesh deformed along corresponding clouds: frames (T+1, V, 3) in the working frame,
    faces (F, 3), clouds (T+1, N, 3), the mesh; and where the clouds came from:
    ``latent_path`` (K+1, *S) nodes of a latent path, or ``points`` (T+1, 2) the 2D points of a
    path through a space (one frame each)."""

    frames: torch.Tensor
    faces: np.ndarray
    clouds: torch.Tensor
    mesh: Mesh
    latent_path: torch.Tensor | None = None
    points: np.ndarray | None = None

    def original_frames(self) -> np.ndarray:
        """(T+1, V, 3) frames in the mesh file's own coordinate frame."""
        return np.stack([self.mesh.normalization.invert(f.numpy()) for f in self.frames])

    def to_trimesh(self, t: int = -1) -> trimesh.Trimesh:
        """Frame ``t`` (negative counts from the end) as a ``trimesh.Trimesh`` in the mesh file's
        own frame: vertices (V, 3), faces (F, 3). Not processed (``process=False``), so vertex i
        is still vertex i of the mesh and of every other frame."""
        n = len(self.frames)
        if not isinstance(t, (int, np.integer)) or not -n <= int(t) < n:
            raise InputError("frame", f"index {t!r} out of range {-n}..{n - 1}")
        v = self.mesh.normalization.invert(self.frames[int(t)].detach().cpu().numpy().astype(np.float64))
        return trimesh.Trimesh(vertices=v, faces=np.asarray(self.faces), process=False)

    def filmstrip(self, n: int = FILM_FRAMES, camera: Camera | None = None, tile: int = FILM_TILE) -> np.ndarray:
        """``n`` frames evenly spaced from the first to the last (fewer if there are fewer frames),
        rendered in the working frame, ``tile`` pixels square, captioned with their t in [0, 1]:
        an (H, W, 3) uint8 image, W = k * tile + (k + 1) * 4 for k tiles. One camera for all
        (default: framing every shown frame), so the motion shows instead of being refitted away."""
        last = len(self.frames) - 1
        pick = np.unique(np.linspace(0, last, max(1, int(n))).round().astype(int))
        frames = self.frames[torch.from_numpy(pick)].detach().cpu().numpy()
        cam = camera if camera is not None else fit_camera(frames.reshape(-1, 3), size=(tile, tile))
        tiles = [render_mesh(f, self.faces, camera=cam, size=(tile, tile)) for f in frames]
        return filmstrip(tiles, [f"t={t / max(last, 1):.2f}" for t in pick])

    def _repr_png_(self) -> bytes | None:
        """Jupyter's picture of a deformation: ``filmstrip()`` as PNG; None (the text repr) if it
        cannot be drawn, since an exception in a repr would hide the object from the user."""
        # IPython asks for every representation at each display (PNG, then HTML, which embeds
        # it): the strip is drawn once and kept while the frames are the same tensor, unchanged
        cached = getattr(self, "_png", None)  # (frames, their version, faces, PNG)
        if (cached is not None and cached[0] is self.frames and cached[1] == self.frames._version
                and cached[2] is self.faces):
            return cached[3]
        try:
            png = png_bytes(self.filmstrip())
        except Exception:  # noqa: BLE001 - a repr never raises; the log says why
            log.debug("no picture of the deformation", exc_info=True)
            return None
        self._png = (self.frames, self.frames._version, self.faces, png)
        return png

    def _repr_html_(self) -> str | None:
        """Jupyter's card: what was deformed, along what, and the filmstrip."""
        try:
            source = ("latent path" if self.latent_path is not None
                      else "2D path" if self.points is not None else "clouds")
            rows = [("mesh", self.mesh.name), ("frames", len(self.frames)),
                    ("vertices / faces", f"{self.frames.shape[1]} / {len(self.faces)}"), ("along", source)]
            if self.points is not None:
                a, b = np.asarray(self.points)[[0, -1]]
                rows.append(("from -> to", f"({a[0]:.3f}, {a[1]:.3f}) -> ({b[0]:.3f}, {b[1]:.3f})"))
            return html_figure("Deformation", rows, self._repr_png_())
        except Exception:  # noqa: BLE001 - as in _repr_png_
            log.debug("no HTML card of the deformation", exc_info=True)
            return None


def deform_between(mesh_a: Mesh, mesh_b: Mesh, generator: Generator, steps: int = WALK_STEPS,
                   flow: FlowConfig | None = None, projection: ProjectionConfig | None = None,
                   geodesic: GeodesicConfig | None = None, progress: bool = True) -> Deformation:
    """Deform ``mesh_a`` towards ``mesh_b`` (``Mesh`` objects, working frame) along the latent
    geodesic between their projections; frame 0 is mesh_a as loaded."""
    for p in generator.parameters():
        p.requires_grad_(False)
    res = project(generator, [(mesh_a.vertices, mesh_a.faces), (mesh_b.vertices, mesh_b.faces)], projection,
                  progress=progress)
    z = res.latents.to(generator.device)
    geo = optimize_geodesics(generator, z[:1], z[1:], geodesic, progress=progress)
    latent_path = geo.nodes[0].cpu()
    clouds = path_clouds(generator, latent_path, steps)
    frames = advect(mesh_a.vertices, clouds, flow_for(generator, flow), progress=progress, faces=mesh_a.faces)
    return Deformation(frames.float(), mesh_a.faces, clouds, mesh_a, latent_path=latent_path)


@dataclass
class WalkSegment:
    """Frames start..stop-1 of a walk show landmark ``landmark``'s mesh: frames (n, V, 3).

    With a blend window (``walk_clouds(blend=...)``) the same mesh is also shown, fading, just
    outside its own frames: ``fade_in`` (a, V, 3) at frames start-a..start-1 and ``fade_out``
    (b, V, 3) at frames stop..stop+b-1 (None: no window on that side)."""

    landmark: int
    start: int
    stop: int
    frames: torch.Tensor
    fade_in: torch.Tensor | None = None
    fade_out: torch.Tensor | None = None


def _windows(runs: list[tuple[int, int, int]], blend: int) -> list[tuple[int, int]]:
    """(frames before, frames after) each switch of ``runs`` [(landmark, start, stop)] that the
    window of ``blend`` frames spans: half on each side, at most half of either run (so no frame
    ever shows more than two meshes)."""
    out = []
    for (_, a0, s), (_, _, b1) in zip(runs[:-1], runs[1:]):
        out.append((min(blend // 2, (s - a0) // 2), min(blend - blend // 2, (b1 - s) // 2)))
    return out


def walk_clouds(meshes: list[Mesh], clouds: torch.Tensor, nearest: np.ndarray,
                lead_in: Callable[[int, int], torch.Tensor], flow: FlowConfig | None = None,
                blend: int = 0) -> list[WalkSegment]:
    """The topology-aware walk through corresponding clouds (T+1, N, 3), frame t showing the mesh
    of landmark ``nearest[t]`` (T+1,). When the shown landmark changes at frame s to k, k's own
    mesh takes over, deformed to that point by integrating the flow along ``lead_in(k, s)``
    (L+1, N, 3), clouds from landmark k's own shape to clouds[s], and then along the walk.

    ``blend`` > 0: a cross-fade of about that many frames around every switch (``blend_layers``
    gives each frame's meshes and opacities): the incoming mesh is led in to the window's first
    frame and follows the walk from there, the outgoing one follows it to the window's end.
    """
    n = len(clouds)
    runs, start = [], 0
    for t in range(1, n + 1):
        if t == n or nearest[t] != nearest[start]:
            runs.append((int(nearest[start]), start, t))
            start = t
    win = _windows(runs, max(0, int(blend)))
    segments = []
    for r, (k, start, stop) in enumerate(runs):
        pre = win[r - 1][0] if r > 0 else 0
        post = win[r][1] if r < len(win) else 0
        lo = start - pre
        # lead-in first, on its own: the walk's frames then start exactly at its end
        m = meshes[k]  # with FlowConfig.preserve_detail the mesh's own rest shape is kept
        v0 = advect(m.vertices, lead_in(k, lo), flow, return_frames=False, faces=m.faces, rest=m.vertices)
        # one advection over the whole span: the fading frames continue the same flow
        frames = advect(v0, clouds[lo:stop + post], flow, faces=m.faces, rest=m.vertices).float()
        body = stop - start
        segments.append(WalkSegment(k, start, stop, frames[pre:pre + body],
                                    fade_in=frames[:pre] if pre else None,
                                    fade_out=frames[pre + body:] if post else None))
    return segments


#: one mesh shown at a frame: (index of its segment, vertices (V, 3), opacity in (0, 1])
Layer = tuple[int, torch.Tensor, float]


def switch_window(outgoing: WalkSegment, incoming: WalkSegment) -> tuple[int, int]:
    """(frames before, frames after) the switch from ``outgoing`` to ``incoming`` (the next
    segment) that its blend window spans: (0, 0) without a blend."""
    return (0 if incoming.fade_in is None else len(incoming.fade_in),
            0 if outgoing.fade_out is None else len(outgoing.fade_out))


def blend_layers(segments: list[WalkSegment]) -> list[list[Layer]]:
    """The meshes each frame of a walk shows, with their opacities (summing to 1): one layer
    outside blend windows; in a window of a frames before and b after a switch at s, the
    incoming mesh's opacity rises linearly, (t - (s - a) + 1) / (a + b + 1) at frame t, and the
    outgoing one's falls to match. Layers are ordered outgoing first."""
    n = segments[-1].stop if segments else 0
    layers: list[list[Layer]] = [[] for _ in range(n)]
    for i, s in enumerate(segments):
        for t in range(s.start, s.stop):
            layers[t].append((i, s.frames[t - s.start], 1.0))
    for i, (out, inc) in enumerate(zip(segments[:-1], segments[1:])):
        a, b = switch_window(out, inc)
        s = inc.start
        for t in range(s - a, s + b):
            alpha = (t - (s - a) + 1) / (a + b + 1)
            v_out = out.frames[t - out.start] if t < s else out.fade_out[t - s]
            v_in = inc.fade_in[t - (s - a)] if t < s else inc.frames[t - s]
            layers[t] = [(i, v_out, 1.0 - alpha), (i + 1, v_in, alpha)]
    return layers


def walk_latent_path(meshes: list[Mesh], landmark_latents: torch.Tensor, latent_path: torch.Tensor,
                     generator: Generator, flow: FlowConfig | None = None, lead_in: int = 60) -> list[WalkSegment]:
    """A walk along the latent path ``latent_path`` (T+1, *latent_shape), one frame per node.

    Each frame shows the mesh of the nearest landmark (dense-correspondence distance between
    G(path_t) and G(z_l): the Voronoi cell of the landmark in shape space); see ``walk_clouds``,
    with a straight latent lead-in of ``lead_in`` steps. meshes: ``Mesh`` per landmark (working
    frame); landmark_latents (L, *latent_shape).
    """
    pts = path_clouds(generator, latent_path, len(latent_path) - 1)  # the nodes themselves
    with torch.no_grad():
        lm = decode(generator, landmark_latents).cpu()
    # (T+1, L) mean distance between corresponding points
    d = torch.stack([(pts - lm[k]).norm(dim=-1).mean(-1) for k in range(len(lm))], dim=1)
    nearest = d.argmin(dim=1).numpy()

    def lead(k: int, s: int) -> torch.Tensor:
        a, b = landmark_latents[k:k + 1], latent_path[s:s + 1]
        return path_clouds(generator, linear_path(a, b.to(a.device, a.dtype), lead_in + 1)[0], lead_in)

    return walk_clouds(meshes, pts, nearest, lead, flow_for(generator, flow))


__all__ = ["Deformation", "Layer", "WalkSegment", "blend_layers", "deform_between", "path_clouds", "switch_window",
           "walk_clouds", "walk_latent_path"]
