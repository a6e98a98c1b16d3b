"""A baked space (``space.bake``) as a Blender file: ``shapespace export SPACE --blender F.blend``.

``export_blender`` runs headless Blender on the scene script shipped beside this module
(``blender_scene.py.in``, package data: it imports ``bpy``, which exists only inside Blender)
with a job file that holds what the script needs from the bake, already checked here. The scene:

* one mesh object per landmark, its ``landmarks/K.glb`` imported by Blender's glTF importer (the
  file's materials and textures kept, its parts joined, its modes as shape keys ``mode_0`` ...
  with sliders from -1 to 1), all at the origin in the file's frame (glTF's y up turned z up);
* an Empty "shapespace space" whose local x, y are the space's 2D coordinates, scaled so that the
  map's longer side is ``MAP_SIZE`` times the landmarks' largest extent, on the floor beside
  them; under it the map plane (``map.png`` over ``map_bounds``) and the controller, an Empty
  on that plane (z locked, x and y limited to the map) with a red pin that renders;
* drivers, all of them simple expressions (Blender evaluates them without Python, so opening the
  file asks for no auto-run permission): per landmark its grid cell row ``ss_t`` and fraction
  ``ss_f`` at the controller, per mode the bilinear interpolation of the weight grid as two
  table lookups (a driver whose F-curve has linear keyframes, the grid rows one after another)
  mixed by ``a+(b-a)*f`` on the shape key's value, and the Voronoi switch: ``ss_d2`` the squared
  distance to the controller, ``ss_shown`` 1 where it is below every Delaunay neighbour's, the
  object's scale following it, so exactly one landmark shows;
* with a walk (``walk.json``), the controller keyframed along it (resampled by arc length to
  steps + 1 frames, at ``FPS`` frames a second);
* a camera and a sun framing it all.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

from shapespace.errors import InputError, ShapespaceError
from shapespace.options import declared
from shapespace.space.bake_folder import read_bake
from shapespace.space.export import read_walk
from shapespace.space.space import resample_path
from shapespace.store.atomic import atomic_path

log = logging.getLogger(__name__)

SCRIPT = "blender_scene.py.in"
#: seconds Blender may take to build and save the scene
TIMEOUT = 900.0
#: the map's longer side, in units of the landmarks' largest extent; the gap beside them
MAP_SIZE = 2.0
MAP_GAP = 0.25
#: the direction the camera and the saved viewport look from (Blender's z up, -y the front)
VIEW = (0.8, -1.0, 0.8)
#: frames a second of a walk, as the walk's other exports play it; steps when its file has none
FPS = 30
WALK_STEPS = declared("steps").default  # --steps' default: the one declaration
#: a grid row's table drops a node whose weight the line through its kept neighbours gives
#: within this (weights lie in [-1, 1]); a mode varying less than this is a constant
KEY_TOL = 1e-6


def find_blender(path: str | os.PathLike | None = None) -> str:
    """The Blender executable: ``path`` if given (an executable file, or a name on PATH), else
    ``blender`` on PATH; InputError naming ``--blender-bin`` otherwise."""
    if path is None:
        found = shutil.which("blender")
        if found is None:
            raise InputError("--blender-bin", "no Blender found on PATH; install it or pass --blender-bin")
        return found
    p = str(path)
    found = shutil.which(p) if os.sep not in p else (p if os.path.isfile(p) and os.access(p, os.X_OK) else None)
    if found is None:
        what = "is not an executable file" if os.path.exists(p) else "no such file"
        raise InputError("--blender-bin", f"{p}: {what}")
    return found


def _neighbours(positions: np.ndarray, edges) -> list[list[int]]:
    """Per landmark the landmarks whose Voronoi cells touch its own (its Delaunay neighbours),
    with the bake's edges added; on a line, the ones beside it."""
    n = len(positions)
    nb = [set() for _ in range(n)]
    pairs = [tuple(e) for e in edges]
    if n >= 3:
        try:
            for t in Delaunay(positions).simplices:
                pairs += [(t[0], t[1]), (t[1], t[2]), (t[0], t[2])]
        except RuntimeError:  # Qhull's error (a QhullError): collinear, so neighbours along the line
            c = positions - positions.mean(0)
            order = np.argsort(c @ np.linalg.svd(c)[2][0])
            pairs += list(zip(order[:-1], order[1:]))
    elif n == 2:
        pairs.append((0, 1))
    for a, b in pairs:
        if a != b:
            nb[int(a)].add(int(b))
            nb[int(b)].add(int(a))
    return [sorted(s) for s in nb]


