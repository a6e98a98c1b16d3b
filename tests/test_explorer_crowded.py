"""The explorer's map with many landmarks (issue 37): names thinned by zoom level, never
overlapping; every dot drawn; a search that finds a landmark by name and walks there."""

import re
import threading

import numpy as np
import pytest

from shapespace.explorer.server import make_server
from shapespace.testing.browser import map_to_page, open_explorer, state
from shapespace.testing.browser_tests import chromium_page
from spaces import CROWDED

#: the landmarks of ``crowded`` (conftest.py): 64 procedural chairs under a tiny random generator
#: (what is tested is the map's crowding, not the shapes)
N = CROWDED


@pytest.fixture(scope="module")
def crowded_server(crowded):
    srv = make_server(crowded, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    yield srv
    srv.shutdown()
    srv.server_close()


#: every fillText on the map canvas since its last clear (a draw starts with one), with the ink
#: box of the text as the browser measures it: what is on the screen, whatever map.js reports
RECORD_TEXT = """(() => {
  const P = CanvasRenderingContext2D.prototype, fill = P.fillText, clear = P.clearRect;
  window.mapTexts = [];
  P.clearRect = function (...a) { if (this.canvas.id === 'map') window.mapTexts = []; return clear.apply(this, a); };
  P.fillText = function (t, x, y, ...r) {
    if (this.canvas.id === 'map') {
      const m = this.measureText(t);
      window.mapTexts.push({name: t, x, y, left: x - m.actualBoundingBoxLeft, right: x + m.actualBoundingBoxRight,
                            top: y - m.actualBoundingBoxAscent, bottom: y + m.actualBoundingBoxDescent});
    }
    return fill.call(this, t, x, y, ...r);
  };
})()"""

#: canvas pixels of the space points ps, and the canvas's size
TO_CANVAS = """(ps) => { const c = document.getElementById('map'), r = c.getBoundingClientRect();
  return {size: [c.width, c.height], at: ps.map((p) => { const [x, y] = shapespace.mapToClient(p);
    return [(x - r.left) * c.width / r.width, (y - r.top) * c.height / r.height]; })}; }"""


#: the map's pixels follow its displayed size (after a resize)
SETTLED = ("(() => { const m = document.getElementById('map');"
           " return m.width === m.clientWidth && m.height === m.clientHeight; })()")


def _overlapping(texts):
    """The pairs of drawn texts whose ink boxes overlap."""
    return [(a["name"], b["name"]) for i, a in enumerate(texts) for b in texts[i + 1:]
            if a["left"] < b["right"] and b["left"] < a["right"] and a["top"] < b["bottom"] and b["top"] < a["bottom"]]


def _texts(pg):
    return pg.evaluate("window.mapTexts")


def _in_canvas(pg, space):
    """The landmarks whose dots are inside the canvas (10 px in from its edges) in its current view."""
    got = pg.evaluate(TO_CANVAS, space.positions.tolist())
    (w, h), at = got["size"], np.asarray(got["at"])
    return {k for k, (x, y) in enumerate(at) if 10 <= x <= w - 10 and 10 <= y <= h - 10}


def _wheel(pg, at, dy):
    """A wheel turn over the page point ``at``; waits for the map's new scale."""
    before = pg.evaluate("shapespace.mapView().scale")
    pg.mouse.move(*at)
    pg.mouse.wheel(0, dy)
    pg.wait_for_function(f"shapespace.mapView().scale !== {before}", timeout=10000)
    pg.wait_for_timeout(50)  # the wheel's draw is synchronous; let any later event land
    return pg.evaluate("shapespace.mapView().scale") / before


def _wait_at(pg, k, name):
    """Wait until landmark k is the source and the current landmark, its mesh shown (named)."""
    pg.wait_for_function("([k, name]) => { const s = shapespace.state(); return s.landmark === k && s.source === k"
                         " && document.getElementById('label').textContent === name; }", arg=[k, name], timeout=30000)


def test_names_thinned_by_zoom_and_search_walks_to_a_landmark(crowded, crowded_server):
    space = crowded
    names = space.names
    assert len(names) == N
    with chromium_page(1366, 768) as (pg, errors):
        pg.add_init_script(RECORD_TEXT)
        open_explorer(pg, crowded_server)

        # 1. the default (fitted) view: no two drawn names overlap, and some are left out
        texts = _texts(pg)
        assert _overlapping(texts) == []
        drawn = [t["name"] for t in texts]
        assert len(drawn) == len(set(drawn)) and set(drawn) <= set(names)
        assert 10 <= len(drawn) < N, len(drawn)  # thinned, not gone
        # the page's own account of them (its debug hook) is what was drawn
        hook = pg.evaluate("shapespace.mapLabels()")
        assert [(h["name"], round(h["left"], 3)) for h in hook] == [(t["name"], round(t["x"], 3)) for t in texts]
        # ... and every landmark's dot is drawn, named or not (dark at its centre)
        got = pg.evaluate(TO_CANVAS, space.positions.tolist())
        dark = pg.evaluate("(at) => { const c = document.getElementById('map').getContext('2d');"
                           " return at.map(([x, y]) => {"
                           " const d = c.getImageData(Math.round(x), Math.round(y), 1, 1).data;"
                           " return d[0] + d[1] + d[2]; }); }", got["at"])
        assert max(dark) < 3 * 90, dark
        assert all(0 <= x < got["size"][0] and 0 <= y < got["size"][1] for x, y in got["at"])
        before = {t["name"] for t in texts}
        # ... and in the smallest side-by-side layout (the map 476 px square): fewer, still apart
        pg.set_viewport_size({"width": 1024, "height": 640})
        pg.wait_for_function(f"{SETTLED} && window.mapTexts.length !== {len(texts)}", timeout=10000)
        small = _texts(pg)
        assert _overlapping(small) == [] and 10 <= len(small) < len(texts), len(small)
        pg.set_viewport_size({"width": 1366, "height": 768})
        pg.wait_for_function(f"{SETTLED} && window.mapTexts.length === {len(texts)}", timeout=10000)
        again = _texts(pg)  # the same names at the same places again
        assert [t["name"] for t in again] == [t["name"] for t in texts]
        assert np.allclose([[t["x"], t["y"]] for t in again], [[t["x"], t["y"]] for t in texts], atol=1e-6)

        # 2. a wheel zoom about the map's centre (about 2x): more names among the landmarks
        # still in view, none overlapping
        w, h = got["size"]
        rect = pg.evaluate("(() => { const r = document.getElementById('map').getBoundingClientRect();"
                           " return [r.left, r.top, r.width, r.height]; })()")
        centre = (rect[0] + rect[2] / 2, rect[1] + rect[3] / 2)
        assert _wheel(pg, centre, -700) > 1.5
        texts = _texts(pg)
        assert _overlapping(texts) == []
        seen = {names[k] for k in _in_canvas(pg, space)}
        now = {t["name"] for t in texts}
        assert len(now & seen) > len(before & seen), (len(now & seen), len(before & seen))

        # 3. a pan (a drag from empty map) moves the names with their dots: the same names, at
        # the same offsets from their dots (the layout depends on the zoom only: no flicker)
        dots = np.asarray(pg.evaluate(TO_CANVAS, space.positions.tolist())["at"])
        px, py = pg.evaluate(TO_CANVAS, [state(pg, "point")])["at"][0]
        # start the drag away from the current point (a drag there walks it) and from any dot
        start = next((x, y) for x in np.linspace(60, w - 60, 9) for y in np.linspace(60, h - 60, 9)
                     if np.hypot(x - px, y - py) > 30 and np.hypot(*(dots - [x, y]).T).min() > 15)
        page_at = lambda x, y: (rect[0] + x * rect[2] / w, rect[1] + y * rect[3] / h)  # noqa: E731
        pg.mouse.move(*page_at(*start))
        pg.mouse.down()
        for t in np.linspace(0, 1, 5)[1:]:
            pg.mouse.move(*page_at(start[0] + 40 * t, start[1] + 25 * t))
        pg.mouse.up()
        shift = np.asarray(pg.evaluate(TO_CANVAS, space.positions.tolist())["at"]) - dots
        assert np.allclose(shift, shift[0], atol=1e-6) and np.abs(shift[0]).max() > 20  # a pan, not a zoom
        shift = shift[0]
        assert state(pg, "source") is None and state(pg, "trail") == [state(pg, "point")]  # nothing walked
        moved = {t["name"]: t for t in _texts(pg)}
        inside = lambda t, dx=0.0, dy=0.0: (0 <= t["left"] + dx and t["right"] + dx <= w  # noqa: E731
                                            and 0 <= t["top"] + dy and t["bottom"] + dy <= h)
        kept = [t for t in texts if inside(t) and inside(t, *shift)]  # in the canvas before and after
        assert len(kept) >= 5
        for t in kept:
            assert t["name"] in moved and np.allclose([moved[t["name"]]["x"] - t["x"], moved[t["name"]]["y"] - t["y"]],
                                                      shift, atol=1e-6), t
        # ... and no name appears inside the canvas but where one was left out before the pan
        was = {t["name"] for t in texts}
        assert all(n in was for n, t in moved.items() if inside(t) and inside(t, *-shift)), moved.keys() - was

        # 4. zoomed in far (about 16x, over the two closest landmarks): every landmark in view
        # is named, the closest two included
        d = np.linalg.norm(space.positions[:, None] - space.positions[None], axis=-1) + np.eye(N) * 9
        i, j = (int(v) for v in np.unravel_index(np.argmin(d), d.shape))
        zoomed = pg.evaluate("shapespace.mapView().scale")
        pg.click("#fit")  # back to the whole map (the pair in view), then each turn over the pair
        pg.wait_for_function(f"Math.abs(shapespace.mapView().scale - {zoomed}) > 1", timeout=10000)
        for _ in range(3):
            assert _wheel(pg, map_to_page(pg, (space.positions[i] + space.positions[j]) / 2), -700) > 1.5
        texts = _texts(pg)
        assert _overlapping(texts) == []
        seen = {names[k] for k in _in_canvas(pg, space)}
        assert {names[i], names[j]} <= seen and seen <= {t["name"] for t in texts}, seen - {t["name"] for t in texts}

        # 5. the search: a case-insensitive part of the names offers the matches as a list
        far = int(np.argmax(np.linalg.norm(space.positions - space.positions[i], axis=1)))
        assert far not in _in_canvas(pg, space)  # out of the zoomed view
        stem = names[far][:-1]  # e.g. "chair_003": ten names
        pg.click("#search")
        pg.keyboard.type(stem.upper()[2:])
        pg.wait_for_selector("#searchList:not(.hidden)", timeout=5000)
        offered = pg.locator("#searchList li[data-landmark]").all_inner_texts()
        assert offered and all(stem.lower()[2:] in o.lower() for o in offered)
        assert set(offered) == {n for n in names if stem[2:].lower() in n.lower()}
        # no line of the page lists more than two landmarks (the list is one name a line)
        lines = pg.evaluate("document.body.innerText").split("\n")
        assert max(len(re.findall(r"chair_\d{4}", line)) for line in lines) <= 2
        # a click on a match walks there: as a click on its dot, it is the source and the point
        # is at it, the map panned to show it
        pg.locator("#searchList li", has_text=names[far]).click()
        _wait_at(pg, far, names[far])
        assert np.allclose(state(pg, "point"), space.positions[far], atol=1e-6)
        assert far in _in_canvas(pg, space) and names[far] in {t["name"] for t in _texts(pg)}
        assert pg.locator("#searchList").is_hidden()

        # 6. many matches are cut to ten and a count; the arrow keys and Enter pick one; a name
        # typed whole comes first
        pg.fill("#search", "CHAIR")
        offered = pg.locator("#searchList li[data-landmark]").all_inner_texts()
        assert len(offered) == 10 and "54 more" in pg.locator("#searchList li.more").inner_text()
        pg.fill("#search", "air_001")
        pg.keyboard.press("ArrowDown")
        pg.keyboard.press("ArrowDown")
        assert pg.locator("#searchList li.active").inner_text() == "chair_0012"
        pg.keyboard.press("Enter")
        _wait_at(pg, 12, "chair_0012")
        pg.fill("#search", names[i].upper())
        assert pg.locator("#searchList li[data-landmark]").first.inner_text() == names[i]
        pg.keyboard.press("Enter")
        _wait_at(pg, i, names[i])
        assert np.allclose(state(pg, "point"), space.positions[i], atol=1e-6)
        assert not errors, errors
