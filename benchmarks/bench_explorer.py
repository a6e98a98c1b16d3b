"""Explorer latency in a real browser, playback rate, and a loopback load test.

Builds (once, resumable) a small space whose landmark meshes are procedural chairs subdivided
twice (about 20k vertices each), serves it, and drives Debian's Chromium with Playwright:
- drag: the free-form point dragged along a path through several Voronoi cells; for every
  pointer move the page records the time from the event to the new vertices drawn (targets:
  median at most 25 ms plain, 45 ms with keep detail, on the 2-core CPU);
- playback: a shape-to-shape deformation, its frames sent over the socket as computed, played
  one per display refresh (target at least 50 frames/s), and the server's own frame rate;
- load: N clients x S seconds of drags, each over its own session socket (no browser): errors
  and latency spread (target: 0 errors, p95 at most 150 ms).
Also: the time from opening the page to its first shape drawn (target at most 3 s) and the
server's resident memory. Prints one table; --json writes the numbers; --screenshot saves the page.
``--space`` naming a finished space other than the default is served as it is (not rebuilt).

    python benchmarks/bench_explorer.py [--space runs/bench_explorer.space] [--screenshot F]
    python benchmarks/bench_explorer.py --space runs/paper_scale/chairs100.space --modes plain
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
import trimesh

from shapespace.explorer.server import make_server
from shapespace.generators import load_generator
from shapespace.landmarks.projection import quick_config
from shapespace.mapping.fem import FEMConfig
from shapespace.meshes import from_arrays
from shapespace.shapes import generate_family
from shapespace.space import Space, SpaceConfig
from shapespace.testing.browser import launch, map_to_page, metrics, open_explorer
from shapespace.testing.session_socket import Sock


def big_chairs(n: int):
    out = []
    for s in generate_family("chair", n, 40):
        v, f = s.vertices, s.faces
        for _ in range(2):
            v, f = trimesh.remesh.subdivide(v, f)
        out.append(from_arrays(v, f, name=s.name))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--space", type=Path, default=Path("runs/bench_explorer.space"))
    ap.add_argument("--moves", type=int, default=120)
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--load-seconds", type=float, default=30.0, help="seconds each load client drags")
    ap.add_argument("--screenshot", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--modes", default="plain,detail,blend",
                    help="drags to time, in this order: plain, detail (keep detail on), blend (switch blend 0.05)")
    a = ap.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads() - 1))  # as `shapespace explore`: a core for the browser
    if (a.space / "manifest.json").is_file() and a.space != ap.get_default("space"):
        space = Space.load(a.space)  # a space of the user's (e.g. chairs-100), as built
    else:
        meshes = big_chairs(6)
        cfg = SpaceConfig.quick()
        cfg.projection = quick_config(iterations=60, double_every=20, restarts=1)
        cfg.fem = FEMConfig(elements=600)
        space = Space.build(meshes, load_generator("chair"), a.space, cfg, generator_id="chair", progress=False)
    srv = make_server(space, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    nv = [m.n_vertices for m in space.meshes]
    print(f"space: {len(nv)} landmarks of {min(nv)}-{max(nv)} vertices, FEM {space.fem.n_nodes} nodes")

    from playwright.sync_api import sync_playwright

    res: dict = {"vertices": nv}
    with sync_playwright() as p:
        b = launch(p)
        pg = b.new_page(viewport={"width": 1366, "height": 768})
        t_open = time.perf_counter()
        open_explorer(pg, srv, timeout=60000)
        res["page_ready_s"] = time.perf_counter() - t_open  # navigation to the first shape drawn
        res["server_rss_mb"] = _rss_mb()
        def screen(q):
            pg.evaluate("window.scrollTo(0, 0)")  # a click on a control below may have scrolled the map
            return map_to_page(pg, q)

        # a tour: landmark 0 -> the others in turn, through the space (crosses Voronoi cells)
        pos = space.positions
        stops = np.unique(np.linspace(1, len(pos) - 1, min(len(pos) - 1, 6)).round().astype(int))
        tour = [pos[0]] + [pos[k] * 0.7 + pos.mean(0) * 0.3 for k in stops] + [pos[0]]
        pts = np.concatenate([np.linspace(tour[i], tour[i + 1], a.moves // (len(tour) - 1) + 1)[:-1]
                              for i in range(len(tour) - 1)])

        def drag(label: str) -> dict:
            """The tour, dragged at a user's pace, from landmark 0; its latencies."""
            pg.select_option("#resetSel", "0")
            pg.click("#resetBtn")
            pg.wait_for_function("shapespace.state().landmark === 0 && !shapespace.state().inflight", timeout=60000)
            first = len(metrics(pg, "latencies"))
            pg.mouse.move(*screen(pos[0]))
            pg.mouse.down()
            t0 = time.perf_counter()
            for q in pts:
                pg.mouse.move(*screen(q))
                pg.wait_for_function("!shapespace.state().inflight", timeout=30000)  # a user-paced drag
            pg.mouse.up()
            drag_s = time.perf_counter() - t0
            m = metrics(pg)
            lat = np.array(m["latencies"][first:])[1:]  # the first move warms up
            srv_ms = np.array(m["serverMs"][first:])[1:]
            draw_ms = np.array(m["drawMs"][first:])[1:]
            return {"mode": label, "moves": int(len(lat)), "median_ms": float(np.median(lat)),
                    "p90_ms": float(np.percentile(lat, 90)), "max_ms": float(lat.max()), "seconds": drag_s,
                    "server_median_ms": float(np.median(srv_ms)), "draw_median_ms": float(np.median(draw_ms))}

        def set_mode(mode: str, on: bool) -> None:
            """Turn the page's keep detail or switch blend (0.05) on or off, and wait for it."""
            if mode == "detail":
                (pg.check if on else pg.uncheck)("#detail")
                pg.wait_for_function(f"shapespace.state().detail === {'true' if on else 'false'}", timeout=60000)
            elif mode == "blend":
                pg.select_option("#blend", "0.05" if on else "0")
                pg.wait_for_function(f"shapespace.state().blend === {0.05 if on else 0}", timeout=60000)
            elif mode != "plain":
                raise SystemExit(f"unknown mode {mode!r} (plain, detail, blend)")

        res["drags"] = []
        for mode in a.modes.split(","):
            set_mode(mode, True)
            res["drags"].append(drag(mode))
            set_mode(mode, False)
        res["drag"] = res["drags"][0]
        # playback of a precomputed shape-to-shape deformation
        pg.mouse.click(*screen(pos[1]))
        pg.wait_for_function("shapespace.state().source === 1 && shapespace.metrics.shownLandmark === 1",
                             timeout=30000)
        pg.mouse.click(*screen(pos[2]))
        pg.wait_for_function("shapespace.metrics.playFps !== null", timeout=120000)
        res["playback_fps"] = float(metrics(pg, "playFps"))
        if a.screenshot:
            pg.screenshot(path=str(a.screenshot))
        b.close()

    # the server's own frame rate: a deformation's frames over a socket, from the op to the last frame
    with Sock(srv) as ws:
        ws.op("deform", source=1, target=2)  # warm up (caches, allocator)
        t0 = time.perf_counter()
        meta, frames = ws.op("deform", source=1, target=2)
        res["server_fps"] = float(len(frames) / (time.perf_counter() - t0))

    # load: N clients dragging for a while, each over its own socket
    lo, hi = space.bounds

    def client(c):
        rng = np.random.default_rng(c)
        times, errors = [], 0
        with Sock(srv, landmark=c % len(pos)) as ws:
            q = pos[c % len(pos)].copy()
            end = time.perf_counter() + a.load_seconds
            while time.perf_counter() < end:  # a drag: small random steps, kept inside the box
                q = np.clip(q + rng.normal(0, 0.012, 2) * (hi - lo).max(), lo, hi)
                t = time.perf_counter()
                out = ws.op("move", x=float(q[0]), y=float(q[1]))
                errors += not (isinstance(out, tuple) and out[0]["type"] == "state")
                times.append(time.perf_counter() - t)
        return times, errors

    t0 = time.perf_counter()
    with ThreadPoolExecutor(a.clients) as ex:
        out = list(ex.map(client, range(a.clients)))
    wall = time.perf_counter() - t0
    times = np.concatenate([o[0] for o in out]) * 1000
    res["load"] = {"clients": a.clients, "seconds": a.load_seconds, "moves": int(len(times)),
                   "errors": int(sum(o[1] for o in out)), "median_ms": float(np.median(times)),
                   "p95_ms": float(np.percentile(times, 95)), "max_ms": float(times.max()),
                   "moves_per_s": float(len(times) / wall)}
    srv.shutdown()

    res["server_rss_after_load_mb"] = _rss_mb()
    L, base_ms = res["load"], res["drags"][0]["median_ms"]
    print(f"space {a.space}: {len(pos)} landmarks; page ready in {res['page_ready_s']:.2f} s (target <= 3 s); "
          f"server resident memory {res['server_rss_mb']:.0f} MB with the page open, "
          f"{res['server_rss_after_load_mb']:.0f} MB after the load test")
    for d in res["drags"]:
        print(f"browser drag, {d['mode']} ({d['moves']} pointer moves, ~{max(nv)}-vertex meshes, several Voronoi "
              f"switches): median {d['median_ms']:.1f} ms ({d['median_ms'] / base_ms:.2f}x {res['drags'][0]['mode']}), "
              f"p90 {d['p90_ms']:.1f} ms, max {d['max_ms']:.1f} ms (targets: median <= 25 ms plain, <= 45 ms keep detail); of which server (flow) "
              f"median {d['server_median_ms']:.1f} ms, page normals + draw median {d['draw_median_ms']:.1f} ms")
    print(f"playback in the page: {res['playback_fps']:.1f} frames/s (target >= 50; headless Chromium's software "
          f"WebGL draws them); the server sends a deformation's frames at {res['server_fps']:.1f} frames/s "
          "(op to last frame, over the socket)")
    print(f"load: {L['clients']} clients x {L['seconds']:g} s of drags ({L['moves']} moves): {L['errors']} errors, "
          f"median {L['median_ms']:.1f} ms, p95 {L['p95_ms']:.1f} ms (target <= 150), max {L['max_ms']:.1f} ms, "
          f"{L['moves_per_s']:.1f} moves/s overall")
    if a.json:
        a.json.write_text(json.dumps(res, indent=2))


def _rss_mb() -> float:
    """This process's resident memory now (the server runs in it), MB."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


if __name__ == "__main__":
    main()
