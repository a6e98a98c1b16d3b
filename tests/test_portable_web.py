"""The static web page of a baked space (``shapespace.portable.write_page``), served by a plain
``http.server`` and driven in Chromium: it draws from the bake's files alone, and the meshes it
shows are the library's (``Space.mesh_at``) within the bake's error."""

import functools
import io
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np
import pytest
from PIL import Image

from shapespace.errors import InputError
from shapespace.portable import write_page
from shapespace.portable.web import EXPLORER_STATIC, STATIC, page_files
from shapespace.space.bake import BakeConfig, bake_space, mesh_from
from shapespace.space.bake_folder import read_bake, write_bake
from shapespace.testing.browser import launch
from shapespace.testing.browser_tests import sync_playwright_or_skip

#: a coarse bake of the stored box space (about 3 s), well within the default error budget
CONFIG = BakeConfig(step=1 / 8, refinements=0, check_points=8)
#: the shown vertices must match the library's within this fraction of the mesh's bbox diagonal
TOL = 0.01


@pytest.fixture(scope="module")
def baked(boxes, tmp_path_factory):
    """(space, bake folder with the page, its manifest): the stored box space, baked."""
    tmp, space = tmp_path_factory.mktemp("portable"), boxes
    write_bake(space, bake_space(space, CONFIG, progress=False), tmp / "web", progress=False)
    written = write_page(tmp / "web")
    assert [p.relative_to(tmp / "web").as_posix() for p in written] == list(page_files())
    return space, tmp / "web", read_bake(tmp / "web")


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def site(baked):
    """The bake folder served by a plain static file server: its base URL."""
    srv = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=str(baked[1])))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/"
    srv.shutdown()
    srv.server_close()


@pytest.fixture(scope="module")
def browser():
    sync_playwright = sync_playwright_or_skip()
    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


@pytest.fixture()
def page(browser, site):
    """The page at 1366x768, ready (space.json and the first mesh loaded); afterwards: no page
    error, no console error, no failed or refused request, nothing in ``bake.errors``."""
    pg = browser.new_page(viewport={"width": 1366, "height": 768})
    log = {"errors": [], "requests": [], "failed": [], "sockets": []}
    pg.on("pageerror", lambda e: log["errors"].append(str(e)))
    pg.on("console", lambda m: m.type == "error" and log["errors"].append(m.text))
    pg.on("request", lambda r: log["requests"].append(r.url))
    pg.on("websocket", lambda w: log["sockets"].append(w.url))
    pg.on("requestfailed", lambda r: log["failed"].append(f"{r.url}: {r.failure}"))
    pg.on("response", lambda r: r.status >= 400 and log["failed"].append(f"{r.url}: {r.status}"))
    pg.goto(site)
    pg.wait_for_function("window.bake && bake.ready", timeout=20000)
    pg.log = log
    yield pg
    assert not pg.evaluate("bake.errors"), pg.evaluate("bake.errors")
    assert not log["errors"] and not log["failed"] and not log["sockets"], log
    pg.close()


def _shown(pg) -> np.ndarray:
    return np.asarray(pg.evaluate("bake.positions()"), dtype=np.float64).reshape(-1, 3)


def _vertex_map(folder: Path, record: dict) -> np.ndarray:
    """(N,) the working vertex of each GLB vertex (the bake's int32 map in the landmark's .bin)."""
    m = record["map"]
    return np.frombuffer((folder / record["data"]).read_bytes(), "<i4", count=m["count"], offset=m["offset"])


def _error(space, folder, manifest, k: int, shown: np.ndarray, working: np.ndarray) -> float:
    """The largest distance between the page's vertices of landmark k (GLB frame) and the
    library's (working frame), as a fraction of k's bbox diagonal in the file's frame."""
    file_v = space.meshes[k].normalization.invert(working)
    vmap = _vertex_map(folder, manifest["landmarks"][k])
    assert len(shown) == len(vmap) == manifest["landmarks"][k]["vertices"]
    rest = space.meshes[k].normalization.invert(space.meshes[k].vertices)
    return float(np.linalg.norm(shown - file_v[vmap], axis=1).max() / np.linalg.norm(np.ptp(rest, axis=0)))


