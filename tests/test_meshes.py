"""Tests for shapespace.meshes: loading real and synthetic meshes, cleaning, errors, saving."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from shapespace.errors import InputError
from shapespace.meshes import (
    MESH_SUFFIXES,
    Mesh,
    from_arrays,
    load_mesh,
    load_meshes,
    save_mesh,
)

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
CHAIRS, TABLES = REAL / "chairs", REAL / "tables"
needs_real = pytest.mark.skipif(not CHAIRS.is_dir(), reason="shared real meshes not present")

# z-up -> y-up as a matrix acting on column vectors (x stays, z -> y, y -> -z).
Z_TO_Y = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Independent minimal OBJ reader: raw 'v' lines and fan-triangulated 'f' lines."""
    vs, fs = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            vs.append(line.split()[1:4])
        elif line.startswith("f "):
            idx = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            fs.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.asarray(vs, dtype=np.float64), np.asarray(fs, dtype=np.int64)


def area(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def up_axis(v: np.ndarray, f: np.ndarray) -> int:
    """Axis that most surface area faces along: a seat or table top, so the up axis."""
    a = area(v, f)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return int(np.argmax([a[np.abs(n[:, k]) > 0.95].sum() for k in range(3)]))


def check_normalized(m: Mesh) -> None:
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert np.all(np.isfinite(m.vertices))
    lo, hi = m.vertices.min(0), m.vertices.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-12)
    assert abs((hi - lo).max() - 1.0) < 1e-12
    assert m.faces.min() >= 0 and m.faces.max() < len(m.vertices)
    assert len(np.unique(m.faces)) == len(m.vertices)  # no unreferenced vertices


def check_round_trip(m: Mesh, path: Path) -> None:
    """original_vertices() are the file's vertices, and the cleaned mesh keeps all its area."""
    raw_v, raw_f = read_obj(path)
    orig = m.original_vertices()
    d, _ = cKDTree(raw_v).query(orig)
    assert d.max() < 1e-9
    raw_a = area(raw_v, raw_f)
    np.testing.assert_allclose(area(orig, m.faces).sum(), raw_a.sum(), rtol=1e-9)
    # Zero-area faces are dropped, slivers of visible size are kept.
    ext = np.ptp(raw_v, axis=0).max()
    assert int((raw_a > 1e-10 * ext**2).sum()) <= len(m.faces) <= int((raw_a > 0).sum())


# -- real data -------------------------------------------------------------------------------


@needs_real
def test_real_chairs_load_normalized_and_round_trip():
    meshes = load_meshes(CHAIRS)
    files = sorted(p for p in CHAIRS.iterdir() if p.suffix == ".obj")
    assert [m.name for m in meshes] == [p.stem for p in files]
    for m, p in zip(meshes, files):
        check_normalized(m)
        check_round_trip(m, p)
        assert m.source == str(p)
        # README: y is up and the height is normalized to [-1, 1]; now it spans [-0.5, 0.5].
        np.testing.assert_allclose(np.ptp(m.original_vertices()[:, 1]), 2.0, atol=1e-5)
        np.testing.assert_allclose(np.ptp(m.vertices[:, 1]), 1.0, atol=1e-12)
    assert max(m.n_parts for m in meshes) > 10  # real data: many disconnected parts


@needs_real
def test_real_chairs_turned_to_face_minus_z():
    """The real chairs face +x (backrest at -x); forward="+x" turns them into the working frame
    (backrest behind, at +z) like the procedural chairs, and original_vertices() undoes it."""
    for m in load_meshes(CHAIRS, forward="+x"):
        check_normalized(m)
        v = m.vertices
        back = v[v[:, 1] > v[:, 1].max() - 0.2]  # the top of the backrest
        assert back[:, 2].mean() > 0.1 and abs(back[:, 0].mean()) < 0.05, m.name
        raw_v, _ = read_obj(Path(m.source))
        assert cKDTree(raw_v).query(m.original_vertices())[0].max() < 1e-9
    with pytest.raises(InputError, match="forward"):
        load_meshes(CHAIRS, forward="up")


