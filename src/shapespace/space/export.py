"""Exporting deformations and walks: mesh frames, arrays, a replayable walk file and pictures.

One frame writer (``frame_files`` encodes, ``write_frames`` writes a folder; the explorer
zips the same encoded files) and one walk-file writer (``walk_record`` / ``write_walk``).
Frames are in each landmark mesh's own file frame (its original transform undone); every
``every``-th frame is written, and always the last one. Exports return what they wrote
(:class:`Export`); sentences for a user are the CLI's business.

A walk file (``walk.json``: the 2D points, the step count and, for a shape-to-shape
deformation, its source landmark) replays exactly with ``shapespace deform SPACE --path
walk.json``.

Shapes: T+1 frames, V vertices, F faces, P points.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from shapespace.deform.paths import WALK_STEPS, Deformation, Layer, WalkSegment, blend_layers
from shapespace.errors import InputError
from shapespace.meshes import Mesh, mesh_bytes
from shapespace.meshes.animation import morph_glb
from shapespace.meshes.asset import asset_files
from shapespace.options import MAX_WALK_POINTS, check_option
from shapespace.render import Camera, default_camera, filmstrip, fit_camera, render_mesh, save_png, space_map
from shapespace.render.video import VIDEO_SIZE, check_video, write_video
from shapespace.runtime import checkpoint
from shapespace.space.space import Space, resample_path
from shapespace.store.atomic import write_bytes, write_json, write_npz
from shapespace.store.files import read_json

WALK_FORMAT = "shapespace-walk"
_FRAME_NAME = re.compile(r"frame_\d{4,}\.\w+")

#: (frame index, vertices (V, 3) in the mesh file's frame, the landmark mesh shown (its faces, asset))
Frame = tuple[int, np.ndarray, Mesh]

#: ``frame_files`` format: each frame in its landmark file's own format, vertex order, UVs,
#: materials and textures (``meshes.asset``); OBJ for a mesh made in memory or read from STL
ASSET_FORMAT = "asset"


@dataclass
class Export:
    """What an export wrote: the frame files, the other files by role, and what was shown."""

    frames: list[Path] = field(default_factory=list)
    files: dict[str, Path] = field(default_factory=dict)
    steps: int = 0
    landmarks: list[str] = field(default_factory=list)  # the landmarks shown, in order


# -- frames ---------------------------------------------------------------------------------------


def frame_indices(n_frames: int, every: int) -> list[int]:
    """Every ``every``-th of ``n_frames`` frames, and the last one."""
    if every < 1:
        raise InputError("--every", "must be at least 1")
    idx = list(range(0, n_frames, every))
    if idx and idx[-1] != n_frames - 1:
        idx.append(n_frames - 1)
    return idx


def deformation_frames(d: Deformation, every: int = 1) -> Iterator[Frame]:
    """The chosen frames of a deformation, in its mesh file's frame."""
    for t in frame_indices(len(d.frames), every):
        yield t, d.mesh.normalization.invert(d.frames[t].numpy()), d.mesh


def walk_frames(space: Space, segments: list[WalkSegment], every: int = 1) -> Iterator[Frame]:
    """The chosen frames of a walk, each in the file frame of the landmark mesh it shows."""
    n = segments[-1].stop if segments else 0
    keep = set(frame_indices(n, every))
    for s in segments:
        m = space.meshes[s.landmark]
        for t in range(s.start, s.stop):
            if t in keep:
                yield t, m.normalization.invert(s.frames[t - s.start].numpy()), m


def walk_animation(space: Space, segments: list[WalkSegment], every: int = 1, fps: float = 30.0) -> bytes:
    """The walk as an animated GLB (``meshes.animation.morph_glb``): each segment (a run of
    frames showing one landmark's mesh, in its file's frame) one mesh whose chosen frames are
    morph targets, both meshes of a blend window with their opacities; played at ``fps`` /
    ``every`` frames per second (the walk's duration at ``fps``)."""
    layers = blend_layers(segments)
    picks = frame_indices(len(layers), every)
    frames = [[(space.meshes[segments[i].landmark].normalization.invert(v.numpy()), i, a)
               for i, v, a in layers[t]] for t in picks]
    used = sorted({s.landmark for s in segments})
    return morph_glb(frames, {k: space.meshes[k].faces for k in used}, fps=fps / every,
                     names={k: space.names[k] for k in used}, runs=[s.landmark for s in segments], numbers=picks)


