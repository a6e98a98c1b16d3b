"""The Blender file of a baked space (``portable.blender``): headless Blender (Debian's) builds
it from the bake, and a second Blender run opens it, moves the controller and reads the meshes
the drivers make: the landmark of the controller's Voronoi cell is the one shown, its mesh is
``Space.mesh_at``'s within the bake's error, its materials are the GLB's, every driver is a
simple expression (no auto-run), and a walk is the controller's keyframes. Without Blender,
the errors are one line."""

from __future__ import annotations

import json
import os
import shutil
import stat
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from shapespace.errors import InputError, ShapespaceError
from shapespace.meshes.gltf import _split_glb
from shapespace.portable.blender import export_blender, find_blender
from shapespace.space.bake import BakeConfig, bake_space, check_points
from shapespace.space.bake import space_hull as hull_of
from shapespace.space.bake_folder import write_bake
from shapespace.space.export import read_walk
from shapespace.space.space import resample_path

BLENDER = shutil.which("blender")
needs_blender = pytest.mark.skipif(BLENDER is None and not os.environ.get("SHAPESPACE_REQUIRE_BLENDER"),
                                   reason="Debian's blender package is not installed (.ci/run installs it)")
PAINTED = 1  # the landmark whose GLB gets a material of its own (the boxes have none)
WALK_STEPS = 12

#: the second Blender run: open the file, check the walk's keyframes, then put the controller
#: at each point and read what the drivers made (every landmark's shown flag and the shown
#: one's evaluated mesh, in object coordinates; its transform is the identity but for the
#: driven scale)
READER = r'''
import json, sys
import bpy
job = json.load(open(sys.argv[-1]))
bpy.ops.wm.open_mainfile(filepath=job["blend"])
scene = bpy.context.scene
ctl = bpy.data.objects["shapespace controller"]
lms = sorted((o for o in bpy.data.objects if "shapespace_landmark" in o), key=lambda o: o["shapespace_landmark"])
out = {"autoexec_fail": bool(bpy.app.autoexec_fail), "frames": [scene.frame_start, scene.frame_end], "walk": []}
for f in (scene.frame_start, (scene.frame_start + scene.frame_end) // 2, scene.frame_end):
    scene.frame_set(f)
    out["walk"].append([f, list(ctl.matrix_local.translation)])
ctl.animation_data_clear()
out["drivers"] = [{"id": idb.name, "path": fc.data_path, "expression": fc.driver.expression,
                   "simple": fc.driver.is_simple_expression, "type": fc.driver.type, "valid": fc.driver.is_valid}
                  for idb in list(bpy.data.objects) + list(bpy.data.shape_keys) if idb.animation_data
                  for fc in idb.animation_data.drivers]
out["landmarks"] = [{"name": o.name, "k": o["shapespace_landmark"], "rest": [list(v.co) for v in o.data.vertices],
                     "materials": [s.material.name for s in o.material_slots if s.material],
                     "keys": [{"name": kb.name, "min": kb.slider_min, "max": kb.slider_max,
                               "driven": o.data.shape_keys.animation_data is not None and any(
                                   fc.data_path == f'key_blocks["{kb.name}"].value'
                                   for fc in o.data.shape_keys.animation_data.drivers)}
                              for kb in o.data.shape_keys.key_blocks[1:]]} for o in lms]
out["points"] = []
for x, y in job["points"]:
    ctl.location = (x, y, 0.0)
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    shown = []
    for o in lms:
        e = o.evaluated_get(dg)
        if e.matrix_world.to_scale().length > 1e-3:
            shown.append(o["shapespace_landmark"])
            verts = [list(v.co) for v in e.data.vertices]
    out["points"].append({"shown": shown, "vertices": verts if len(shown) == 1 else None})
json.dump(out, open(job["out"], "w"))
print("READER_DONE")
'''


def _to_blender(v: np.ndarray) -> np.ndarray:
    """glTF's y-up file frame -> Blender's z up, as its importer turns it: (x, y, z) -> (x, -z, y)."""
    return np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)


