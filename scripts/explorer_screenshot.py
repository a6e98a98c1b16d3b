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
from shapespace.testing.browser import launch, map_to_page, open_explorer


def main(space_path: str, out: str) -> None:
    from playwright.sync_api import sync_playwright

    space = Space.load(space_path)
    srv = make_server(space, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    with sync_playwright() as p:
        b = launch(p)
        pg = b.new_page(viewport={"width": 1366, "height": 768})  # a common laptop screen
        open_explorer(pg, srv, timeout=60000)
        def screen(q):
            return map_to_page(pg, q)

        pos = space.positions
        far = int(np.argmax(((pos - pos[0]) ** 2).sum(1)))
        mid = pos.mean(axis=0)
        pts = np.concatenate([np.linspace(pos[0], mid, 20), np.linspace(mid, 0.6 * pos[far] + 0.4 * mid, 20)])
        pg.mouse.move(*screen(pos[0]))
        pg.mouse.down()
        for q in pts:
            pg.mouse.move(*screen(q))
            pg.wait_for_function("!shapespace.state().inflight", timeout=30000)
        pg.mouse.up()
        pg.wait_for_timeout(300)
        pg.screenshot(path=out)
        b.close()
    srv.shutdown()


if __name__ == "__main__":
    main(*sys.argv[1:3])
