"""The bake of a space for the static web page and the Blender file (``shapespace export``): its
error against ``Space.mesh_at`` at random points that are not grid samples, its time, the web
export's size, and the page's script time per drag in Chromium.

Targets on the 22 real chairs, alone on the 2-core machine: vertex error (as a fraction of the
mesh's bounding-box diagonal, every vertex at every point) median <= 0.1%, 99th percentile
<= 0.5%, max <= 1% at 200 random points; the web export <= 30 MB.

The space is the one ``benchmarks/build_real_chairs.py`` builds (``runs/chairs22.space``,
resumable; built here if missing).

    python benchmarks/bench_bake.py [--space runs/chairs22.space] [--out runs/chairs22_web] [--points 200] [--step 0.03125]
"""

from __future__ import annotations

import argparse
import json
import shutil
import threading
import time
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import torch

from shapespace.generators import load_generator
from shapespace.meshes import load_meshes
from shapespace.portable.web import write_page
from shapespace.space import Space, SpaceConfig
from shapespace.space.bake import BakeConfig, bake_errors, bake_space, check_points, space_hull
from shapespace.space.bake_folder import write_bake
from shapespace.testing.browser import CHROMIUM, launch

REAL_CHAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "chairs"


def _space(path: Path) -> Space:
    if (path / "manifest.json").is_file():
        try:
            return Space.load(path)
        except Exception:  # noqa: BLE001 - unfinished: the build below resumes it
            pass
    meshes = load_meshes(REAL_CHAIRS, forward="+x")
    return Space.build(meshes, load_generator("chair"), path, SpaceConfig(), generator_id="chair")


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # the page's requests are not the benchmark's output
        pass


def _drag_ms(folder: Path, space: Space, n: int = 40) -> float | None:
    """Median script time per drag event in the static page (Chromium), or None without a browser."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None
    if not Path(CHROMIUM).exists():
        return None
    handler = partial(_Quiet, directory=str(folder))
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        with sync_playwright() as pw:
            browser = launch(pw)
            page = browser.new_page(viewport={"width": 1366, "height": 768})
            page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/index.html")
            page.wait_for_function("window.bake && window.bake.ready", timeout=120_000)
            pts = check_points(space, space_hull(space), n, seed=7)
            times = []
            for x in pts:
                page.evaluate("([x, y]) => window.bake.moveTo(x, y)", [float(x[0]), float(x[1])])
                times.append(page.evaluate("window.bake.lastDragMs"))
            browser.close()
            return float(np.median(times))
    finally:
        httpd.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--space", type=Path, default=Path("runs/chairs22.space"))
    ap.add_argument("--out", type=Path, default=Path("runs/chairs22_web"))
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--step", type=float, default=BakeConfig().step, help="first grid step (of the diameter)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    space = _space(args.space)
    n_v = sum(m.n_vertices for m in space.meshes)
    print(f"space: {args.space} ({len(space.names)} landmarks, {n_v} vertices in all)")
    cfg = BakeConfig(step=args.step)
    t0 = time.perf_counter()
    bake = bake_space(space, cfg)
    t_bake = time.perf_counter() - t0
    points = check_points(space, space_hull(space), args.points, seed=2026)  # not the bake's own check points
    e = bake_errors(space, bake.landmarks, points)
    lo, hi = min(bake.steps) / space.diameter, max(bake.steps) / space.diameter
    print(f"bake: {t_bake:.1f} s, grid steps {lo:.4f}-{hi:.4f} of the diameter "
          f"({sum(st < max(bake.steps) for st in bake.steps)} landmarks refined), modes per landmark "
          f"{min(len(b.modes) for b in bake.landmarks)}-{max(len(b.modes) for b in bake.landmarks)}, grid nodes "
          f"{sum(int(np.prod(b.grid.shape[:2])) for b in bake.landmarks)}")
    med, p99, mx = float(np.median(e)), float(np.percentile(e, 99)), float(e.max())
    ok = med <= 0.001 and p99 <= 0.005 and mx <= 0.01
    print(f"error at {args.points} random points (every vertex, of the bbox diagonal): median {100 * med:.4f}%, "
          f"99th percentile {100 * p99:.4f}%, max {100 * mx:.4f}% (targets 0.1% / 0.5% / 1%: "
          f"{'met' if ok else 'NOT met'})")
    if args.out.exists():
        shutil.rmtree(args.out)
    t0 = time.perf_counter()
    write_bake(space, bake, args.out)
    write_page(args.out)
    size = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    glb = sum(f.stat().st_size for f in (args.out / "landmarks").glob("*.glb"))
    print(f"web export: {size / 2**20:.1f} MB in all ({glb / 2**20:.1f} MB of GLB), written in "
          f"{time.perf_counter() - t0:.1f} s (target 30 MB: {'met' if size <= 30 * 2**20 else 'NOT met'})")
    ms = _drag_ms(args.out, space)
    print("page: script time per drag " + (f"{ms:.2f} ms (median of 40, headless Chromium)" if ms is not None
                                            else "not measured (no Chromium)"))
    print(json.dumps({"bake_s": round(t_bake, 1), "median": med, "p99": p99, "max": mx, "mb": round(size / 2**20, 2),
                      "drag_ms": ms}))


if __name__ == "__main__":
    main()