@needs_real
def test_real_tables_load_and_up_axis(tmp_path):
    meshes = load_meshes(TABLES)
    assert len(meshes) == 9
    for m in meshes:
        check_normalized(m)
        check_round_trip(m, Path(m.source))
        # The README says the tables mix up axes, but by their geometry all nine files are
        # y-up (the top's area faces along y); this pins that down.
        assert up_axis(m.vertices, m.faces) == 1, m.name

    # A z-up table (Table13 turned y-up -> z-up): up="z" brings it back to the y-up result.
    raw_v, raw_f = read_obj(TABLES / "Table13.obj")
    z_up = TABLES / "Table13.obj", tmp_path / "Table13_zup.obj"
    save_mesh(z_up[1], raw_v @ Z_TO_Y, raw_f)  # row vectors: v_z = R^T v_y
    y_ref = load_mesh(z_up[0])
    as_z = load_mesh(z_up[1], up="z")
    assert up_axis(as_z.vertices, as_z.faces) == 1  # height along y
    np.testing.assert_allclose(as_z.vertices, y_ref.vertices, atol=1e-9)
    np.testing.assert_array_equal(as_z.faces, y_ref.faces)
    # Written back in its own (z-up) frame.
    np.testing.assert_allclose(as_z.original_vertices(), load_mesh(z_up[1]).original_vertices(),
                               atol=1e-9)
    wrong = load_mesh(z_up[1], up="y")
    assert up_axis(wrong.vertices, wrong.faces) == 2  # without up="z" it lies on its back


# -- synthetic inputs ------------------------------------------------------------------------


def test_scene_glb_is_merged_with_transforms(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    ball = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    scene = trimesh.Scene()
    t_box = trimesh.transformations.translation_matrix([10.0, 0.0, 0.0])
    t_ball = trimesh.transformations.rotation_matrix(0.5, [0, 1, 0]) @ np.diag([2.0, 2, 2, 1])
    scene.add_geometry(box, node_name="box", transform=t_box)
    scene.add_geometry(ball, node_name="ball", transform=t_ball)
    path = tmp_path / "scene.glb"
    path.write_bytes(scene.export(file_type="glb"))

    m = load_mesh(path)
    check_normalized(m)
    assert m.name == "scene" and m.n_parts == 2
    assert len(m.vertices) == len(box.vertices) + len(ball.vertices)
    np.testing.assert_allclose(m.original_vertices().min(0), scene.bounds[0], atol=1e-5)
    np.testing.assert_allclose(m.original_vertices().max(0), scene.bounds[1], atol=1e-5)
    # The box's node transform was applied: its vertices sit around x = 10.
    box_pts = box.vertices + [10.0, 0, 0]
    d, _ = cKDTree(m.original_vertices()).query(box_pts)
    assert d.max() < 1e-5


def test_scene_instanced_geometry_appears_per_node(tmp_path):
    box = trimesh.creation.box()
    scene = trimesh.Scene()
    for i, x in enumerate([0.0, 3.0, 6.0]):
        scene.add_geometry(box, node_name=f"n{i}", geom_name="box",
                           transform=trimesh.transformations.translation_matrix([x, 0, 0]))
    path = tmp_path / "three.glb"
    path.write_bytes(scene.export(file_type="glb"))
    m = load_mesh(path)
    assert m.n_parts == 3 and len(m.faces) == 36


def write_obj(path: Path, v, f) -> Path:
    lines = [f"v {' '.join(str(c) for c in p)}" for p in v]
    lines += [f"f {' '.join(str(i + 1) for i in t)}" for t in f]
    path.write_text("\n".join(lines) + "\n")
    return path


TETRA_V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
TETRA_F = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]


