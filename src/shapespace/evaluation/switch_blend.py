"""How visible a switch is, with and without the cross-fade (beyond the paper, issue "switches
without a pop").

Along random 2D walks, the shown mesh changes at every Voronoi boundary. A viewer sees the
change between two consecutive frames, so both measures compare consecutive frames around each
switch, the walk computed once without a blend and once with a window of ``blend`` frames:

- image: the mean absolute difference of the two frames' renderings (pixel values in 0..1; a
  blended frame is the dissolve of its meshes' renderings, weighted by their opacities);
- Chamfer: the opacity-weighted Chamfer distance between the two frames' surface samples (each
  mesh's samples weigh its opacity: for single meshes the squared Chamfer distance of
  ``geometry.chamfer_distance``). Samples are fixed surface points of each landmark mesh
  (barycentric), followed as it deforms, so a still mesh scores 0.

A switch's jump is the largest consecutive-frame difference from one frame before its window to
one after (without blend: across the switch frame). The median consecutive difference at frames
away from every switch is the walk's own motion, the scale a jump is read against.

A linear dissolve over a window of w frames spreads a jump J over w + 1 steps, so J / (w + 1)
per switch is what the blend gives by construction (``predicted``, from the unblended jump of
the same switch and the blended window). What the measurement adds is the difference: the
fading meshes keep moving, the incoming one is led in to an earlier frame, windows are clipped
by short runs; a blended jump well above its prediction says one of those shows.

Shapes: P samples per mesh, H x W images.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.deform.paths import Layer, WalkSegment, blend_layers, switch_window
from shapespace.geometry import chamfer_terms, surface_barycentrics
from shapespace.render import Camera
from shapespace.space import Space
from shapespace.space.export import render_layers, space_camera


def weighted_chamfer(x: torch.Tensor, wx: torch.Tensor, y: torch.Tensor, wy: torch.Tensor) -> float:
    """sum_i wx_i min_j |x_i - y_j|^2 + sum_j wy_j min_i |y_j - x_i|^2 for points x (N, 3), y (M,
    3) with weights wx (N,), wy (M,) each summing to 1."""
    a, b = chamfer_terms(x[None].float(), y[None].float())
    return float((a[0] * wx).sum() + (b[0] * wy).sum())


class _Samples:
    """Fixed surface samples of each landmark mesh, followed on its deformed copies."""

    def __init__(self, space: Space, n: int, seed: int = 0):
        self.space, self.n, self.seed, self.draws = space, n, seed, {}

    def of(self, layers: list[Layer], segments: list[WalkSegment]) -> tuple[torch.Tensor, torch.Tensor]:
        pts, w = [], []
        for i, v, a in layers:
            k = segments[i].landmark
            m = self.space.meshes[k]
            if k not in self.draws:
                self.draws[k] = surface_barycentrics(m.vertices, m.faces, self.n, self.seed + k)
            face, bary = self.draws[k]
            tri = v.double().numpy()[m.faces[face]]
            pts.append(torch.from_numpy(np.einsum("nk,nkd->nd", bary, tri)))
            w.append(torch.full((self.n,), a / self.n, dtype=torch.float64))
        return torch.cat(pts), torch.cat(w)


def _switch_frames(segments: list[WalkSegment]) -> list[int]:
    return [s.start for s in segments[1:]]


def _consecutive(space: Space, segments, layers, frames: list[int], camera: Camera, size, samples: _Samples,
                 cache: dict) -> tuple[dict[int, float], dict[int, float]]:
    """Image and Chamfer differences between frames t and t+1 for t in ``frames``."""
    def get(t):
        if t not in cache:
            cache[t] = (render_layers(space.meshes, segments, layers[t], camera, size).astype(np.float64) / 255.0,
                        samples.of(layers[t], segments))
        return cache[t]

    img, cd = {}, {}
    for t in frames:
        (ia, (xa, wa)), (ib, (xb, wb)) = get(t), get(t + 1)
        img[t] = float(np.abs(ia - ib).mean())
        cd[t] = weighted_chamfer(xa, wa.float(), xb, wb.float())
    return img, cd


def _walk_jumps(space: Space, segments: list[WalkSegment], camera: Camera, size, samples: _Samples,
                motion: list[int]) -> dict:
    layers = blend_layers(segments)
    n, cache = len(layers), {}
    out = {"image": [], "chamfer": [], "window": []}
    for i, s in enumerate(_switch_frames(segments)):
        a, b = switch_window(segments[i], segments[i + 1])
        out["window"].append(a + b)
        ts = [t for t in range(s - a - 1, s + b) if 0 <= t < n - 1]
        img, cd = _consecutive(space, segments, layers, ts, camera, size, samples, cache)
        out["image"].append(max(img.values()))
        out["chamfer"].append(max(cd.values()))
    img, cd = _consecutive(space, segments, layers, motion, camera, size, samples, cache)
    out["motion_image"], out["motion_chamfer"] = list(img.values()), list(cd.values())
    return out


def switch_blend(space: Space, polylines: list[np.ndarray], steps: int, blend: int, samples: int = 1024,
                 size: tuple[int, int] = (128, 128), motion_frames: int = 4, seed: int = 0,
                 progress: bool = True) -> dict:
    """The jump at every switch of walks along ``polylines`` [(P, 2)] of ``steps`` steps, without
    and with a cross-fade of ``blend`` frames (``Space.walk(blend=...)``): per-switch image and
    Chamfer jumps, their means and maxima, the walks' own motion (median consecutive difference
    away from switches) and the ratio with / without of the mean jumps."""
    cam = space_camera(space)
    draws = _Samples(space, samples, seed)
    res, motion = {}, {}
    for label, b in (("without", 0), ("with", int(blend))):
        rows = {"image": [], "chamfer": [], "window": [], "motion_image": [], "motion_chamfer": []}
        for w, pts in enumerate(tqdm(polylines, desc=f"switch blend ({label})", disable=not progress, leave=False)):
            segs = space.walk(pts, steps, blend=b)
            if w not in motion:  # frames clear of every window, the same for both walks
                near = {t for s in _switch_frames(segs) for t in range(s - blend // 2 - 2, s + blend // 2 + 2)}
                free = [t for t in range(steps) if t not in near]
                rng = np.random.default_rng(seed + w)
                motion[w] = sorted(rng.choice(free, size=min(motion_frames, len(free)), replace=False).tolist()) if free else []
            j = _walk_jumps(space, segs, cam, size, draws, motion[w])
            for k in rows:
                rows[k] += j[k]
        r = {"blend_frames": b, "switches": len(rows["image"])}
        for k in ("image", "chamfer"):
            v = np.array(rows[k])
            r[k] = {"mean": float(v.mean()) if len(v) else float("nan"), "max": float(v.max()) if len(v) else float("nan"),
                    "jumps": v.tolist(), "motion": float(np.median(rows[f"motion_{k}"])) if rows[f"motion_{k}"] else float("nan")}
        res[label] = r
        res[label]["_windows"] = rows["window"]
    win = np.array(res["with"].pop("_windows"), dtype=np.float64)
    res["without"].pop("_windows")
    for k in ("image", "chamfer"):
        if res["with"]["switches"] == res["without"]["switches"]:  # the same switches, in order
            pred = np.array(res["without"][k]["jumps"]) / (win + 1)
            res["with"][k]["predicted"] = float(pred.mean()) if len(pred) else float("nan")
    res["ratio"] = {k: res["with"][k]["mean"] / res["without"][k]["mean"] if res["without"][k]["mean"] > 0 else float("nan")
                    for k in ("image", "chamfer")}
    res["walks"], res["steps"], res["size"] = len(polylines), steps, list(size)
    return res


__all__ = ["switch_blend", "weighted_chamfer"]