def test_page_draws_from_its_folder_alone(page, site, baked):
    space, folder, manifest = baked
    pg = page
    # the map: its canvas drawn, the Voronoi cells filling much of it
    filled = pg.evaluate("(() => { const c = document.getElementById('map'), d = c.getContext('2d')"
                         ".getImageData(0, 0, c.width, c.height).data; let n = 0;"
                         " for (let i = 0; i < d.length; i += 4)"
                         "   if (d[i + 3] > 0 && (d[i] < 250 || d[i + 1] < 250)) n++;"
                         " return n / (c.width * c.height); })()")
    assert filled > 0.2
    assert pg.evaluate("bake.mapDraws()") > 0
    # the 3D view: a WebGL canvas showing the mesh of the first landmark
    assert pg.evaluate("(() => { const c = document.querySelector('#view canvas');"
                       " return !!c && !!c.getContext('webgl2'); })()")
    shot = np.asarray(Image.open(io.BytesIO(pg.locator("#view canvas").screenshot())).convert("L"))
    assert (shot < 235).mean() > 0.05
    assert pg.locator("#label").inner_text() == space.names[0]
    # side by side at 1366x768: the map left of the 3D view, both on the first screen
    m, v = pg.locator("#map").bounding_box(), pg.locator("#view").bounding_box()
    assert m["x"] + m["width"] <= v["x"] and m["y"] + m["height"] <= 768 and v["y"] + v["height"] <= 768
    # a landmark's thumbnail on hover
    pg.mouse.move(*pg.evaluate("(p) => bake.mapToClient(p)", space.positions[2].tolist()))
    pg.wait_for_function("(() => { const t = document.getElementById('thumb');"
                         " return !t.classList.contains('hidden') && t.complete && t.naturalWidth > 0; })()",
                         timeout=10000)
    pg.wait_for_function("bake.state().loaded.length === %d" % len(space.names), timeout=10000)
    # every request was for a file of the folder, from its server (and no socket opened)
    served = set()
    for url in pg.log["requests"]:
        u = urlsplit(url)
        assert url.startswith(site), url
        rel = unquote(u.path).lstrip("/") or "index.html"
        assert (folder / rel).is_file(), url
        served.add(rel)
    assert {"index.html", "space.json", "vendor/three.module.js", "landmarks/0.glb", "landmarks/0.bin",
            "thumbs/2.png"} <= served


def test_drag_shows_the_librarys_mesh(page, baked):
    space, folder, manifest = baked
    pg = page
    # a real drag of the black point from landmark 0 along its edge towards landmark 3
    a, b = space.positions[0], space.positions[3]
    to_client = lambda p: pg.evaluate("(p) => bake.mapToClient(p)", [float(p[0]), float(p[1])])
    pg.mouse.move(*to_client(a))
    pg.mouse.down()
    for t in np.linspace(0, 0.35, 8)[1:]:
        pg.mouse.move(*to_client(a + t * (b - a)))
    pg.mouse.up()
    st = pg.evaluate("bake.state()")
    assert st["mode"] == "walk" and st["landmark"] == 0 and st["ghost"] is None
    x = np.asarray(st["point"])
    assert np.linalg.norm(x - (a + 0.35 * (b - a))) < 0.02 * space.diameter  # where the pointer went
    assert len(st["weights"]) == manifest["landmarks"][0]["modes"]
    k, v = space.mesh_at(x)
    assert k == 0
    shown = _shown(pg)
    err = _error(space, folder, manifest, k, shown, v)
    moved = _error(space, folder, manifest, k, shown, space.meshes[k].vertices)
    assert err < TOL and moved > 3 * err, (err, moved)  # the mesh moved, and as the library's did
    assert pg.evaluate("bake.lastDragMs") > 0 and len(pg.evaluate("bake.dragMs")) >= 7
    # moveTo elsewhere: inside a triangle, another cell
    c = space.positions[space.triangles[2]].mean(axis=0)
    st = pg.evaluate("([x, y]) => bake.moveTo(x, y)", c.tolist())
    k, v = space.mesh_at(np.asarray(st["point"]))
    assert st["landmark"] == k
    assert _error(space, folder, manifest, k, _shown(pg), v) < TOL
    assert pg.locator("#label").inner_text() == space.names[k]


def _set_t(pg, t: float) -> None:
    pg.evaluate("(t) => { const s = document.getElementById('t'); s.value = String(t);"
                " s.dispatchEvent(new Event('input', { bubbles: true })); }", t)
    pg.wait_for_function("(t) => Math.abs(bake.state().t - t) < 1e-6", arg=t, timeout=10000)