def _simplify(t: np.ndarray, w: np.ndarray, tol: float) -> list[int]:
    """Indices of the points of the polyline (t, w) to keep so that the dropped ones lie within
    ``tol`` of the line through the kept ones around them (the first and last kept)."""
    keep, i, n = [0], 0, len(t)
    while i < n - 1:
        j = i + 1
        while j + 1 < n:  # extend the segment from i while every point inside stays on it
            s = (w[j + 1] - w[i]) / (t[j + 1] - t[i])
            if np.abs(w[i + 1:j + 1] - (w[i] + s * (t[i + 1:j + 1] - t[i]))).max() > tol:
                break
            j += 1
        keep.append(j)
        i = j
    return keep


def _mode_tables(grid: np.ndarray) -> list[dict]:
    """Per mode of a weight grid (ny, nx, m): {"const": w} or {"keys": [[t, w] ...]}, the grid's
    rows one after another (node (r, c) at t = r * nx + c), each simplified by ``KEY_TOL``."""
    ny, nx, m = grid.shape
    out = []
    for i in range(m):
        g = grid[:, :, i].astype(np.float64)
        if np.ptp(g) <= KEY_TOL:
            out.append({"const": float(g.mean())})
            continue
        keys = []
        c = np.arange(nx, dtype=np.float64)
        for r in range(ny):
            for j in _simplify(c, g[r], KEY_TOL):
                keys.append([float(r * nx + j), float(g[r, j])])
        out.append({"keys": keys})
    return out


def _inside(hull: np.ndarray, x: np.ndarray, tol: float) -> np.ndarray:
    """(P,) whether points (P, 2) lie inside the counter-clockwise polygon ``hull`` (within tol)."""
    e = np.roll(hull, -1, axis=0) - hull
    rel = x[:, None, :] - hull[None]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    return (cross >= -tol * np.linalg.norm(e, axis=1)[None]).all(axis=1)


def _walk_points(walk: str | os.PathLike | dict, bake: dict) -> np.ndarray:
    """The walk's points (a walk file, or what ``read_walk`` read from one) resampled by arc
    length to steps + 1 frames; InputError naming the file (or ``--walk``) if one lies outside
    the space."""
    w = walk if isinstance(walk, dict) else read_walk(walk)
    name = "--walk" if isinstance(walk, dict) else walk
    x = resample_path(w["points"], w["steps"] or WALK_STEPS)
    hull = np.asarray(bake["hull"], dtype=np.float64)
    if len(hull) >= 3:
        out = ~_inside(hull, x, 1e-6 * float(bake["diameter"]))
        if out.any():
            p = x[int(np.argmax(out))]
            raise InputError(name, f"the walk leaves the space at ({p[0]:.4f}, {p[1]:.4f})")
    return x


def _job(bake_dir: Path, bake: dict, walk: str | os.PathLike | dict | None) -> dict:
    """What the scene script reads: the bake's numbers, checked, with absolute paths."""
    positions = np.asarray(bake["positions"], dtype=np.float64)
    nbs = _neighbours(positions, bake.get("edges", []))
    lms = []
    for k, rec in enumerate(bake["landmarks"]):
        glb, data = bake_dir / rec["glb"], bake_dir / rec["data"]
        for p in (glb, data):
            if not p.is_file():
                raise InputError(p, "missing from the bake")
        g = rec["grid"]
        ny, nx = (int(s) for s in g["shape"])
        m = int(rec["modes"])
        count = ny * nx * m
        raw = data.read_bytes()
        off = int(g["offset"])
        if ny < 1 or nx < 1 or m < 1 or off < 0 or off + 4 * count > len(raw):
            raise InputError(data, f"too short for landmark {k}'s grid {ny}x{nx}x{m}")
        grid = np.frombuffer(raw, dtype="<f4", count=count, offset=off).reshape(ny, nx, m)
        if not np.isfinite(grid).all():
            raise InputError(data, "holds weights that are not finite numbers")
        lms.append({"name": str(rec["name"]), "glb": str(glb.resolve()), "neighbours": nbs[k],
                    "grid": {"origin": [float(v) for v in g["origin"]], "step": float(g["step"]), "shape": [ny, nx]},
                    "modes": _mode_tables(grid)})
    image = bake_dir / bake.get("map", "map.png")
    if not image.is_file():
        raise InputError(image, "missing from the bake")
    job = {"map": {"image": str(image.resolve()), "bounds": bake["map_bounds"]}, "positions": positions.tolist(),
           "diameter": float(bake["diameter"]), "landmarks": lms, "fps": FPS,
           "layout": {"map_size": MAP_SIZE, "gap": MAP_GAP, "view": list(VIEW)}, "walk": None}
    if walk is not None:
        pts = _walk_points(walk, bake)
        job["walk"] = {"points": pts.tolist(), "fps": FPS}
        job["start"] = pts[0].tolist()
    return job


