"""Procedural shape families: determinism, varying topology, working frame, plausible designs, export."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from shapespace.errors import InputError
from shapespace.render import default_camera
from shapespace.shapes import CATEGORIES, PART_LABELS, ProceduralShape, export_family, generate, generate_family

N_SEEDS = 30

# The discrete style choices of each category that must all show variety.
STYLE_KEYS = {
    "chair": ("seat_shape", "leg_style", "back_style", "arm_style"),
    "table": ("kind", "top_shape", "base_style"),
    "airplane": ("wing_position", "tail_style", "engine_layout"),
}


@pytest.fixture(scope="module")
def shapes() -> dict[str, list[ProceduralShape]]:
    return {c: [generate(c, s) for s in range(N_SEEDS)] for c in CATEGORIES}


def _components(n_vertices: int, faces: np.ndarray) -> np.ndarray:
    """(V,) connected-component label of each vertex."""
    rows, cols = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, n_vertices))
    return connected_components(g, directed=False)[1]


def test_every_family_has_a_view_of_its_own():
    """A family in CATEGORIES is framed by its own standard view, not the one for unknown
    categories (``deform --category`` offers them all: test_cli.py)."""
    fallback = default_camera(None).eye
    for category in CATEGORIES:
        assert not np.allclose(default_camera(category).eye, fallback), category


@pytest.mark.parametrize("category", CATEGORIES)
def test_same_seed_gives_identical_shape(category):
    a, b = generate(category, 7), generate(category, 7)
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.faces, b.faces)
    assert a.params == b.params and a.n_parts == b.n_parts
    assert a.name == f"{category}_0007" and a.seed == 7 and a.category == category


@pytest.mark.parametrize("category", CATEGORIES)
def test_different_seeds_differ(category, shapes):
    a, b = shapes[category][0], shapes[category][1]
    assert a.params != b.params
    assert a.vertices.shape != b.vertices.shape or not np.allclose(a.vertices, b.vertices)


@pytest.mark.parametrize("category", CATEGORIES)
def test_topology_and_styles_vary(category, shapes):
    fam = shapes[category]
    n_faces = {len(s.faces) for s in fam}
    n_verts = {len(s.vertices) for s in fam}
    n_parts = {s.n_parts for s in fam}
    assert len(n_faces) >= 8 and len(n_verts) >= 8
    assert len(n_parts) >= 4
    for key in STYLE_KEYS[category]:
        assert len({s.params[key] for s in fam}) >= 3, key
    assert all(400 <= len(s.faces) <= 20000 for s in fam)


@pytest.mark.parametrize("category", CATEGORIES)
def test_meshes_are_valid_and_in_the_working_frame(category, shapes):
    for s in shapes[category]:
        v, f = s.vertices, s.faces
        assert v.dtype == np.float64 and v.ndim == 2 and v.shape[1] == 3
        assert f.dtype == np.int64 and f.ndim == 2 and f.shape[1] == 3
        assert np.isfinite(v).all()
        lo, hi = v.min(axis=0), v.max(axis=0)
        assert abs((hi - lo).max() - 1.0) < 1e-6
        assert np.allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert f.min() >= 0 and f.max() < len(v)
        assert len(np.unique(f)) == len(v)  # no unused vertices
        t = v[f]
        area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        assert area.min() > 1e-10
        assert len(np.unique(_components(len(v), f))) == s.n_parts
        json.dumps(s.params)  # JSON-serialisable


@pytest.mark.parametrize("category", CATEGORIES)
def test_parts_are_closed_and_face_outward(category, shapes):
    for s in shapes[category][:4]:
        mesh = trimesh.Trimesh(s.vertices, s.faces, process=False)
        parts = mesh.split(only_watertight=False)
        assert len(parts) == s.n_parts
        for part in parts:
            assert part.is_watertight and part.is_winding_consistent
            assert part.volume > 0


def _floor_footprint(v: np.ndarray, tol: float = 0.01) -> np.ndarray:
    """(2,) xz extent of the vertices touching the floor (within tol of the lowest point)."""
    low = v[v[:, 1] < v[:, 1].min() + tol]
    return low[:, [0, 2]].max(axis=0) - low[:, [0, 2]].min(axis=0)


def test_chairs_stand_on_the_floor_and_face_forward(shapes):
    for s in shapes["chair"]:
        v = s.vertices
        ext = v.max(axis=0) - v.min(axis=0)
        # Legs, runners or a base spread over the floor: the chair is stable.
        foot = _floor_footprint(v)
        assert foot[0] > 0.4 * ext[0] and foot[1] > 0.4 * ext[2], s.name
        # The back is the highest part and sits at the rear (+z): the seat faces -z.
        top = v[v[:, 1] > v[:, 1].max() - 0.05]
        assert top[:, 2].mean() > 0.1, s.name
        # Upright: the chair is taller than its seat is deep.
        assert ext[1] >= 0.8 * ext[2]


def test_tables_have_a_top_over_a_base(shapes):
    for s in shapes["table"]:
        v = s.vertices
        ext = v.max(axis=0) - v.min(axis=0)
        assert ext[0] >= ext[2] - 1e-9  # long side along x
        top = v[v[:, 1] > v[:, 1].max() - 0.005]
        top_ext = top[:, [0, 2]].max(axis=0) - top[:, [0, 2]].min(axis=0)
        # splayed legs may reach slightly past the top, as real splayed-leg tables do
        assert top_ext[0] > 0.85 * ext[0] and top_ext[1] > 0.85 * ext[2], s.name
        foot = _floor_footprint(v)
        assert foot.max() > 0.3 * max(ext[0], ext[2]), s.name


def test_airplanes_point_their_nose_to_minus_z(shapes):
    for s in shapes["airplane"]:
        v = s.vertices
        ext = v.max(axis=0) - v.min(axis=0)
        assert ext[0] > 2 * ext[1] and ext[2] > 2 * ext[1]  # wings span x; flat in y
        nose = v[np.argmin(v[:, 2])]
        assert abs(nose[0]) < 0.02, s.name  # the nose is on the center line
        # the tail is at the back: it rises well above the middle of the height (a nose
        # propeller may be taller still)
        rear_top = v[v[:, 2] > 0.1, 1].max()
        assert rear_top > 0.5 * (v[:, 1].max() + v[:, 1].min()) + 0.02, s.name
        if s.params["engine_layout"] != "prop":
            assert v[np.argmax(v[:, 1])][2] > 0.1, s.name
        assert np.allclose(v[:, 0].min(), -v[:, 0].max(), atol=1e-6)  # left/right symmetric


def test_generate_family_is_deterministic_and_derives_seeds():
    fam = generate_family("table", 4, seed=3)
    assert [s.name for s in fam] == [f"table_{k:04d}" for k in range(4)]
    assert len({s.seed for s in fam}) == 4
    again = generate_family("table", 4, seed=3)
    assert all(np.array_equal(a.vertices, b.vertices) for a, b in zip(fam, again))
    assert np.array_equal(fam[2].vertices, generate("table", fam[2].seed).vertices)
    other = generate_family("table", 4, seed=4)
    assert {s.seed for s in other}.isdisjoint({s.seed for s in fam})


def test_export_family_roundtrips_through_trimesh(tmp_path):
    paths = export_family("chair", 3, 11, tmp_path / "out")
    meta = json.loads((tmp_path / "out" / "meta.json").read_text())
    assert meta["category"] == "chair" and meta["seed"] == 11 and meta["n"] == 3
    assert [p.name for p in paths] == [e["file"] for e in meta["shapes"]]
    fam = generate_family("chair", 3, 11)
    for path, entry, shape in zip(paths, meta["shapes"], fam):
        assert path.exists() and entry["name"] == shape.name == path.stem
        assert entry["seed"] == shape.seed and entry["n_parts"] == shape.n_parts
        assert entry["params"] == shape.params
        mesh = trimesh.load(path, force="mesh")
        assert len(mesh.faces) == entry["n_faces"] == len(shape.faces)
        assert entry["n_vertices"] == len(shape.vertices)
        assert np.allclose(mesh.bounds, [shape.vertices.min(0), shape.vertices.max(0)], atol=1e-5)
    # Deterministic bytes; no temporary files left behind.
    paths2 = export_family("chair", 3, 11, tmp_path / "again")
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(paths, paths2))
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted([p.name for p in paths] + ["meta.json"])


def test_bad_arguments_raise_input_error(tmp_path):
    with pytest.raises(InputError) as err:
        generate("sofa", 0)
    assert str(err.value) == "category: unknown category 'sofa' (choose from chair, table, airplane)"
    with pytest.raises(InputError):
        generate_family("x", 2)
    with pytest.raises(InputError):
        generate_family("chair", 0)
    with pytest.raises(InputError):
        export_family("chair", 0, 0, tmp_path / "none")
    with pytest.raises(InputError):
        generate("chair", -1)
    assert not (tmp_path / "none").exists()


def test_face_labels_name_the_semantic_parts(shapes):
    for cat, family in shapes.items():
        names = PART_LABELS[cat]
        for s in family:
            lab = s.face_labels
            assert lab.shape == (len(s.faces),) and lab.min() >= 0 and lab.max() < len(names)
            center = {names[k]: s.vertices[s.faces[lab == k]].mean(axis=(0, 1)) for k in np.unique(lab)}
            if cat == "chair":  # base below the seat below the top of the back, back behind
                assert center["base"][1] < center["seat"][1] < center["back"][1], s.name
                assert center["back"][2] > center["seat"][2], s.name
                assert ("arms" in center) == (s.params["arm_style"] != "none"), s.name
            elif cat == "table":
                assert center["base"][1] < center["top"][1], s.name
            else:  # the tail is behind the wing
                assert center["tail"][2] > center["wing"][2], s.name