def test_shape_to_shape_slider(page, baked):
    space, folder, manifest = baked
    pg = page
    pg.select_option("#source", "1")
    pg.wait_for_function("bake.state().mode === 'edge' && bake.state().source === 1", timeout=10000)
    j = int(manifest["landmarks"][1]["edges"][-1]["to"])
    pg.select_option("#target", str(j))
    pg.wait_for_function("(j) => bake.state().target === j", arg=j, timeout=10000)
    _set_t(pg, 0.0)
    rest = _shown(pg)
    _set_t(pg, 0.6)
    st = pg.evaluate("bake.state()")
    assert st["landmark"] == 1 and st["ghost"] is None
    a, b = space.positions[1], space.positions[j]
    assert np.allclose(st["point"], a + 0.6 * (b - a))
    mid = _shown(pg)
    # the source's mesh brought along the segment (past its cell's boundary), as the library does
    err = _error(space, folder, manifest, 1, mid, mesh_from(space, 1, a + 0.6 * (b - a)))
    assert err < TOL
    assert np.abs(mid - rest).max() > 3 * err * np.linalg.norm(np.ptp(rest, axis=0))  # the slider moved it
    _set_t(pg, 1.0)
    assert np.abs(_shown(pg) - mid).max() > 0


def _near_boundary(space, d: float):
    """(i, j, x): a point x of landmark i's cell at distance d from its boundary with j, on the
    Delaunay edge (i, j), where j's boundary is the nearest (the explorer's rule)."""
    P = space.positions
    for i, j in space.edges:
        for i, j in ((i, j), (j, i)):
            u = (P[j] - P[i]) / np.linalg.norm(P[j] - P[i])
            x = (P[i] + P[j]) / 2 - u * d
            d2 = ((P - x) ** 2).sum(1)
            sep = np.linalg.norm(P - P[i], axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                delta = (d2 - d2[i]) / (2 * sep)
            delta[i] = np.inf
            if d2.argmin() == i and delta.argmin() == j:
                return int(i), int(j), x
    raise AssertionError("no edge whose midpoint region is its own cells' boundary")


def test_blend_shows_a_ghost_near_a_boundary(page, baked):
    space, folder, manifest = baked
    pg = page
    band = manifest["band"]
    values = pg.eval_on_selector_all("#blend option", "os => os.map(o => Number(o.value))")
    assert values[0] == 0 and max(values) <= band + 1e-9 and len(values) > 1
    b = 0.05 if 0.05 in values else max(values)
    # a point of a cell i a quarter of the band from its boundary with j, j's the nearest boundary
    k, j, x = _near_boundary(space, 0.25 * b * space.diameter)
    st = pg.evaluate("([x, y]) => bake.moveTo(x, y)", x.tolist())
    assert st["landmark"] == k and st["ghost"] is None  # blend off: one mesh
    pg.select_option("#blend", str(b))
    pg.wait_for_function("bake.state().ghost !== null", timeout=10000)
    st = pg.evaluate("bake.state()")
    assert st["blend"] == pytest.approx(b)
    g = st["ghost"]
    assert g["landmark"] == j
    assert g["opacity"] == pytest.approx(0.5 * (1 - 0.25), abs=1e-6)
    shown = pg.evaluate("bake.shown()")
    assert [(s["landmark"], round(s["opacity"], 6)) for s in shown] == [(k, round(1 - g["opacity"], 6)),
                                                                         (j, round(g["opacity"], 6))]
    assert "·" in pg.locator("#label").inner_text()
    # the ghost is the neighbour's mesh at x, as the library brings it there
    ghost = np.asarray(pg.evaluate("bake.positions('ghost')"), dtype=np.float64).reshape(-1, 3)
    assert _error(space, folder, manifest, j, ghost, mesh_from(space, j, x)) < TOL
    # out of the band: the ghost goes
    st = pg.evaluate("([x, y]) => bake.moveTo(x, y)", space.positions[k].tolist())
    assert st["ghost"] is None and len(pg.evaluate("bake.shown()")) == 1


def test_write_page_needs_a_bake_and_fetches_nothing_outside(tmp_path):
    with pytest.raises(InputError, match="no space.json"):
        write_page(tmp_path)
    # the page's files (its own, and the explorer's modules it shares) name no other site: every
    # URL they use is relative to the folder
    for name, src in page_files().items():
        if name.startswith("vendor/"):  # three.js's own
            continue
        text = src.read_text(encoding="utf-8")
        assert "http://" not in text and "https://" not in text and "//cdn" not in text, name
    # the map is the explorer's module itself, not a fork of it in the package
    assert page_files()["map.js"] == EXPLORER_STATIC / "map.js" and not (STATIC / "map.js").exists()
