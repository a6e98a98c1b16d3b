"""Spaces of 100 landmarks (issue 37), under a tiny random generator: what is tested is the path
at that count (the embedding, the FEM, the build and its updates), not the shapes.

Before the fixes, the embeddings of 100 procedural chairs made flat or near-flat facets along
the hull, and the FEM stage stopped on them ("the ring must be counter-clockwise", "a boundary
segment is not an edge of the triangulation", "degenerate Delaunay facet (zero area)") or its
mesher asked for tens of GB; 2400 elements left most facets one or two free nodes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from shapespace.cli import main
from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.embedding import embed_landmarks
from shapespace.landmarks.projection import project
from shapespace.mapping.fem import element_area, element_count, min_facet_free_nodes, triangulate
from shapespace.meshes import from_arrays, mesh_bytes
from shapespace.shapes import generate_family
from shapespace.space import Space, space_dir
from shapespace.space.build import STAGE_NAMES
from shapespace.testing import tiny_space_config
from spaces import HUNDRED, HUNDRED_SEED, tiny_generator
from test_embedding import assert_conforming

#: landmarks of the spaces here (of the ``hundred`` space of conftest.py too)
N = HUNDRED
#: the family seed of the built space (``hundred``; test_explorer_crowded's is 64 of seed 2)
BUILD_SEED = HUNDRED_SEED


def _facets_without_free_nodes(fem, n_facets: int) -> int:
    free = ~fem.boundary
    owner = np.full(fem.n_nodes, -1)
    owner[fem.elements.ravel()] = np.repeat(fem.facet, 3)
    return int((np.bincount(owner[free], minlength=n_facets) == 0).sum())


# -- the embedding and the FEM of 100 landmarks ------------------------------------------------


@pytest.fixture(scope="module")
def generator():
    return tiny_generator()


#: three of the five family seeds that failed before (all five took about 36 s on the 2-core
#: machine), each the closest to failing one of the checks below (measured on 2026-12-22): 2 the
#: lowest mean minimum angle (44.4 deg), 4 the smallest angle (2.9 deg) and the most facets
#: without a free node (3 of 179), 5 the fewest landmarks snapped onto the hull (3). Left out,
#: the closest on none: 1 (9.4 and 45.5 deg, 8 snapped; the ``hundred`` build below takes its
#: path to the FEM) and 3 (6.9 and 45.3 deg, 7 snapped)
SEEDS = [2, 4, 5]


@pytest.mark.parametrize("seed", SEEDS)
def test_a_hundred_landmarks_embed_without_flat_facets_and_mesh(generator, seed):
    """The build's path from 100 chairs to the FEM (its tiny projection, the distances, the
    embedding, the triangulation). Each seed failed before: flat triangles along the hull
    (min angle 0), a mean minimum angle of 28-44 deg, then the FEM stage stopped or ran out of
    memory. Measured after: min angle 0.55-9.4 deg, mean above 44."""
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("chair", N, seed)]
    proj = project(generator, [(m.vertices, m.faces) for m in meshes], tiny_space_config().projection,
                   progress=False)
    emb = embed_landmarks(shape_distances(generator, proj.latents))
    x, tri = emb.positions, emb.triangles
    assert_conforming(x, tri)  # none flat, every landmark a vertex, none inside an edge
    q = emb.quality
    assert q["min_angle_deg"] > 0.5 and q["mean_min_angle_deg"] > 42.0, q
    assert q["mean_min_angle_deg"] > q["before_regularization"]["mean_min_angle_deg"]
    assert len(q["snapped_to_hull"]) > 0
    # (a snapped point can end up just inside the final hull when its two neighbouring hull
    # corners were both snapped onto their neighbours' lines: not asserted, see the notes)
    hull = ConvexHull(x)
    cfg = tiny_space_config().fem
    fem = triangulate(x, tri, cfg)
    count = element_count(len(tri), cfg)
    assert count == cfg.facet_elements * len(tri) > cfg.elements
    assert 0.9 * count <= len(fem.elements) <= 1.3 * count
    assert (fem.area > 0).all()
    np.testing.assert_allclose(fem.area.sum(), hull.volume, rtol=1e-9)
    # a few small facets may have no free node (Phi is their barycentric map); most have several
    assert _facets_without_free_nodes(fem, len(tri)) <= 0.08 * len(tri)


# -- the shapespace command on a space of 100 chairs -------------------------------------------


# ``hundred`` (conftest.py): ``shapespace build`` of N chairs of the family seed BUILD_SEED


def test_the_build_finishes_every_stage_and_records_its_cpu_seconds(hundred):
    out, _, _ = hundred
    raw = json.loads((out / "manifest.json").read_text())
    assert set(raw["stages"]) == set(STAGE_NAMES)
    for name, rec in raw["stages"].items():
        assert isinstance(rec.get("cpu_seconds"), (int, float)) and rec["cpu_seconds"] >= 0, name
        assert isinstance(rec.get("seconds"), (int, float)), name
    man = space_dir(out).read_manifest()
    assert all(man.stages[s].cpu_seconds is not None for s in STAGE_NAMES)
    # the long stages kept this process's CPU busy: their CPU time is of the order of their time
    busy = [s for s in STAGE_NAMES if man.stages[s].seconds > 1.0]
    assert busy and all(man.stages[s].cpu_seconds > 0.3 * man.stages[s].seconds for s in busy)


def test_the_fem_grows_with_the_facets_and_records_their_free_nodes(hundred):
    out, _, _ = hundred
    space = Space.load(out)
    assert len(space.names) == N
    assert_conforming(space.positions, space.triangles)
    man = space.manifest
    cfg = man.space_config().fem
    T = len(space.triangles)
    fem = man.summary.fem
    count = element_count(T, cfg)
    assert count == cfg.facet_elements * T > cfg.elements  # 30 a facet, past the 200 asked for
    assert fem.element_area == pytest.approx(element_area(space.positions, space.triangles, cfg), rel=1e-12)
    assert fem.elements == len(space.fem.elements) and 0.9 * count <= fem.elements <= 1.3 * count
    assert fem.min_facet_free_nodes == min_facet_free_nodes(space.fem, T)
    assert _facets_without_free_nodes(space.fem, T) <= 0.08 * T


def test_info_of_a_hundred_landmarks_is_short_lines(hundred, capsys):
    out, gen, _ = hundred
    assert main(["info", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{out}: {N} landmarks, generator {gen}, ")
    assert any(f"({N} in all; info --json lists them)" in line for line in lines)
    for line in lines:
        short = line.replace(str(out), "SPACE").replace(str(gen), "GENERATOR")
        # the Phi line's length grows with its facets' stop reasons (at most three), not the landmarks
        assert len(short) <= (240 if short.startswith("  Phi (") else 200), short
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["landmarks"] == N and len(info["names"]) == N


def test_locate_add_and_remove_at_a_hundred_landmarks(hundred, tmp_path, capsys):
    out, gen, _ = hundred
    new = generate_family("chair", N + 1, BUILD_SEED)[N]  # of the family, not in the space
    f = tmp_path / f"{new.name}.obj"
    f.write_bytes(mesh_bytes(new.vertices, new.faces, "obj"))
    space = Space.load(out)
    assert new.name not in space.names
    assert main(["locate", str(out), str(f), "--generator", str(gen), "--json"]) == 0
    loc = json.loads(capsys.readouterr().out)
    assert loc["name"] in space.names and loc["inside"] and loc["fit"] > 0
    x, y = loc["point"]
    lo, hi = space.positions.min(axis=0), space.positions.max(axis=0)
    assert lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]
    grown = shutil.copytree(out, tmp_path / "grown.space")
    assert main(["add", str(grown), str(f), "--generator", str(gen)]) == 0
    assert f"added {new.name}" in capsys.readouterr().out
    sp = Space.load(grown)
    assert sp.names == space.names + [new.name]
    assert np.array_equal(sp.positions[:N], space.positions)
    rec = sp.manifest.history[-1]
    assert 0 < rec.facets_solved < 0.1 * len(sp.triangles) < rec.facets_kept  # a few facets re-solved
    assert_conforming(sp.positions, sp.triangles)
    assert main(["remove", str(grown), space.names[0], "--generator", str(gen)]) == 0
    assert f"removed {space.names[0]}" in capsys.readouterr().out
    sp = Space.load(grown)
    assert sp.names == space.names[1:] + [new.name]
    assert [h.op for h in sp.manifest.history] == ["add", "remove"]
    assert_conforming(sp.positions, sp.triangles)