def _paint(glb: Path) -> None:
    """Make the GLB of a box a file of two parts (nodes) with a material each, as a user's file
    may be (the box GLBs have one part and no material): the second part a copy of the first
    (its own mesh, the same accessors, modes included)."""
    doc, binary = _split_glb(glb.read_bytes())
    doc["materials"] = [{"name": name, "pbrMetallicRoughness": {"baseColorFactor": colour}}
                        for name, colour in (("painted", [0.8, 0.3, 0.1, 1.0]), ("varnished", [0.2, 0.3, 0.8, 1.0]))]
    assert len(doc["meshes"]) == 1
    second = json.loads(json.dumps(doc["meshes"][0]))
    second["name"] += "_seat"
    doc["meshes"].append(second)
    for i, mesh in enumerate(doc["meshes"]):
        for prim in mesh["primitives"]:
            prim["material"] = i
    doc["nodes"].append({"name": "seat", "mesh": 1})
    doc["scenes"][doc.get("scene", 0)]["nodes"].append(len(doc["nodes"]) - 1)
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    binary = bytes(binary) + b"\0" * (-len(binary) % 4)
    head = struct.pack("<III", 0x46546C67, 2, 28 + len(js) + len(binary))
    glb.write_bytes(head + struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942)
                    + binary)


@pytest.fixture(scope="module")
def baked(boxes, tmp_path_factory):
    d, space = tmp_path_factory.mktemp("blender"), boxes
    bake = bake_space(space, BakeConfig(), progress=False)
    write_bake(space, bake, d / "bake", progress=False)
    _paint(d / "bake" / "landmarks" / f"{PAINTED}.glb")
    return space, bake, d / "bake"