def test_cleaning_merges_duplicates_and_drops_bad_faces(tmp_path):
    # Triangle soup (as STL stores it): every face has its own copy of its vertices.
    soup_v = np.asarray(TETRA_V, float)[np.asarray(TETRA_F).ravel()]
    soup_f = np.arange(12).reshape(4, 3)
    # Plus: an unreferenced vertex (12), a zero-area face and a face out of range.
    v = np.vstack([soup_v, [[5.0, 5, 5], [2.0, 0, 0]]])
    assert (v[0] == [0, 0, 0]).all() and (v[2] == [1, 0, 0]).all()
    f = np.vstack([soup_f, [[0, 2, 13], [0, 1, 99]]])  # (0,0,0), (1,0,0), (2,0,0): collinear
    ply = tmp_path / "soup.ply"
    ply.write_text(PLY_HEAD.format(n=len(v)) + f"element face {len(f)}\n"
                   "property list uchar int vertex_indices\nend_header\n"
                   + "".join(" ".join(map(str, p)) + "\n" for p in v)
                   + "".join("3 " + " ".join(map(str, t)) + "\n" for t in f))
    m = load_mesh(ply)
    assert len(m.vertices) == 4 and len(m.faces) == 4 and m.n_parts == 1
    np.testing.assert_allclose(np.sort(area(m.original_vertices(), m.faces)),
                               np.sort(area(np.asarray(TETRA_V, float), np.asarray(TETRA_F))))

    # Out-of-range index in an OBJ (trimesh raises on it; the loader drops the face).
    obj = write_obj(tmp_path / "oor.obj", TETRA_V, TETRA_F + [[0, 1, 41]])
    m = load_mesh(obj)
    assert len(m.faces) == 4 and len(m.vertices) == 4

    m = from_arrays(v, f, name="soup")
    assert len(m.vertices) == 4 and len(m.faces) == 4 and m.source == ""


def test_holes_parts_and_orientation_are_kept(tmp_path):
    box = trimesh.creation.box()
    open_box = trimesh.Trimesh(box.vertices, box.faces[2:], process=False)  # a hole
    flipped = open_box.faces.copy()
    flipped[0] = flipped[0][::-1]  # an inconsistently oriented face
    far = box.vertices + [5.0, 0, 0]
    v = np.vstack([open_box.vertices, far])
    f = np.vstack([flipped, box.faces + 8])
    m = from_arrays(v, f)
    assert len(m.faces) == 22 and m.n_parts == 2
    np.testing.assert_array_equal(m.faces, f)  # nothing reordered, flipped or filled
    np.testing.assert_allclose(m.original_vertices(), v, atol=1e-12)


def test_any_scale_and_offset(tmp_path):
    v = np.asarray(TETRA_V, float) * 1234.5 + [1e5, -3e4, 7.0]
    m = load_mesh(write_obj(tmp_path / "big.obj", v, TETRA_F))
    check_normalized(m)
    np.testing.assert_allclose(m.original_vertices(), v, rtol=1e-12)
    tiny = from_arrays(np.asarray(TETRA_V, float) * 1e-6, TETRA_F)
    check_normalized(tiny)


def test_folder_loading_sorted_and_filtered(tmp_path):
    for name in ["b.obj", "a.OBJ", "c.ply"]:
        save_mesh(tmp_path / name.lower(), TETRA_V, TETRA_F)
    (tmp_path / "README.md").write_text("not a mesh")
    (tmp_path / "sub").mkdir()
    ms = load_meshes(tmp_path)
    assert [m.name for m in ms] == ["a", "b", "c"]
    both = load_meshes([tmp_path / "c.ply", tmp_path])
    assert [m.name for m in both] == ["c", "a", "b", "c"]
    assert [m.name for m in load_meshes(str(tmp_path / "b.obj"))] == ["b"]


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".off", ".stl", ".glb", ".gltf"])
def test_save_and_reload_each_format(tmp_path, suffix):
    assert suffix in MESH_SUFFIXES
    v = np.asarray(TETRA_V, float) * 3.0 + 1.0
    path = tmp_path / f"t{suffix}"
    save_mesh(path, v, TETRA_F)
    m = load_mesh(path)
    assert len(m.vertices) == 4 and len(m.faces) == 4
    tol = 1e-5 if suffix in (".ply", ".stl", ".glb", ".gltf") else 1e-9  # float32 formats
    d, _ = cKDTree(m.original_vertices()).query(v)
    assert d.max() < tol
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files


def test_save_mesh_failing_midway_keeps_existing_file(tmp_path, monkeypatch):
    path = tmp_path / "keep.obj"
    save_mesh(path, TETRA_V, TETRA_F)
    before = path.read_bytes()

    def boom(fd):  # the new data is written, the rename has not happened yet
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        save_mesh(path, np.asarray(TETRA_V, float) * 2, TETRA_F)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.obj"]

    with pytest.raises(InputError, match="keep.xyz"):
        save_mesh(tmp_path / "keep.xyz", TETRA_V, TETRA_F)