def deformation_animation(d: Deformation, name: str, every: int = 1, fps: float = 30.0) -> bytes:
    """A shape-to-shape deformation as an animated GLB (``meshes.animation.morph_glb``): one mesh
    in its file's frame whose chosen frames are morph targets, played at ``fps`` / ``every``."""
    picks = frame_indices(len(d.frames), every)
    frames = [[(d.mesh.normalization.invert(d.frames[t].numpy()), 0, 1.0)] for t in picks]
    return morph_glb(frames, {0: d.faces}, fps=fps / every, names={0: name}, numbers=picks)


def blend_frames(space: Space, points: np.ndarray, steps: int, width: float) -> int:
    """The frames of a walk through ``points`` (P, 2) in ``steps`` steps that cross a band of
    half-width ``width`` (of ``Space.diameter``) around a boundary: the explorer's blend band as
    a walk's cross-fade window (0 for width 0; at most ``steps``)."""
    if width <= 0:
        return 0
    length = float(np.linalg.norm(np.diff(np.asarray(points, dtype=np.float64), axis=0), axis=1).sum())
    return min(int(steps), int(round(2 * width * space.diameter / max(length / steps, 1e-12))))


def render_layers(meshes: list[Mesh], segments: list[WalkSegment], layers: list[Layer], camera: Camera,
                  size: tuple[int, int] = (240, 240)) -> np.ndarray:
    """One frame of a walk rendered (H, W, 3) uint8: a dissolve of its layers' renderings, each
    weighted by its opacity (one layer: the plain rendering). ``meshes``: the landmark meshes
    (the faces of segment i are those of ``meshes[segments[i].landmark]``)."""
    img = None
    for i, v, a in layers:
        r = render_mesh(v.numpy(), meshes[segments[i].landmark].faces, camera=camera, size=size).astype(np.float64)
        img = a * r if img is None else img + a * r
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def frame_files(frames: Iterable[Frame], fmt: str) -> Iterator[tuple[str, bytes]]:
    """(file name, encoded mesh) of every frame: ``frame_XXXX.FMT``. With ``fmt`` ``"asset"``
    (``ASSET_FORMAT``) or the format of a landmark's own file, that landmark's frames are copies of
    its file with the positions moved (``meshes.asset.asset_files``), and the files it refers to
    (materials, textures) come once, under their own names, before its first frame."""
    sent: set[str] = set()
    for t, v, m in frames:
        checkpoint()
        own = m.asset is not None and fmt.lower() in (ASSET_FORMAT, m.asset.suffix[1:])
        ext = m.asset.suffix[1:] if own else ("obj" if fmt.lower() == ASSET_FORMAT else fmt)
        name = f"frame_{t:04d}.{ext}"
        if not own:
            yield name, mesh_bytes(v, m.faces, ext, source=name)
            continue
        files = asset_files(m.asset, v, m.faces, main=name)
        for ref, blob in list(files.items())[1:]:
            if ref not in sent:
                sent.add(ref)
                yield ref, blob
        yield name, files[name]


def write_frames(folder: str | Path, frames: Iterable[Frame], fmt: str) -> list[Path]:
    """Write every frame as ``folder/frame_XXXX.FMT`` (atomically), and the materials and
    textures of assets beside them; returns the frames' paths. Frame files of an earlier run
    in ``folder`` that this run did not write are removed once every new frame is written, so
    the folder holds one run's frames, never a mix (files of other names are left alone)."""
    folder = Path(folder)
    written = []
    for name, blob in frame_files(frames, fmt):
        write_bytes(folder / name, blob)
        if _FRAME_NAME.fullmatch(name):
            written.append(folder / name)
    _remove_stale(folder, {p.name for p in written})
    return written


def _remove_stale(folder: Path, keep: set[str]) -> None:
    for f in folder.iterdir() if folder.is_dir() else ():
        if _FRAME_NAME.fullmatch(f.name) and f.name not in keep and f.is_file() and not f.is_symlink():
            f.unlink()


