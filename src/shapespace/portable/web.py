"""The static web page of a baked space (``shapespace export SPACE --web DIR``).

``write_page(bake_dir)`` copies the page into a bake folder (``space.bake_folder.write_bake``), so
the folder is the whole site: it works from any static file host or a plain
``python -m http.server`` (no shapespace, no Python, no token, no socket), and every request the
page makes is for a file of the folder (no CDN). It writes, next to the bake's own files::

    index.html            the page (an importmap maps 'three' to vendor/three.module.js)
    page.js               the app: state, controls, ``window.bake`` for tests and benchmarks
    map.js                the 2D map drawn from space.json (cells, edges, names, thumbnails): the
                          explorer's own module (explorer/static/map.js), copied as it is
    morph.js              the bake's arithmetic: grid (bilinear) and edge (linear) weights, blend
    view3d.js             the 3D view: the landmarks' GLBs, their morph target weights
    stage.js              the 3D view's renderer, camera, lights, orbit controls: the explorer's
                          own module (explorer/static/stage.js), copied as it is
    style.css             the layout (map and mesh side by side from 1024 px wide)
    vendor/three.module.js, vendor/OrbitControls.js, vendor/loaders/GLTFLoader.js,
    vendor/utils/BufferGeometryUtils.js, vendor/LICENSE   three.js (MIT), the explorer's copy

Every file is written atomically; files of the same names already there are replaced.
"""

from __future__ import annotations

from pathlib import Path

from shapespace.errors import InputError
from shapespace.store import write_bytes

#: the page's own files
STATIC = Path(__file__).resolve().parent / "static"
PAGE_FILES = ("index.html", "page.js", "morph.js", "view3d.js", "style.css")
#: the explorer's front end: the page shares these modules of it (one copy in the package; they
#: import nothing outside this list), copied to the site's root
EXPLORER_STATIC = Path(__file__).resolve().parents[1] / "explorer" / "static"
SHARED_FILES = ("map.js", "stage.js")
#: the explorer's vendored three.js (the page uses these modules of it)
VENDOR = EXPLORER_STATIC / "vendor"
VENDOR_FILES = ("three.module.js", "OrbitControls.js", "loaders/GLTFLoader.js", "utils/BufferGeometryUtils.js",
                "LICENSE")


def page_files() -> dict[str, Path]:
    """Path in the site (POSIX, relative) -> source file, for every file ``write_page`` copies."""
    files = {name: STATIC / name for name in PAGE_FILES}
    files.update({name: EXPLORER_STATIC / name for name in SHARED_FILES})
    files.update({f"vendor/{name}": VENDOR / name for name in VENDOR_FILES})
    return files


def write_page(bake_dir: str | Path) -> list[Path]:
    """Copy the static page and its three.js modules into the bake folder ``bake_dir`` (it must
    hold the bake's ``space.json``); returns the paths written, in ``page_files()`` order.
    InputError when the folder is not a bake or a file of the page is missing from this install."""
    out = Path(bake_dir)
    if not (out / "space.json").is_file():
        raise InputError(out, "not a baked space (no space.json)")
    files = page_files()
    missing = [str(src) for src in files.values() if not src.is_file()]
    if missing:
        raise InputError(missing[0], "a file of the web page is missing from this install (reinstall shapespace; "
                                     "in a checkout, `make vendor` for three.js)")
    written = []
    for rel, src in files.items():
        dst = out / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(dst, src.read_bytes())
        written.append(dst)
    return written


__all__ = ["EXPLORER_STATIC", "PAGE_FILES", "SHARED_FILES", "STATIC", "VENDOR", "VENDOR_FILES", "page_files",
           "write_page"]
