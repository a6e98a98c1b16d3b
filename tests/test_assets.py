"""The user's asset in, the user's tools out: textured GLB and OBJ landmarks keep their vertex
order, UVs, materials, textures and nodes through a deformation, and walks leave as glTF morph
targets that Blender (Debian's, headless) and trimesh read back."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest
import trimesh

from shapespace.cli import main
from shapespace.meshes.animation import read_glb_json
from shapespace.meshes.asset import Asset, asset_files
from shapespace.space import Space

BLENDER = shutil.which("blender")

# ``textured`` (conftest.py): four procedural chairs as textured GLB and OBJ files, and their space


def test_loaded_meshes_keep_their_files(textured):
    src, out, meshes = textured
    glb, obj = meshes[0], meshes[2]
    assert glb.asset.suffix == ".glb" and list(glb.asset.files) == [f"{glb.name}.glb"]
    names = sorted(obj.asset.files)
    assert obj.asset.suffix == ".obj" and names[0] == f"{obj.name}.mtl" and names[1] == f"{obj.name}.obj"
    assert len(names) == 3 and names[2].endswith(".png")  # the .mtl and the texture it names
    # the seams are merged in the working mesh, and every file vertex finds its working vertex
    for m in meshes:
        assert m.asset.n_vertices > m.n_vertices and (m.asset.vertex_map >= 0).all()
    sp = Space.load(out)
    for a, b in zip(meshes, sp.meshes):  # stored in the space, byte for byte
        assert b.asset.files == a.asset.files
        np.testing.assert_array_equal(b.asset.vertex_map, a.asset.vertex_map)


def test_an_obj_face_line_the_loader_skips_does_not_break_its_rewrite(textured, tmp_path):
    """A malformed face token (the loader drops that face) must not turn an export into a
    traceback: the frame is still the file with its positions moved, the bad line kept."""
    src, out, meshes = textured
    m = meshes[2]
    text = m.asset.files[m.asset.main].decode() + "f 1/x/1 2/2/2 3/3/3\n"
    bad = Asset(m.asset.main, {**m.asset.files, m.asset.main: text.encode()}, m.asset.vertex_map)
    got = asset_files(bad, m.original_vertices() * 2.0, m.faces)[m.asset.main].decode()
    assert got.splitlines()[-1] == "f 1/x/1 2/2/2 3/3/3"
    assert sum(ln.startswith("v ") for ln in got.splitlines()) == m.asset.n_vertices


def test_deformed_glb_is_the_users_file_with_positions_moved(textured, tmp_path):
    src, out, meshes = textured
    assert main(["deform", str(out), "--from", "0", "--to", "1", "--steps", "12", "--every", "6",
                 "--out", str(tmp_path / "d")]) == 0
    frames = sorted((tmp_path / "d" / "frames").glob("frame_*.glb"))
    assert [p.name for p in frames] == ["frame_0000.glb", "frame_0006.glb", "frame_0012.glb"]
    anim = read_glb_json((tmp_path / "d" / "deformation.glb").read_bytes())  # shape keys of one object
    assert len(anim["nodes"]) == 1 and len(anim["meshes"][0]["primitives"][0]["targets"]) == 2
    assert anim["meshes"][0]["extras"]["targetNames"] == ["frame_0006", "frame_0012"]
    orig = trimesh.load(src / f"{meshes[0].name}.glb", process=False)
    moved = 0.0
    for p in frames:
        got = trimesh.load(p, process=False)
        assert sorted(got.graph.nodes_geometry) == sorted(orig.graph.nodes_geometry)  # the nodes and names
        for name, g in orig.geometry.items():
            h = got.geometry[name]
            assert len(h.vertices) == len(g.vertices) and np.array_equal(h.faces, g.faces)
            np.testing.assert_allclose(h.visual.uv, g.visual.uv, atol=1e-6)
            assert h.visual.material.baseColorTexture.size == (32, 32)
            np.testing.assert_array_equal(np.asarray(h.visual.material.baseColorTexture.convert("RGB")),
                                          np.asarray(g.visual.material.baseColorTexture.convert("RGB")))
            np.testing.assert_allclose(got.graph[got.graph.nodes_geometry[0]][0], orig.graph[got.graph.nodes_geometry[0]][0])
            d = np.abs(np.asarray(h.vertices) - np.asarray(g.vertices)).max()
            if p.name == "frame_0000.glb":
                assert d < 1e-5  # frame 0 is the file as made, in its own frame and placement
            moved = max(moved, d)
            # the corners split at a seam (one place in the file) moved together: no tearing
            _, inv = np.unique(np.round(np.asarray(g.vertices), 6), axis=0, return_inverse=True)
            inv = inv.ravel()
            first = np.zeros(inv.max() + 1, dtype=np.int64)
            first[inv[::-1]] = np.arange(len(inv))[::-1]
            assert np.abs(np.asarray(h.vertices) - np.asarray(h.vertices)[first[inv]]).max() < 1e-5
    assert moved > 0.01 * np.ptp(meshes[0].original_vertices(), 0).max()
    # rewritten in place: the glTF document is the file's own but for the positions' bounds, and
    # the texture's bytes are untouched (not re-encoded)
    def plain(doc):
        for a in doc["accessors"]:
            a.pop("min", None), a.pop("max", None)
        return doc

    before, after = (src / f"{meshes[0].name}.glb").read_bytes(), frames[-1].read_bytes()
    assert plain(read_glb_json(after)) == plain(read_glb_json(before))
    doc = read_glb_json(before)
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]

    def image(blob):  # the BIN chunk's data follows the JSON chunk
        lo = 12 + 8 + int.from_bytes(blob[12:16], "little") + 8 + view.get("byteOffset", 0)
        return blob[lo:lo + view["byteLength"]]

    assert image(before) == image(after) and len(image(before)) == view["byteLength"]


def test_walk_writes_textured_obj_frames_and_morph_targets(textured, tmp_path):
    src, out, meshes = textured
    sp = Space.load(out)
    mid = 0.5 * (sp.positions[2] + sp.positions[3])
    path = [meshes[2].name, f"{mid[0]:.6f},{mid[1]:.6f}", meshes[3].name]
    assert main(["deform", str(out), "--path", *path, "--steps", "20", "--every", "4",
                 "--out", str(tmp_path / "w")]) == 0
    fdir = tmp_path / "w" / "frames"
    own = {k: (src / f"{meshes[k].name}.obj").read_text().splitlines() for k in (2, 3)}
    objs = sorted(fdir.glob("frame_*.obj"))
    assert len(objs) == 6, sorted(os.listdir(fdir))

    def kept(lines):  # UVs, normals' slots, faces, materials: the lines a deformation keeps
        return [ln for ln in lines if ln.split()[:1] in (["vt"], ["f"], ["usemtl"], ["mtllib"])]

    for p in objs:
        lines = p.read_text().splitlines()
        k = next(k for k in own if kept(own[k]) == kept(lines))  # the file of the landmark it shows
        assert len(lines) == len(own[k]) and sum(ln.startswith("v ") for ln in lines) == meshes[k].asset.n_vertices
        libs = [ln.split(maxsplit=1)[1] for ln in lines if ln.startswith("mtllib")]
        assert libs and all((fdir / lib).is_file() for lib in libs)  # the material travels with the frames
    mtl = sorted(fdir.glob("*.mtl"))
    assert mtl and all((fdir / ln.split()[-1]).is_file() for m in mtl for ln in m.read_text().splitlines()
                       if ln.startswith("map_Kd"))
    # walk.glb: one mesh per run of frames of one landmark, its frames as morph targets
    doc = read_glb_json((tmp_path / "w" / "walk.glb").read_bytes())
    npz = np.load(tmp_path / "w" / "walk.npz", allow_pickle=False)
    runs = len(npz["landmark"])
    assert len(doc["nodes"]) == len(doc["meshes"]) == runs  # no cross-fade: one object per run
    targets = [len(m["primitives"][0].get("targets", [])) for m in doc["meshes"]]
    assert sum(t + 1 for t in targets) == len(range(0, 21, 4)) + (20 % 4 != 0)  # every chosen frame, once
    anim = doc["animations"][0]
    assert {c["target"]["path"] for c in anim["channels"]} == {"scale", "weights"} or max(targets) == 0
    scene = trimesh.load(tmp_path / "w" / "walk.glb", file_type="glb")
    assert len(scene.geometry) == runs


@pytest.mark.skipif(BLENDER is None and not os.environ.get("SHAPESPACE_REQUIRE_BLENDER"),
                    reason="Debian's blender package is not installed (.ci/run installs it)")
def test_blender_imports_a_walk_as_one_object_per_run_with_shape_keys(textured, tmp_path):
    src, out, meshes = textured
    assert BLENDER is not None, "SHAPESPACE_REQUIRE_BLENDER is set but blender is not installed"
    assert main(["deform", str(out), "--path", meshes[0].name, meshes[1].name, "--steps", "24", "--every", "2",
                 "--out", str(tmp_path / "w")]) == 0
    glb = tmp_path / "w" / "walk.glb"
    doc = read_glb_json(glb.read_bytes())
    script = tmp_path / "read.py"
    # Debian's Blender 3.4 importer still says numpy.bool, which numpy 1.24 removed
    script.write_text(
        "import json, sys, numpy\n"
        "numpy.bool = getattr(numpy, 'bool', bool)\n"
        "import bpy\n"
        "bpy.ops.wm.read_factory_settings(use_empty=True)\n"
        "bpy.ops.import_scene.gltf(filepath=sys.argv[-1])\n"
        "objs = [o for o in bpy.data.objects if o.type == 'MESH']\n"
        "print('RESULT' + json.dumps({'objects': [{'name': o.name, 'vertices': len(o.data.vertices),\n"
        "  'keys': len(o.data.shape_keys.key_blocks) if o.data.shape_keys else 0} for o in objs],\n"
        "  'fps': bpy.context.scene.render.fps,\n"
        "  'end': max(a.frame_range[1] for a in bpy.data.actions)}))\n")
    r = subprocess.run([BLENDER, "-b", "--factory-startup", "--python", str(script), "--", str(glb)],
                       capture_output=True, text=True, timeout=300)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT")]
    assert r.returncode == 0 and line, (r.stdout[-2000:], r.stderr[-2000:])
    got = json.loads(line[0][6:])
    names = [n["name"] for n in doc["nodes"]]
    assert sorted(o["name"] for o in got["objects"]) == sorted(names)
    for o, m in zip(sorted(got["objects"], key=lambda o: o["name"]), sorted(doc["meshes"], key=lambda m: m["name"])):
        n_t = len(m["primitives"][0].get("targets", []))
        assert o["keys"] == (n_t + 1 if n_t else 0)  # a Basis and one shape key per later frame
    n_frames = len(range(0, 25, 2))
    assert got["end"] == pytest.approx(n_frames / 15 * got["fps"], abs=0.05)  # 13 frames at 30/2 per second
