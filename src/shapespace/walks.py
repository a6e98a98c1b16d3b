"""Exporting walks through a space: shape-to-shape deformations and free-form walks as mesh
frames, arrays, a replayable walk file and pictures (a filmstrip and the 2D map with the path).

Frames are written in each landmark mesh's own file frame (its original transform undone).
A walk file (``walk.json``: the 2D points and the step count) replays exactly with
``shapespace deform SPACE --path walk.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from shapespace.atomic import write_json, write_npz
from shapespace.errors import InputError
from shapespace.meshes import save_mesh
from shapespace.render import default_camera, filmstrip, fit_camera, render_mesh, save_png, space_map

WALK_FORMAT = "shapespace-walk"


def read_walk(path: str | Path) -> dict:
    """A walk file: {"points": (P, 2) array, "steps": int or None, "source": landmark name or
    None}. With a source it is a shape-to-shape deformation of that landmark's mesh towards the
    last point; without, a free-form walk."""
    try:
        d = json.loads(Path(path).read_text())
        pts = np.asarray(d["points"], dtype=np.float64)
        steps = d.get("steps")
        steps = None if steps is None else int(steps)
        source = d.get("source")
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(path, f"not a walk file ({type(e).__name__}); expected {{\"points\": [[x, y], ...]}}") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.isfinite(pts).all():
        raise InputError(path, "points must be at least two finite [x, y] pairs")
    if steps is not None and steps < 1:
        raise InputError(path, "steps must be at least 1")
    return {"points": pts, "steps": steps, "source": None if source is None else str(source)}


def write_walk(path: str | Path, points: np.ndarray, steps: int, space: str | None = None,
               source: str | None = None) -> None:
    """Write a walk file (see ``read_walk``)."""
    d = {"format": WALK_FORMAT, "space": space, "points": np.asarray(points, dtype=float).tolist(), "steps": int(steps)}
    if source is not None:
        d["source"] = source
    write_json(path, d)


def space_camera(space):
    """The category's standard camera when the space's generator is a shipped default
    (chair, table, airplane), else one framing all the landmark meshes."""
    gid = Path(str(space.manifest["generator"]["id"])).stem
    if gid in ("chair", "table", "airplane"):
        return default_camera(gid)
    return fit_camera(np.concatenate([m.vertices for m in space.meshes]))


def export_deformation(space, source, target, out: str | Path, steps: int = 180, every: int = 10,
                       fmt: str = "obj", n_film: int = 6) -> list[str]:
    """The source landmark's mesh along the straight path to ``target`` (landmark or (2,) point)."""
    out = Path(out)
    d = space.deform(source, target, steps)
    frames = d.original_frames()
    n = 0
    for t in range(0, len(frames), max(1, every)):
        save_mesh(out / "frames" / f"frame_{t:04d}.{fmt}", frames[t], d.faces)
        n += 1
    path2d = d.path.numpy()
    write_npz(out / "deformation.npz", frames=d.frames.numpy(), faces=d.faces, path2d=path2d,
              clouds=d.clouds.numpy().astype(np.float32))
    write_walk(out / "walk.json", path2d[[0, -1]], steps, str(space.path), source=space.names[space.landmark(source)])
    pick = np.linspace(0, len(frames) - 1, n_film).round().astype(int)
    cam = space_camera(space)
    tiles = [render_mesh(d.frames[t].numpy(), d.faces, camera=cam, size=(240, 240)) for t in pick]
    labels = [f"t={t / (len(frames) - 1):.2f}" for t in pick]
    if not isinstance(target, np.ndarray):
        k = space.landmark(target)
        tiles.append(render_mesh(space.meshes[k].vertices, space.meshes[k].faces, camera=cam, size=(240, 240)))
        labels.append(space.names[k])
    save_png(out / "filmstrip.png", filmstrip(tiles, labels))
    save_png(out / "map.png", space_map(space, path=path2d))
    src = space.names[space.landmark(source)]
    to = space.names[space.landmark(target)] if not isinstance(target, np.ndarray) else f"({target[0]:.3f}, {target[1]:.3f})"
    return [f"deformed {src} towards {to} in {steps} steps: {n} {fmt.upper()} frames in {out / 'frames'}, "
            f"{out / 'filmstrip.png'}, {out / 'map.png'}, {out / 'deformation.npz'}"]


def export_walk(space, points: np.ndarray, out: str | Path, steps: int = 180, every: int = 10, fmt: str = "obj",
                n_film: int = 6) -> list[str]:
    """A free-form walk through ``points`` (P, 2): frames show the nearest landmark's mesh."""
    from shapespace.space import resample_path

    out = Path(out)
    segs = space.walk(points, steps)
    x = resample_path(points, steps)
    n = 0
    arrays: dict[str, np.ndarray] = {"path2d": x, "points": np.asarray(points, float),
                                     "landmark": np.array([s.landmark for s in segs]),
                                     "start": np.array([s.start for s in segs]), "stop": np.array([s.stop for s in segs])}
    shown = np.zeros(steps + 1, dtype=np.int64)
    for i, s in enumerate(segs):
        m = space.meshes[s.landmark]
        shown[s.start:s.stop] = s.landmark
        arrays[f"frames_{i}"] = s.frames.numpy()
        arrays[f"faces_{i}"] = m.faces
        for t in range(s.start, s.stop):
            if t % max(1, every) == 0 or t == steps:
                save_mesh(out / "frames" / f"frame_{t:04d}.{fmt}", m.normalization.invert(s.frames[t - s.start].numpy()),
                          m.faces)
                n += 1
    write_npz(out / "walk.npz", **arrays)
    write_walk(out / "walk.json", points, steps, str(space.path))
    pick = np.linspace(0, steps, n_film).round().astype(int)
    seg_of = {t: s for s in segs for t in range(s.start, s.stop)}
    cam = space_camera(space)
    tiles, labels = [], []
    for t in pick:
        s = seg_of[int(t)]
        tiles.append(render_mesh(s.frames[t - s.start].numpy(), space.meshes[s.landmark].faces, camera=cam,
                                 size=(240, 240)))
        labels.append(f"t={t / steps:.2f} {space.names[s.landmark]}")
    save_png(out / "filmstrip.png", filmstrip(tiles, labels))
    save_png(out / "map.png", space_map(space, path=x))
    names = " -> ".join(space.names[s.landmark] for s in segs)
    return [f"walked {len(points)} points in {steps} steps through {len(segs)} landmark cells ({names}): "
            f"{n} {fmt.upper()} frames in {out / 'frames'}, {out / 'filmstrip.png'}, {out / 'map.png'}, "
            f"{out / 'walk.npz'}, replay with {out / 'walk.json'}"]


__all__ = ["export_deformation", "export_walk", "read_walk", "space_camera", "write_walk"]
