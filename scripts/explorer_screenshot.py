"""The explorer screenshot of the README: serve a .space, walk the point through a few cells in
headless Chromium, save the page.

    python scripts/explorer_screenshot.py runs/chairs22.space docs/images/explorer.png
"""

from __future__ import annotations

import sys
import threading

import numpy as np

from shapespace.explorer.server import make_server
from shapespace.space import Space


def main(space_path: str, out: str) -> None:
    from playwright.sync_api import sync_playwright

    space = Space.load(space_path)
    srv = make_server(space, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                              args=["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                                    "--enable-unsafe-swiftshader"])
        pg = b.new_page(viewport={"width": 1200, "height": 740})
        pg.goto(f"http://127.0.0.1:{srv.server_address[1]}/")
        pg.wait_for_function("window.explorer && window.explorer.version > 0", timeout=60000)
        box = pg.locator("#map").bounding_box()

        def screen(q):
            x, y = pg.evaluate("(p) => { const v = explorer.view, m = document.getElementById('map');"
                               " return [m.width/2 + (p[0]-v.cx)*v.scale, m.height/2 - (p[1]-v.cy)*v.scale]; }",
                               [float(q[0]), float(q[1])])
            return box["x"] + x, box["y"] + y

        pos = space.positions
        far = int(np.argmax(((pos - pos[0]) ** 2).sum(1)))
        mid = pos.mean(axis=0)
        pts = np.concatenate([np.linspace(pos[0], mid, 20), np.linspace(mid, 0.6 * pos[far] + 0.4 * mid, 20)])
        pg.mouse.move(*screen(pos[0]))
        pg.mouse.down()
        for q in pts:
            pg.mouse.move(*screen(q))
            pg.wait_for_function("!explorer.inflight", timeout=30000)
        pg.mouse.up()
        pg.wait_for_timeout(300)
        pg.screenshot(path=out)
        b.close()
    srv.shutdown()


if __name__ == "__main__":
    main(*sys.argv[1:3])
