"""Driving the explorer page from Python with Playwright and Debian's Chromium (tests,
benchmarks, the README screenshot). Playwright is a test dependency: imported lazily.

Playwright's own browser download cannot work offline, so this uses /usr/bin/chromium,
headless, with software WebGL.
"""

from __future__ import annotations

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--enable-unsafe-swiftshader"]


def launch(playwright):
    """A headless Chromium browser from a ``sync_playwright()`` context."""
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)


def map_to_page(page, point) -> tuple[float, float]:
    """Page coordinates (for ``page.mouse``) of a 2D space point on the explorer's map canvas."""
    box = page.locator("#map").bounding_box()
    x, y = page.evaluate("(p) => { const v = explorer.view, m = document.getElementById('map');"
                         " return [m.width / 2 + (p[0] - v.cx) * v.scale, m.height / 2 - (p[1] - v.cy) * v.scale]; }",
                         [float(point[0]), float(point[1])])
    return box["x"] + x, box["y"] + y