def _gist(text: str) -> str:
    """The line of Blender's output that says what went wrong (the last error line, else the
    last line), shortened to one line."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    ours = [ln for ln in lines if ln.startswith("shapespace:")]  # the scene script's own words
    raised = [ln for ln in lines if re.match(r"[A-Za-z_.]+(Error|Exception|Exit)\b", ln)]  # a traceback's last
    errs = [ln for ln in lines if "error" in ln.lower() and "script failed" not in ln]
    line = (ours or raised or errs or lines or ["no output"])[-1]
    return line if len(line) <= 300 else line[:297] + "..."


def export_blender(bake_dir: str | os.PathLike, out_blend: str | os.PathLike,
                   blender_bin: str | os.PathLike | None = None, walk: str | os.PathLike | dict | None = None,
                   *, timeout: float = TIMEOUT) -> Path:
    """Write ``out_blend``, the Blender file of the bake at ``bake_dir`` (see the module
    docstring), by headless Blender (``find_blender(blender_bin)``); with ``walk`` (a walk.json
    as ``shapespace deform --path`` writes, or what ``space.export.read_walk`` read from one),
    the controller keyframed along it. The file is written atomically (Blender saves to a
    temporary name beside it). Returns its path. InputError for an unusable bake, walk, path or
    Blender; ShapespaceError (one line, the gist of Blender's output) if Blender fails or runs
    over ``timeout`` seconds."""
    out = Path(out_blend)
    if out.suffix.lower() != ".blend":
        raise InputError(out, "a Blender file's name ends in .blend")
    exe = find_blender(blender_bin)
    bake_dir = Path(bake_dir)
    job = _job(bake_dir, read_bake(bake_dir), walk)
    script = resources.files("shapespace.portable").joinpath(SCRIPT).read_text(encoding="utf-8")
    with tempfile.TemporaryDirectory(prefix="shapespace-blender-") as tmp, atomic_path(out) as target:
        job["out"] = str(Path(target).resolve())
        (Path(tmp) / "scene.py").write_text(script, encoding="utf-8")
        (Path(tmp) / "job.json").write_text(json.dumps(job), encoding="utf-8")
        cmd = [exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(Path(tmp) / "scene.py"),
               "--", str(Path(tmp) / "job.json")]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, errors="replace", timeout=timeout, cwd=tmp)
        except subprocess.TimeoutExpired:
            raise ShapespaceError(f"Blender ({exe}) took over {timeout:.0f} s to build {out.name}; gave up") from None
        except OSError as e:
            raise InputError("--blender-bin", f"{exe}: cannot run ({e.strerror or type(e).__name__})") from None
        result = [ln for ln in r.stdout.splitlines() if ln.startswith("SHAPESPACE_RESULT ")]
        if r.returncode != 0 or not result or not Path(target).is_file() or Path(target).stat().st_size == 0:
            why = _gist(r.stderr + "\n" + r.stdout if not result else r.stderr)
            raise ShapespaceError(f"Blender ({exe}) could not build {out.name} (exit {r.returncode}): {why}")
    stats = json.loads(result[-1].split(" ", 1)[1])
    log.info("wrote %s: %d drivers (longest expression %d characters), %d table keyframes", out,
             stats["drivers"], stats["max_expression"], stats["keyframes"])
    log.debug("the scene script's account: %s", stats)
    return out


__all__ = ["export_blender", "find_blender"]
