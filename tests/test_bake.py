"""The bake (space.bake): each landmark's meshes over its cell and band, compressed into modes
and weight grids, reproduce Space.mesh_at within the budget at points that are not samples; the
folder's GLBs carry the modes as morph targets that give the same meshes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shapespace.cli import main
from shapespace.errors import InputError
from shapespace.meshes.gltf import read_gltf, read_vec3
from shapespace.space.bake import BakeConfig, bake_errors, bake_space, check_points, mesh_from, voronoi_cell
from shapespace.space.bake import space_hull as hull_of
from shapespace.space.bake_folder import read_bake, write_bake

#: the ``space`` fixture (conftest.py): this module's copy of the stored box space
SPACE = "boxes"


@pytest.fixture(scope="module")
def baked(space, tmp_path_factory):
    b = bake_space(space, BakeConfig(step=1 / 16, check_points=60), progress=False)  # small: the tests are about behaviour
    folder = tmp_path_factory.mktemp("baked") / "page"
    write_bake(space, b, folder, progress=False)
    return b, folder


def test_the_bake_reproduces_the_space_within_its_budget(space, baked):
    b, _ = baked
    assert b.within_budget(), b.error_summary()
    # at other points than the ones the bake was checked at: still within the largest error
    hull = hull_of(space)
    fresh = check_points(space, hull, 40, seed=123)
    e = bake_errors(space, b.landmarks, fresh)
    assert np.median(e) <= b.config.median and e.max() <= b.config.max, (np.median(e), e.max())
    for lb in b.landmarks:
        assert np.abs(lb.grid).max() <= 1 + 1e-6 and np.allclose(lb.grid[..., 0], 1)  # mode 0: the mean
        assert all(np.abs(w).max() <= 1 + 1e-6 for w in lb.edges.values())


def test_each_landmarks_grid_covers_its_cell_and_band(space, baked):
    b, _ = baked
    hull = hull_of(space)
    for k, lb in enumerate(b.landmarks):
        cell = voronoi_cell(space, k, hull)
        ny, nx, _ = lb.grid.shape
        lo, hi = lb.origin, lb.origin + lb.step * np.array([nx - 1, ny - 1])
        band = b.config.band * space.diameter
        assert (cell.min(0) - band >= lo - 1e-9).all() and (cell.max(0) + band <= hi + 1e-9).all()


def test_a_landmark_shows_its_own_mesh_at_its_place_and_edges_reach_the_neighbour(space, baked):
    b, _ = baked
    for k, lb in enumerate(b.landmarks):
        base = space.meshes[k].vertices
        diag = np.linalg.norm(np.ptp(base, axis=0))
        own = lb.vertices(base, space.positions[k][None])[0]
        assert np.abs(own - base).max() / diag < b.config.max
        j, w = next(iter(lb.edges.items()))
        end = base + np.einsum("m,mvd->vd", w[-1], lb.modes)
        ref = mesh_from(space, k, space.positions[j])
        assert np.abs(end - ref).max() / diag < b.config.max


def test_the_folders_glbs_give_the_same_meshes_as_the_library(space, baked):
    b, folder = baked
    man = read_bake(folder)
    assert man["names"] == space.names and (folder / man["map"]).is_file()
    assert man["error"]["max"] <= man["budget"]["max"]
    pts = check_points(space, hull_of(space), 6, seed=9)
    for x in pts:
        k, v = space.mesh_at(x)
        rec = man["landmarks"][k]
        data = (folder / rec["data"]).read_bytes()
        ny, nx = rec["grid"]["shape"]
        grid = np.frombuffer(data, "<f4", ny * nx * rec["modes"], rec["grid"]["offset"]).reshape(ny, nx, -1)
        vmap = np.frombuffer(data, "<i4", rec["map"]["count"], rec["map"]["offset"])
        w = b.landmarks[k].weights(x[None])[0]
        assert np.allclose(grid, b.landmarks[k].grid, atol=1e-6)
        g = read_gltf({"m.glb": (folder / rec["glb"]).read_bytes()}, "m.glb")
        parts = []
        for mesh in g.doc["meshes"]:
            assert mesh["extras"]["targetNames"][0] == "mode_0" and len(mesh["weights"]) == rec["modes"]
            for prim in mesh["primitives"]:
                p = read_vec3(g, prim["attributes"]["POSITION"])
                for i, t in enumerate(prim["targets"]):
                    p = p + w[i] * read_vec3(g, t["POSITION"])
                parts.append(p)
        shown = np.concatenate(parts)
        assert len(shown) == rec["vertices"] == len(vmap)
        ref = space.meshes[k].normalization.invert(v)[vmap]
        diag = np.linalg.norm(np.ptp(ref, axis=0))
        assert np.abs(shown - ref).max() / diag < man["budget"]["max"]


def test_read_bake_refuses_what_is_not_a_bake(tmp_path):
    with pytest.raises(InputError, match="no space.json"):
        read_bake(tmp_path)
    (tmp_path / "space.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(InputError, match="not a shapespace bake"):
        read_bake(tmp_path)


def test_export_refuses_bad_requests_in_one_line(space, tmp_path, capsys):
    s = str(space.path)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    cases = [["export", s], ["export", s, "--web", str(tmp_path / "w"), "--walk", "w.json"],
             ["export", s, "--blender", str(tmp_path / "x.txt")],
             ["export", s, "--blender", str(tmp_path / "x.blend"), "--blender-bin", str(tmp_path / "no-blender")],
             ["export", s, "--web", s], ["export", s, "--web", str(space.path / "page")],
             ["export", s, "--web", str(tmp_path / "busy")], ["export", s, "--web", str(tmp_path / "w"),
                                                               "--bake-band", "2"]]
    for args in cases:
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert err.startswith("shapespace: error: ") and "\n" not in err, (args, err)
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine" and not (space.path / "page").exists()


def test_landmarks_over_the_budget_are_refined_and_get_closer(space):
    """A coarse first grid over the budget: the landmarks whose check points are over it are
    baked again with two thirds of their step, and the errors drop; the others are kept."""
    coarse = BakeConfig(step=1 / 3, refinements=0, check_points=40, median=1e-5, p99=1e-5, max=1e-5)
    first = bake_space(space, coarse, progress=False)
    again = bake_space(space, BakeConfig(**{**coarse.__dict__, "refinements": 1}), progress=False)
    refined = [k for k, (a, b) in enumerate(zip(first.steps, again.steps)) if b < a]
    assert refined and all(np.isclose(again.steps[k], first.steps[k] * 2 / 3) for k in refined)
    assert all(again.steps[k] == first.steps[k] for k in range(len(space.names)) if k not in refined)
    assert again.errors.max() < first.errors.max() and np.percentile(again.errors, 99) < np.percentile(first.errors, 99)