def _remove_outputs(out: Path, names: tuple[str, ...]) -> None:
    """Remove another kind of export's files from ``out`` (a walk's beside a deformation's), so
    the folder describes one export."""
    for n in names:
        f = out / n
        if f.is_file() and not f.is_symlink():
            f.unlink()


# -- walk files -----------------------------------------------------------------------------------


def walk_record(points: np.ndarray, steps: int, space: str | None = None, source: str | None = None) -> dict:
    """The JSON content of a walk file (see ``read_walk``)."""
    d = {"format": WALK_FORMAT, "space": space, "points": np.asarray(points, dtype=float).tolist(),
         "steps": int(steps)}
    if source is not None:
        d["source"] = source
    return d


def write_walk(path: str | Path, points: np.ndarray, steps: int, space: str | None = None,
               source: str | None = None) -> Path:
    write_json(path, walk_record(points, steps, space, source))
    return Path(path)


def read_walk(path: str | Path) -> dict:
    """A walk file: {"points": (P, 2) array, "steps": int or None, "source": landmark name or
    None}. With a source it is a shape-to-shape deformation of that landmark's mesh towards the
    last point; without, a free-form walk."""
    d = read_json(path, "walk file")
    if not isinstance(d, dict) or not isinstance(d.get("points"), list):
        raise InputError(path, 'not a walk file; expected {"points": [[x, y], ...]}')
    if not 2 <= len(d["points"]) <= MAX_WALK_POINTS:  # checked before any array is made
        raise InputError(path, f"points must be 2 to {MAX_WALK_POINTS} [x, y] pairs, not {len(d['points'])}")
    try:
        pts = np.asarray(d["points"], dtype=np.float64)
    except (ValueError, TypeError, OverflowError) as e:
        raise InputError(path, f"points must be [x, y] number pairs ({type(e).__name__})") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.isfinite(pts).all():
        raise InputError(path, "points must be finite [x, y] pairs")
    steps = d.get("steps")
    if steps is not None:  # the bounds of --steps
        steps = check_option("steps", steps, f"{path}: steps")
    source = d.get("source")
    if source is not None and not isinstance(source, str):
        raise InputError(path, f"source must be a landmark name, not {type(source).__name__}")
    return {"points": pts, "steps": steps, "source": source}


# -- exports of a space ---------------------------------------------------------------------------


def space_camera(space: Space) -> Camera:
    """The category's standard camera when the space's generator is a shipped default
    (chair, table, airplane), else one framing all the landmark meshes."""
    gid = Path(space.manifest.generator.id).stem
    if gid in ("chair", "table", "airplane"):
        return default_camera(gid)
    return fit_camera(np.concatenate([m.vertices for m in space.meshes]))


def _film_picks(n_frames: int, n_film: int) -> np.ndarray:
    if n_film < 1:
        raise InputError("--filmstrip", "must be at least 1")
    return np.linspace(0, n_frames - 1, n_film).round().astype(int)




def deformation_video_frames(d: Deformation, camera: Camera, size: tuple[int, int] = VIDEO_SIZE) -> Iterator[np.ndarray]:
    """Every frame of a deformation rendered (H, W, 3) uint8, one at a time."""
    for t in range(len(d.frames)):
        yield render_mesh(d.frames[t].numpy(), d.faces, camera=camera, size=size)


def walk_video_frames(space: Space, segments: list[WalkSegment], camera: Camera | None = None,
                      size: tuple[int, int] = VIDEO_SIZE) -> Iterator[np.ndarray]:
    """Every frame of a walk rendered (H, W, 3) uint8, one at a time: the mesh of its cell, or a
    blend window's dissolve (``render_layers``); ``camera``: ``space_camera`` unless given."""
    cam = space_camera(space) if camera is None else camera
    for layers in blend_layers(segments):
        checkpoint()
        yield render_layers(space.meshes, segments, layers, cam, size=size)


def _write_video(path: str | Path, frames: Iterator[np.ndarray], n: int, fps: float, progress: bool) -> Path:
    bar = tqdm(frames, total=n, desc=f"rendering {Path(path).name}", unit="frame", disable=not progress, leave=False)
    write_video(path, bar, fps)
    return Path(path)