@pytest.fixture(scope="module")
def opened(baked, tmp_path_factory):
    """The exported file (with a walk from landmark 0 through the middle to landmark 3) and
    what the reader found in it at 20 random points of the space."""
    assert BLENDER is not None, "SHAPESPACE_REQUIRE_BLENDER is set but blender is not installed"
    space, bake, folder = baked
    d = tmp_path_factory.mktemp("opened")
    walk = np.stack([space.positions[0], space.positions.mean(0), space.positions[3]])
    (d / "walk.json").write_text(json.dumps({"points": walk.tolist(), "steps": WALK_STEPS}))
    blend = export_blender(folder, d / "boxes.blend", walk=d / "walk.json")
    assert blend == d / "boxes.blend" and blend.is_file()
    assert sorted(p.name for p in d.iterdir()) == ["boxes.blend", "walk.json"]  # no temporary file, no .blend1
    points = check_points(space, hull_of(space), 20, seed=11)
    job = {"blend": str(blend), "points": points.tolist(), "out": str(d / "read.json")}
    (d / "job.json").write_text(json.dumps(job))
    (d / "read.py").write_text(READER)
    r = subprocess.run([BLENDER, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(d / "read.py"),
                        "--", str(d / "job.json")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "READER_DONE" in r.stdout, (r.stdout[-2000:], r.stderr[-2000:])
    return points, walk, json.loads((d / "read.json").read_text())


@needs_blender
def test_the_controller_shows_the_spaces_mesh_with_simple_drivers(baked, opened):
    space, bake, folder = baked
    points, _, got = opened
    manifest = json.loads((folder / "space.json").read_text())
    # drivers: scripted simple expressions (evaluated without Python: no auto-run prompt)
    assert got["drivers"] and all(d["type"] == "SCRIPTED" and d["simple"] and d["valid"] for d in got["drivers"])
    assert max(len(d["expression"]) for d in got["drivers"]) < 256
    assert not got["autoexec_fail"]
    lms = got["landmarks"]
    assert [lm["k"] for lm in lms] == list(range(len(space.names))) and [lm["name"] for lm in lms] == space.names
    for lm, rec in zip(lms, manifest["landmarks"]):
        assert [kb["name"] for kb in lm["keys"]] == [f"mode_{i}" for i in range(rec["modes"])]
        assert all(kb["driven"] and kb["min"] == -1 and kb["max"] == 1 for kb in lm["keys"])
        assert lm["materials"]  # the GLB's, or a default where it has none
    assert lms[PAINTED]["materials"] == ["painted", "varnished"]  # its two parts, one object
    assert len(lms[PAINTED]["rest"]) == 2 * len(space.meshes[PAINTED].vertices)
    errs, exact = [], []
    for x, p in zip(points, got["points"]):
        k, v = space.mesh_at(x)
        assert p["shown"] == [k], (x, p["shown"], k)  # exactly one landmark shows: the Voronoi cell's
        m = space.meshes[k]
        rest = _to_blender(m.normalization.invert(m.vertices))
        diag = np.linalg.norm(np.ptp(rest, axis=0))
        dist, idx = cKDTree(rest).query(np.asarray(lms[k]["rest"]))
        assert dist.max() <= 1e-5 * diag  # every Blender vertex is a working vertex at rest
        ours = np.asarray(p["vertices"])
        errs.append(np.linalg.norm(ours - _to_blender(m.normalization.invert(v))[idx], axis=1).max() / diag)
        baked_v = bake.landmarks[k].vertices(m.vertices.astype(np.float64), x[None])[0]
        exact.append(np.linalg.norm(ours - _to_blender(m.normalization.invert(baked_v))[idx], axis=1).max() / diag)
    print(f"Blender vs mesh_at: max {max(errs):.2e}; vs the bake's own evaluation: max {max(exact):.2e}; "
          f"the bake's error max {manifest['error']['max']:.2e}")
    assert max(exact) <= 1e-4  # the drivers compute the bake's interpolation (float32)
    assert max(errs) <= 0.01 and max(errs) <= manifest["error"]["max"] + 2 * max(exact) + 5e-3


@needs_blender
def test_a_walk_is_the_controllers_keyframes(opened):
    _, walk, got = opened
    want = resample_path(walk, WALK_STEPS)
    assert got["frames"] == [1, WALK_STEPS + 1]
    (f0, a), (fm, mid), (f1, b) = got["walk"]
    np.testing.assert_allclose(a, [*want[0], 0], atol=1e-5)
    np.testing.assert_allclose(mid, [*want[fm - 1], 0], atol=1e-5)
    np.testing.assert_allclose(b, [*want[-1], 0], atol=1e-5)


def test_no_blender_is_one_line(baked, tmp_path, monkeypatch):
    _, _, folder = baked
    with pytest.raises(InputError) as e:
        export_blender(folder, tmp_path / "x.blend", blender_bin=tmp_path / "nope" / "blender")
    assert e.value.source == "--blender-bin" and "no such file" in str(e.value) and "\n" not in str(e.value)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(InputError, match="no Blender found on PATH; install it or pass --blender-bin"):
        find_blender()
    assert not (tmp_path / "x.blend").exists()


def test_a_failing_blender_is_one_line_and_leaves_no_file(baked, tmp_path):
    _, _, folder = baked
    fake = tmp_path / "blender"
    fake.write_text("#!/bin/sh\necho 'Read blend: nothing' \necho 'Error: Python: RuntimeError: boom' >&2\nexit 1\n")
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    assert find_blender(fake) == str(fake)
    out = tmp_path / "out" / "x.blend"
    with pytest.raises(ShapespaceError) as e:
        export_blender(folder, out, blender_bin=fake)
    assert "boom" in str(e.value) and "\n" not in str(e.value) and "x.blend" in str(e.value)
    assert not out.exists() and not any(out.parent.iterdir())
    walk = tmp_path / "walk.json"
    walk.write_text(json.dumps({"points": [[0, 0], [50, 50]], "steps": 4}))
    with pytest.raises(InputError, match="leaves the space"):
        export_blender(folder, out, blender_bin=fake, walk=walk)
    with pytest.raises(InputError, match="^--walk: the walk leaves the space"):  # as the CLI passes it: read
        export_blender(folder, out, blender_bin=fake, walk=read_walk(walk))