# -- bad input: one clear line naming the file ------------------------------------------------

PLY_HEAD = "ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n" \
           "property float z\n"


def _bad_missing(d: Path) -> Path:
    return d / "nothing_here.obj"


def _bad_garbage(d: Path) -> Path:
    p = d / "garbage.stl"
    p.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8)))
    return p


def _bad_truncated(d: Path) -> Path:
    p = d / "truncated.ply"
    p.write_text(PLY_HEAD.format(n=3) + "element face 1\nproperty list uchar int vertex_indices\n"
                 "end_header\n0 0 0\n1 0\n")
    return p


def _bad_suffix(d: Path) -> Path:
    p = d / "shape.xyz"
    p.write_text("0 0 0\n1 0 0\n")
    return p


def _bad_point_cloud(d: Path) -> Path:
    p = d / "cloud.ply"
    p.write_text(PLY_HEAD.format(n=3) + "end_header\n0 0 0\n1 0 0\n0 1 0\n")
    return p


def _bad_nan(d: Path) -> Path:
    return write_obj(d / "nan.obj", [[0, 0, 0], [1, 0, 0], ["nan", 1, 0], [0, 0, 1]], TETRA_F)


def _bad_inf(d: Path) -> Path:
    p = d / "inf.off"
    p.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 inf 0\n0 0 1\n"
                 + "".join(f"3 {a} {b} {c}\n" for a, b, c in TETRA_F))
    return p


def _bad_degenerate(d: Path) -> Path:
    return write_obj(d / "flat.obj", [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]],
                     [[0, 1, 2], [1, 2, 3], [0, 1, 3]])


def _bad_few(d: Path) -> Path:
    return write_obj(d / "one_triangle.obj", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])


def _bad_empty(d: Path) -> Path:
    p = d / "empty.obj"
    p.write_text("")
    return p


def _bad_folder(d: Path) -> Path:
    (d / "meshes").mkdir()
    (d / "meshes" / "notes.txt").write_text("nothing")
    return d / "meshes"


@pytest.mark.parametrize(
    "make, problem",
    [
        (_bad_missing, "file not found"),
        # trimesh either raises on random bytes or returns no geometry (it varies with its optional
        # dependencies): both are the same answer to the user
        (_bad_garbage, ("cannot parse STL file", "no geometry found (empty or unparsable STL file)")),
        (_bad_truncated, "cannot parse PLY file"),
        (_bad_suffix, "unsupported format '.xyz'"),
        (_bad_point_cloud, "no faces (3 points"),
        (_bad_nan, "NaN or infinite"),
        (_bad_inf, "NaN or infinite"),
        (_bad_degenerate, "total surface area is zero"),
        (_bad_few, "too few vertices: 3"),
        (_bad_empty, "file is empty"),
        (_bad_folder, "no mesh files (.obj, .ply"),
    ],
    ids=lambda x: getattr(x, "__name__", "")[5:],
)
def test_bad_input_is_one_clear_line(tmp_path, make, problem):
    path = make(tmp_path)
    with pytest.raises(InputError) as info:
        load_meshes(path) if path.name == "meshes" else load_mesh(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path) + ": ")
    assert path.name in msg and any(p in msg for p in ((problem,) if isinstance(problem, str) else problem))
    assert info.value.source == str(path)


def test_from_arrays_errors_name_the_mesh():
    with pytest.raises(InputError, match=r"^blob: vertices must have shape \(V, 3\)"):
        from_arrays(np.zeros((4, 2)), TETRA_F, name="blob")
    with pytest.raises(InputError, match=r"^blob: mesh has no faces"):
        from_arrays(TETRA_V, np.zeros((0, 3), int), name="blob")
    with pytest.raises(InputError, match=r"^blob: .*NaN"):
        from_arrays(np.array(TETRA_V, float) * np.nan, TETRA_F, name="blob")
    with pytest.raises(InputError, match="too few vertices"):
        from_arrays(TETRA_V, TETRA_F, name="blob", min_vertices=5)
    with pytest.raises(InputError, match="^up: must be"):
        from_arrays(TETRA_V, TETRA_F, up="x")