def _deformation_arrays(path: Path, d: Deformation) -> Path:
    """``deformation.npz``: the frames, faces and clouds, and where the clouds came from (the
    2D ``points`` of a path through a space, or a mesh-to-mesh ``latent_path``)."""
    source = {}
    if d.points is not None:
        source["points"] = d.points
    elif d.latent_path is not None:
        source["latent_path"] = d.latent_path.numpy()
    write_npz(path, frames=d.frames.numpy(), faces=d.faces, **source, clouds=d.clouds.numpy().astype(np.float32))
    return path


def _deformation_filmstrip(path: Path, d: Deformation, camera: Camera, n_film: int,
                           target: tuple[Mesh, str] | None) -> Path:
    """``n_film`` frames side by side (in the working frame), then ``target``'s mesh with its label."""
    pick = _film_picks(len(d.frames), n_film)
    tiles = [render_mesh(d.frames[t].numpy(), d.faces, camera=camera, size=(240, 240)) for t in pick]
    labels = [f"t={t / (len(d.frames) - 1):.2f}" for t in pick]
    if target is not None:
        tiles.append(render_mesh(target[0].vertices, target[0].faces, camera=camera, size=(240, 240)))
        labels.append(target[1])
    save_png(path, filmstrip(tiles, labels))
    return path


def write_deformation(d: Deformation, out: str | Path, camera: Camera, every: int = 10, fmt: str = ASSET_FORMAT,
                      n_film: int = 6, target: tuple[Mesh, str] | None = None, video: str | Path | None = None,
                      video_size: tuple[int, int] = VIDEO_SIZE, fps: float = 30.0, progress: bool = False) -> Export:
    """A deformation's files, of a space's or mesh to mesh (``shapespace deform A B``): its
    chosen frames, ``deformation.npz``, ``filmstrip.png`` seen by ``camera`` (``n_film`` frames,
    then ``target``, a (mesh, label), if given); with ``video`` (a .mp4 or .gif path) every
    frame rendered at ``video_size``, played at ``fps`` (``files["video"]``)."""
    out = Path(out)
    if video is not None:
        check_video(video, fps, video_size)
    ex = Export(steps=len(d.frames) - 1)
    ex.frames = write_frames(out / "frames", deformation_frames(d, every), fmt)
    ex.files["npz"] = _deformation_arrays(out / "deformation.npz", d)
    ex.files["filmstrip"] = _deformation_filmstrip(out / "filmstrip.png", d, camera, n_film, target)
    if video is not None:
        ex.files["video"] = _write_video(video, deformation_video_frames(d, camera, video_size), len(d.frames), fps,
                                         progress)
    return ex


def export_deformation(space: Space, source, target, out: str | Path, steps: int = WALK_STEPS, every: int = 10,
                       fmt: str = ASSET_FORMAT, n_film: int = 6, video: str | Path | None = None,
                       video_size: tuple[int, int] = VIDEO_SIZE, fps: float = 30.0, progress: bool = False) -> Export:
    """The source landmark's mesh along the straight path to ``target`` (landmark, "x,y" or
    (2,) point): frames, ``deformation.npz``, ``walk.json``, ``deformation.glb`` (its chosen frames
    as morph targets), ``filmstrip.png``, ``map.png`` (``write_deformation``'s files and the
    space's);
    with ``video`` (a .mp4 or .gif path) every frame rendered at ``video_size``, played at
    ``fps`` (``files["video"]``; ``progress``: a progress bar while it renders)."""
    out = Path(out)
    if video is not None:
        check_video(video, fps, video_size)
    s = space.landmark(source)
    b, k = space.resolve(target)
    d = space.deform(s, b, steps)
    ex = Export(steps=steps, landmarks=[space.names[s]])
    ex.frames = write_frames(out / "frames", deformation_frames(d, every), fmt)
    ex.files["npz"] = _deformation_arrays(out / "deformation.npz", d)
    ex.files["walk"] = write_walk(out / "walk.json", d.points[[0, -1]], steps, str(space.path), source=space.names[s])
    ex.files["glb"] = out / "deformation.glb"
    write_bytes(ex.files["glb"], deformation_animation(d, space.names[s], every))
    cam = space_camera(space)
    shown = (space.meshes[k], space.names[k]) if k is not None else None
    ex.files["filmstrip"] = _deformation_filmstrip(out / "filmstrip.png", d, cam, n_film, shown)
    ex.files["map"] = out / "map.png"
    save_png(ex.files["map"], space_map(space, path=d.points))
    _remove_outputs(out, ("walk.npz", "walk.glb"))
    if video is not None:
        ex.files["video"] = _write_video(video, deformation_video_frames(d, cam, video_size), len(d.frames), fps, progress)
    return ex


