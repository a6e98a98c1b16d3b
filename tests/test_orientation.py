"""Inputs of mixed orientations (issue 37): ``PATH:AXIS`` gives an input folder or file its own
forward axis, which travels with each file into a collection's chunks, its cache and a
selection's copies, so a later ``build`` of the selection needs no flags."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shapespace.cli import main
from shapespace.errors import InputError
from shapespace.generators import load_generator
from shapespace.landmarks.collection import IngestConfig, find_mesh_inputs, find_meshes, mesh_input
from shapespace.landmarks.projection import ProjectionConfig
from shapespace.landmarks.selection import project_collection
from shapespace.meshes import load_mesh
from shapespace.meshes.mesh import axes_rotation
from shapespace.meshes.orient import oriented_bytes
from shapespace.shapes import export_family, generate
from shapespace.space.build import space_dir

CHAIRS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "chairs"


def _facing_plus_x(src: Path, dst: Path) -> list[Path]:
    """Copies of the (working-frame, -z facing) meshes of ``src`` turned to face +x, as the real
    chairs do: loading them with forward "+x" gives the originals back."""
    dst.mkdir(parents=True)
    R = axes_rotation("y", "+x")  # +x facing -> working frame; its transpose turns back
    out = []
    for f in sorted(src.glob("*.obj")):
        m = trimesh.load(f, process=False, force="mesh")
        trimesh.Trimesh(np.asarray(m.vertices) @ R, m.faces, process=False).export(dst / f.name)
        out.append(dst / f.name)
    return out


def test_an_input_may_carry_its_forward_axis_and_a_path_its_colons(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b:+x").mkdir()  # a folder whose own name ends in what reads as an axis
    a, b = str(tmp_path / "a"), str(tmp_path / "b:+x")
    assert mesh_input(a) == (Path(a), "-z") and mesh_input(a, "+z") == (Path(a), "+z")
    assert mesh_input(a + ":+x") == (Path(a), "+x") and mesh_input(a + ":-x", "+x") == (Path(a), "-x")
    assert mesh_input(b) == (Path(b), "-z")  # it exists: the whole string is the path
    assert mesh_input(b + ":-z", "+x") == (Path(b), "-z")  # split at the last ':'
    assert mesh_input(tmp_path / "a") == (Path(a), "-z")  # a Path object is a path, never split
    # no such path, and nothing after the ':' that reads as an axis: left for "no such file or folder"
    assert mesh_input(str(tmp_path / "x:y" / "data")) == (tmp_path / "x:y" / "data", "-z")
    for bad in (a + ":+y", a + ":", a + ":X", a + ":front", str(tmp_path / "nowhere") + ":+q"):
        with pytest.raises(InputError) as e:
            mesh_input(bad)
        assert str(e.value).startswith(bad + ": ") and "-z, +z, +x, -x" in str(e.value) and "\n" not in str(e.value)

    export_family("chair", 2, 1, tmp_path / "a")
    export_family("chair", 1, 2, tmp_path / "b:+x")
    got = find_mesh_inputs([a + ":+x", b, str(tmp_path / "a" / "chair_0000.obj")], forward="+z")
    assert [(f.name, fw) for f, fw in got] == [("chair_0000.obj", "+x"), ("chair_0001.obj", "+x"),
                                              ("chair_0000.obj", "+z"), ("chair_0000.obj", "+z")]
    assert find_meshes([a, b]) == [f for f, _ in find_mesh_inputs([a, b])]
    with pytest.raises(InputError, match="no such file or folder"):
        find_mesh_inputs([str(tmp_path / "nowhere") + ":+x"])


@pytest.mark.parametrize("fmt", ["obj", "glb", "gltf", "ply", "off", "stl"])
def test_a_file_turned_into_the_working_axes_loads_as_with_its_flags(tmp_path, fmt):
    s = generate("chair", 3)
    for up, forward in (("y", "+x"), ("z", "-x")):
        R = axes_rotation(up, forward)
        f = tmp_path / f"in_{up}.{fmt}"
        tm = trimesh.Trimesh(s.vertices @ R, s.faces, process=False)
        if fmt == "gltf":
            blob = next(iter(tm.export(file_type="gltf", embed_buffers=True).values()))
            f.write_bytes(blob if isinstance(blob, bytes) else blob.encode())
        else:
            tm.export(f)
        g = tmp_path / f"out_{up}.{fmt}"
        g.write_bytes(oriented_bytes(f, up, forward))
        want, got = load_mesh(f, up=up, forward=forward), load_mesh(g)
        np.testing.assert_array_equal(got.vertices, want.vertices)
        np.testing.assert_array_equal(got.faces, want.faces)
        assert np.abs(got.vertices - load_mesh(f).vertices).max() > 0.1  # the turn mattered
    assert oriented_bytes(f) == f.read_bytes()  # already in the working axes: the file as it is


def test_a_real_obj_is_turned_as_text_every_other_line_kept(tmp_path):
    src = CHAIRS / "ChairArms4.obj"
    turned = oriented_bytes(src, "y", "+x").decode().splitlines()
    orig = src.read_text().splitlines()
    assert len(turned) == len(orig)
    assert all(t == o for t, o in zip(turned, orig) if not o.startswith(("v ", "vn ")))
    x, y, z = orig[0].split()[1:4]
    assert turned[0].split()[1:4] == [z, y, x.lstrip("-") if x.startswith("-") else "-" + x]  # x' = z, z' = -x


def test_a_mixed_collection_projects_each_folder_as_alone_with_forward(tmp_path):
    export_family("chair", 3, 11, tmp_path / "procedural")
    export_family("chair", 3, 12, tmp_path / "flat")
    _facing_plus_x(tmp_path / "flat", tmp_path / "turned")
    G = load_generator("chair")
    cfg = ProjectionConfig.amortised(4)
    proc, turned = str(tmp_path / "procedural"), str(tmp_path / "turned")

    def run(inputs, cache, forward="-z"):
        items = [(str(f), fw) for f, fw in find_mesh_inputs(inputs, forward)]
        return project_collection(items, G, tmp_path / cache, cfg, chunk=3, generator_id="chair", progress=False,
                                  ingest=IngestConfig(forward=forward))

    mixed = run([turned + ":+x", proc], "mixed")
    alone = run([turned], "alone", forward="+x")  # the folder alone, loaded with --forward +x
    for k in ("latents", "fit"):
        np.testing.assert_array_equal(mixed[k][:3], alone[k])
    # (computed over the whole matrix at once: the same to float rounding)
    np.testing.assert_allclose(mixed["distances"][:3, :3], alone["distances"], rtol=1e-6)
    assert mixed["forward"] == ["+x"] * 3 + ["-z"] * 3 and mixed["up"] == ["y"] * 6
    # the same orientations spelled the other way round (--forward +x, the procedural folder :-z)
    other = run([turned, proc + ":-z"], "other", forward="+x")
    for k in ("latents", "fit", "distances"):
        np.testing.assert_array_equal(mixed[k], other[k])
    # without its axis the turned folder projects elsewhere (the axis is what made them agree)
    wrong = run([turned, proc], "wrong")
    assert not np.allclose(wrong["latents"][:3], mixed["latents"][:3], atol=1e-3)
    np.testing.assert_array_equal(wrong["latents"][3:], mixed["latents"][3:])  # same chunk, same files
    # the cache names every file's axis: a rerun in other orientations never reuses its latents
    man = json.loads((tmp_path / "mixed" / "collection.json").read_text())
    assert man["forwards"] == mixed["forward"] and man["ingest"]["forward"] == "-z"
    assert json.loads((tmp_path / "alone" / "collection.json").read_text())["forwards"] is None
    with pytest.raises(InputError, match="made with a different forwards"):
        run([turned, proc], "mixed")
    with pytest.raises(InputError, match="made with a different forwards"):
        run([turned + ":+x", proc + ":+z"], "mixed")
    with pytest.raises(InputError, match="made with a different (forwards|ingest)"):
        run([turned], "alone")
    again = run([turned + ":+x", proc], "mixed")  # the same orientations: the cache, as it was
    np.testing.assert_array_equal(again["latents"], mixed["latents"])


def test_build_of_a_mixed_selection_reads_every_mesh_in_the_working_frame(tmp_path, capsys):
    export_family("chair", 3, 21, tmp_path / "procedural")
    real = tmp_path / "real"
    real.mkdir()
    for name in ("ChairArms4.obj", "ChairNoArms3.obj"):  # two real chairs, facing +x
        shutil.copy(CHAIRS / name, real / name)
    sel = tmp_path / "sel"
    rc = main(["select", str(tmp_path / "procedural"), f"{real}:+x", "--start", "chair_0000.obj,ChairArms4.obj",
               "--n", "5", "--k", "4", "--refine-steps", "3", "--out", str(sel)])
    assert rc == 0, capsys.readouterr().err
    entries = json.loads((sel / "selection.json").read_text())["selected"]
    assert len(entries) == 5 and {e["forward"] for e in entries} == {"-z", "+x"}
    for e in entries:
        copy, src = sel / "meshes" / e["file"], Path(e["source"])
        want = load_mesh(src, forward=e["forward"])  # as the collection read it
        got = load_mesh(copy)  # no flags
        np.testing.assert_array_equal(got.vertices, want.vertices)
        np.testing.assert_array_equal(got.faces, want.faces)
        assert (copy.read_bytes() == src.read_bytes()) == (e["forward"] == "-z")  # turned only where needed
    # build of the selection's folder, no --forward: every landmark in the working frame
    rc = main(["build", str(sel / "meshes"), "--out", str(tmp_path / "s.space"), "--until", "meshes"])
    assert rc == 0, capsys.readouterr().err
    store = space_dir(tmp_path / "s.space")
    man = store.read_manifest()
    with np.load(store.file("meshes")) as arrays:
        for i, (rec, e) in enumerate(zip(man.landmarks, entries)):
            want = load_mesh(e["source"], forward=e["forward"])
            np.testing.assert_allclose(rec.normalization.apply(arrays[f"vertices_{i}"]), want.vertices, atol=1e-12)
            np.testing.assert_array_equal(arrays[f"faces_{i}"], want.faces)


def test_a_bad_axis_is_one_line_naming_the_input_on_every_mesh_command(tmp_path, capsys):
    export_family("chair", 4, 3, tmp_path / "m")
    m, o = str(tmp_path / "m"), str(tmp_path / "o")
    one = m + "/chair_0000.obj"
    cases = [
        (["select", m, m + ":+y", "--start", "chair_0000.obj", "--out", o], m + ":+y"),
        (["build", m + ":up", "--out", o], m + ":up"),
        (["landmarks", m + ":", "--out", o], m + ":"),
        (["add", str(tmp_path / "no.space"), m + ":+Y"], m + ":+Y"),
        (["locate", str(tmp_path / "no.space"), one + ":-y"], one + ":-y"),
        (["deform", one, one + ":z", "--out", o], one + ":z"),
        (["train-generator", m + ":y", "--out", str(tmp_path / "g.pt"), "--steps", "1"], m + ":y"),
    ]
    for args, where in cases:
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"shapespace: error: {where}: ") and "is not a forward axis" in err, (args, err)
        assert "\n" not in err and "Traceback" not in err
    assert not Path(o).exists() and not (tmp_path / "g.pt").exists()  # refused before any work


def test_add_locate_and_build_read_each_input_in_its_own_frame(tmp_path, monkeypatch, capsys):
    """What ``add`` and ``locate`` hand the space (a stand-in here: no space is built) and what
    ``build`` reads: each input in its own frame, ``PATH:AXIS`` the same as ``--forward``."""
    from types import SimpleNamespace

    from shapespace.cli import commands

    export_family("chair", 2, 31, tmp_path / "flat")
    turned = _facing_plus_x(tmp_path / "flat", tmp_path / "turned")
    seen: list = []

    class Stop(InputError):
        pass

    def locate(mesh, G):
        seen.append(mesh)
        return SimpleNamespace(to_dict=lambda: {})

    def add_landmarks(space, meshes, G, max_fit=None):
        seen.extend(meshes)
        raise Stop("add", "stopped by the test")

    space = SimpleNamespace(manifest=SimpleNamespace(generator={}), locate=locate)
    monkeypatch.setattr(commands.Space, "load", lambda path: space)
    monkeypatch.setattr(commands, "space_dir", lambda path: SimpleNamespace(read_manifest=lambda: space.manifest))
    monkeypatch.setattr(commands, "space_generator", lambda *a, **k: None)
    monkeypatch.setattr(commands, "add_landmarks", add_landmarks)
    flat = sorted((tmp_path / "flat").glob("*.obj"))
    want = [load_mesh(f, forward="+x") for f in turned] + [load_mesh(f) for f in flat]

    assert main(["locate", "x.space", f"{turned[0]}:+x", "--json"]) == 0
    assert main(["locate", "x.space", str(turned[0]), "--forward", "+x", "--json"]) == 0
    assert main(["add", "x.space", f"{tmp_path / 'turned'}:+x", str(tmp_path / "flat")]) == 2
    assert main(["add", "x.space", str(tmp_path / "turned"), f"{tmp_path / 'flat'}:-z", "--forward", "+x"]) == 2
    assert "stopped by the test" in capsys.readouterr().err
    got = [seen[0], seen[1]], seen[2:6], seen[6:10]
    for m in got[0]:
        np.testing.assert_array_equal(m.vertices, want[0].vertices)
    for ms in got[1:]:
        assert [m.name for m in ms] == [m.name for m in want]
        for m, w in zip(ms, want):
            np.testing.assert_array_equal(m.vertices, w.vertices)
            np.testing.assert_array_equal(m.faces, w.faces)
    args = SimpleNamespace(up="y", forward="-z")  # build reads its inputs as add does
    built = commands._space_meshes(args, commands.mesh_inputs(args, [f"{tmp_path / 'turned'}:+x"]))
    for m, w in zip(built, want[:2]):
        np.testing.assert_array_equal(m.vertices, w.vertices)

