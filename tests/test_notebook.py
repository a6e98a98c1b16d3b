"""docs/notebook.md, run as a notebook would run it: its ```python blocks in order in one
namespace, the value of a block's last expression kept as that cell's output (what Jupyter
would display), against the five-chair space the test files share (``chairs``, conftest.py). Then
checks of what a reader sees: pictures of the right size that are not blank, a filmstrip whose
frames differ, meshes with the landmark's vertices that move from point to point."""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import io
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from shapespace.deform.paths import FILM_FRAMES, FILM_TILE, Deformation
from shapespace.space import Space
from shapespace.space.space import MAP_REPR_SIZE

DOC = Path(__file__).resolve().parents[1] / "docs" / "notebook.md"
PAD = 4  # render.filmstrip's default padding around and between tiles


def python_blocks(text: str) -> list[str]:
    """The ```python fenced blocks of a Markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def run_cell(source: str, ns: dict, name: str) -> tuple[object, str]:
    """Execute ``source`` in ``ns`` like a notebook cell: (the value of its last statement if
    that is an expression, else None; what it printed)."""
    tree = ast.parse(source, filename=name)
    last = tree.body.pop() if tree.body and isinstance(tree.body[-1], ast.Expr) else None
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(tree, name, "exec"), ns)
        value = eval(compile(ast.Expression(last.value), name, "eval"), ns) if last is not None else None
    return value, out.getvalue()


def png_image(png: bytes | None) -> np.ndarray:
    """PNG bytes -> (H, W, 3) uint8 (fails the test when a repr gave None or not a PNG)."""
    assert isinstance(png, bytes) and png[:8] == b"\x89PNG\r\n\x1a\n"
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


@pytest.fixture(scope="module")
def notebook(chairs, tmp_path_factory):
    """(namespace after every cell, [(output, printed)] per cell) of docs/notebook.md run against
    the shared space (``SPACE``), exporting into a fresh folder (``OUT``)."""
    out = tmp_path_factory.mktemp("notebook")
    ns = {"__name__": "__notebook__", "SPACE": str(chairs.path), "OUT": out}
    cells = [run_cell(src, ns, f"{DOC.name}[{i}]") for i, src in enumerate(python_blocks(DOC.read_text()))]
    return ns, cells


def test_the_doc_has_the_cells_this_test_reads():
    assert len(python_blocks(DOC.read_text())) == 6


def test_the_space_cell_shows_the_map_with_every_landmark(notebook):
    ns, cells = notebook
    space = cells[0][0]
    assert isinstance(space, Space)
    img = png_image(space._repr_png_())
    assert img.shape == (MAP_REPR_SIZE, MAP_REPR_SIZE, 3)
    assert img.astype(float).std() > 10  # not a blank (white) picture
    # each landmark's Voronoi cell has its own colour: at least that many colours, plus ink
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > len(space.names)
    html = space._repr_html_()
    assert "data:image/png;base64," in html and all(n in html for n in space.names)


def test_the_deformation_cell_shows_frames_that_differ(notebook):
    ns, cells = notebook
    d = cells[1][0]
    assert isinstance(d, Deformation) and len(d.frames) == 31
    img = png_image(d._repr_png_())
    assert img.shape[1] == FILM_FRAMES * FILM_TILE + (FILM_FRAMES + 1) * PAD
    assert img.shape[0] > FILM_TILE + 2 * PAD  # the tiles and their captions
    assert img.astype(float).std() > 10
    tiles = [img[PAD:PAD + FILM_TILE, PAD + i * (FILM_TILE + PAD):PAD + i * (FILM_TILE + PAD) + FILM_TILE].astype(float)
             for i in range(FILM_FRAMES)]
    assert all(t.std() > 5 for t in tiles)  # a mesh in every tile
    # the chair moves from a to b in front of one camera: the first and last tiles differ
    assert np.abs(tiles[0] - tiles[-1]).mean() > 1.0
    assert d._repr_png_() is d._repr_png_()  # drawn once per display, the HTML card reuses it
    assert "data:image/png;base64," in d._repr_html_()


def test_to_trimesh_gives_frames_in_the_mesh_files_frame(notebook):
    ns, _ = notebook
    space, d, first, last = ns["space"], ns["d"], ns["first"], ns["last"]
    k = space.landmark(ns["a"])
    m = space.meshes[k]
    assert isinstance(last, trimesh.Trimesh)
    assert len(last.vertices) == len(m.vertices) and np.array_equal(last.faces, m.faces)
    scale = np.ptp(first.vertices, axis=0).max()
    np.testing.assert_allclose(first.vertices, m.original_vertices(), atol=1e-6 * scale)  # float32 frames
    np.testing.assert_allclose(last.vertices, d.original_frames()[-1])
    assert np.abs(last.vertices - first.vertices).max() > 1e-3 * scale
    assert (Path(ns["OUT"]) / "a_to_b_last.obj").stat().st_size > 0


def test_space_to_trimesh_is_the_mesh_shown_at_the_point(notebook):
    ns, cells = notebook
    space = ns["space"]
    at_a, shown, halfway = ns["at_a"], ns["shown"], ns["halfway"]
    k = space.landmark(ns["a"])
    np.testing.assert_array_equal(at_a.vertices, space.meshes[k].original_vertices())  # at a landmark: its mesh
    for pts, tm in ((ns["near_a"], shown), (ns["mid"], halfway)):
        j = int(space.nearest_landmark(pts)[0])  # the Voronoi cell's mesh, its vertex for vertex
        assert len(tm.vertices) == len(space.meshes[j].vertices) and np.array_equal(tm.faces, space.meshes[j].faces)
    assert int(space.nearest_landmark(ns["near_a"])[0]) == k  # a fifth of the way to b: still a's cell
    scale = np.ptp(at_a.vertices, axis=0).max()
    assert np.abs(shown.vertices - at_a.vertices).max() > 1e-3 * scale  # a's mesh at two points: two positions
    assert space.names[int(space.nearest_landmark(ns["near_a"])[0])] in cells[3][1]


def test_a_point_outside_the_space_is_one_line(notebook):
    _, cells = notebook
    printed = cells[4][1].strip()
    assert printed.endswith("outside the exploration space") and "\n" not in printed


def test_the_export_cell_writes_what_it_lists(notebook):
    ns, cells = notebook
    listed, ex = cells[5][0], ns["ex"]
    assert {"filmstrip.png", "map.png", "walk.json"} <= set(listed)
    assert all(p.stat().st_size > 0 for p in ex.files.values())


def test_a_repr_that_cannot_draw_gives_none_and_the_card_without_a_picture(notebook):
    ns, _ = notebook
    space, d = ns["space"], ns["d"]
    broken = dataclasses.replace(space, positions=np.full_like(space.positions, np.nan))  # no map to draw
    assert broken._repr_png_() is None
    html = broken._repr_html_()
    assert space.names[0] in html and "<img" not in html
    bad = dataclasses.replace(d, faces=d.faces + 10 ** 6)  # faces past the end of the vertices
    assert bad._repr_png_() is None
    html = bad._repr_html_()
    assert d.mesh.name in html and "<img" not in html
    bad.mesh = None  # not even a name: no card at all, and still no exception
    assert bad._repr_html_() is None