def export_walk(space: Space, points: np.ndarray, out: str | Path, steps: int = WALK_STEPS, every: int = 10,
                fmt: str = ASSET_FORMAT, n_film: int = 6, blend: int = 0, video: str | Path | None = None,
                video_size: tuple[int, int] = VIDEO_SIZE, fps: float = 30.0, progress: bool = False) -> Export:
    """A free-form walk through ``points`` (P, 2), frames showing the nearest landmark's mesh:
    frames, ``walk.npz``, ``walk.json``, ``walk.glb`` (animated), ``filmstrip.png``,
    ``map.png``. ``blend``: frames of the cross-fade at each switch, carried by ``walk.glb``,
    the filmstrip and the npz (``fade_in_i`` / ``fade_out_i``); a frame file shows the mesh of the
    Voronoi cell the frame is in. ``video`` (a .mp4 or .gif path): every frame rendered at
    ``video_size`` (the dissolve in blend windows), played at ``fps`` (``files["video"]``;
    ``progress``: a progress bar while it renders)."""
    out = Path(out)
    points = np.asarray(points, dtype=np.float64)
    if blend < 0:
        raise InputError("--blend", "must be 0 (no cross-fade) or a number of frames")
    if video is not None:
        check_video(video, fps, video_size)
    segs = space.walk(points, steps, blend=blend)
    x = resample_path(points, steps)
    ex = Export(steps=steps, landmarks=[space.names[s.landmark] for s in segs])
    ex.frames = write_frames(out / "frames", walk_frames(space, segs, every), fmt)
    arrays: dict[str, np.ndarray] = {"points": x, "waypoints": points,
                                     "landmark": np.array([s.landmark for s in segs]),
                                     "start": np.array([s.start for s in segs]), "stop": np.array([s.stop for s in segs])}
    for i, s in enumerate(segs):
        arrays[f"frames_{i}"] = s.frames.numpy()
        arrays[f"faces_{i}"] = space.meshes[s.landmark].faces
        for side in ("fade_in", "fade_out"):
            if getattr(s, side) is not None:
                arrays[f"{side}_{i}"] = getattr(s, side).numpy()
    ex.files["npz"] = out / "walk.npz"
    write_npz(ex.files["npz"], **arrays)
    ex.files["walk"] = write_walk(out / "walk.json", points, steps, str(space.path))
    ex.files["glb"] = out / "walk.glb"
    write_bytes(ex.files["glb"], walk_animation(space, segs, every))
    layers = blend_layers(segs)
    cam = space_camera(space)
    tiles, labels = [], []
    for t in _film_picks(steps + 1, n_film):
        tiles.append(render_layers(space.meshes, segs, layers[int(t)], cam))
        labels.append(f"t={t / steps:.2f} " + "+".join(space.names[segs[i].landmark] for i, _, _ in layers[int(t)]))
    ex.files["filmstrip"] = out / "filmstrip.png"
    save_png(ex.files["filmstrip"], filmstrip(tiles, labels))
    ex.files["map"] = out / "map.png"
    save_png(ex.files["map"], space_map(space, path=x))
    _remove_outputs(out, ("deformation.npz", "deformation.glb"))
    if video is not None:
        ex.files["video"] = _write_video(video, walk_video_frames(space, segs, cam, video_size), steps + 1, fps, progress)
    return ex


__all__ = ["ASSET_FORMAT", "WALK_FORMAT", "Export", "Frame", "deformation_frames", "export_deformation", "export_walk",
           "blend_frames", "deformation_animation", "frame_files", "frame_indices", "read_walk", "render_layers", "space_camera", "walk_animation", "walk_frames",
           "walk_record", "write_deformation", "write_frames", "write_walk", "VIDEO_SIZE", "deformation_video_frames", "walk_video_frames"]
