"""Driving the explorer page from Python with Playwright and Debian's Chromium: the explorer
tests, ``benchmarks/bench_explorer.py`` and ``scripts/explorer_screenshot.py`` share it.
Playwright is a test dependency (the ``test`` extra): the callers import it, not this module.

Playwright's own browser download cannot work offline, so this uses /usr/bin/chromium,
headless, with software WebGL.

The page's API needs the server's per-launch token, which the page reads from its address:
open it at ``srv.url`` (``open_explorer``), not at the bare host and port.

The page exposes read-only views for this module as ``window.shapespace``: ``metrics`` (the
measurements: meshes drawn, fingerprint of the shown vertices, map draws, latencies, playback
rate, errors), ``state()`` (a copy of the app state: session, landmark, point, trail, source,
target, frame count, inflight) and ``mapToClient(p)``.
"""

from __future__ import annotations

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--enable-unsafe-swiftshader"]

#: a page that has drawn its first mesh and its map
READY = "window.shapespace && shapespace.metrics.version > 0 && shapespace.metrics.mapDraws > 0"


def launch(playwright):
    """A headless Chromium browser from a ``sync_playwright()`` context."""
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)


def wait_ready(page, timeout: float = 30000) -> None:
    """Wait until the explorer page has drawn its first mesh and map."""
    page.wait_for_function(READY, timeout=timeout)


def open_explorer(page, srv, timeout: float = 30000) -> None:
    """Open the explorer of the server ``srv`` (from ``make_server``) at its address with the
    token, and wait until it is ready."""
    page.goto(srv.url)
    wait_ready(page, timeout)


def metrics(page, key: str | None = None):
    """The page's measurements (a dict), or one of them."""
    return page.evaluate("(k) => k === null ? shapespace.metrics : shapespace.metrics[k]", key)


def state(page, key: str | None = None):
    """A copy of the page's app state (a dict), or one field of it."""
    return page.evaluate("(k) => { const s = shapespace.state(); return k === null ? s : s[k]; }", key)


def map_to_page(page, point) -> tuple[float, float]:
    """Page coordinates (for ``page.mouse``) of a 2D space point on the explorer's map canvas."""
    x, y = page.evaluate("(p) => shapespace.mapToClient(p)", [float(point[0]), float(point[1])])
    return x, y


def drag_map(page, a, b, moves: int, to_page=map_to_page, upto: float = 1.0, pause_ms: int = 30) -> None:
    """Drag the mouse on the map from the space point ``a`` (2,) towards ``b`` (2,), ``upto`` of
    the way, in ``moves`` steps ``pause_ms`` apart, as a user's hand would; ``to_page`` turns a
    space point into page coordinates."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    page.mouse.move(*to_page(page, a))
    page.mouse.down()
    for t in np.linspace(0, upto, moves + 1)[1:]:
        page.mouse.move(*to_page(page, a * (1 - t) + b * t))
        page.wait_for_timeout(pause_ms)
    page.mouse.up()
