"""Collections as users have them: nested folders (ShapeNet's layout), bad files skipped with a
reason, the amortised projection, and resuming a killed ``select`` without redoing a mesh."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shapespace.cli.options import collection_projection
from shapespace.errors import InputError
from shapespace.generators import load_generator
from shapespace.generators.style import StyleSphereConfig, StyleSphereGenerator
from shapespace.landmarks.collection import IngestConfig, collection_name, find_meshes, read_mesh
from shapespace.landmarks.projection import ProjectionConfig, has_encoder, project
from shapespace.landmarks.selection import project_collection
from shapespace.meshes import load_meshes
from shapespace.shapes import export_family


def _shapenet_tree(root: Path, n: int = 6) -> list[str]:
    """``n`` procedural chairs in ShapeNet's layout under two synsets; returns the model ids."""
    flat = root.parent / "flat"
    export_family("chair", n, 3, flat)
    ids = []
    for i, f in enumerate(sorted(flat.glob("*.obj"))):
        model = f"{'abcdef'[i % 6]}{i:03d}model"
        d = root / ("03001627" if i % 2 else "04379243") / model / "models"
        d.mkdir(parents=True)
        (d / "model_normalized.obj").write_bytes(f.read_bytes())
        (d / "model_normalized.json").write_text("{}")  # ShapeNet's other files are not meshes
        ids.append(model)
    return ids


def test_find_meshes_walks_shapenet_and_names_models(tmp_path):
    ids = _shapenet_tree(tmp_path / "ShapeNetCore", 6)
    (tmp_path / "ShapeNetCore" / ".cache").mkdir()
    (tmp_path / "ShapeNetCore" / ".cache" / "x.obj").write_text("v 0 0 0\n")
    files = find_meshes(tmp_path / "ShapeNetCore")
    assert len(files) == 6 and all(f.name == "model_normalized.obj" for f in files)  # hidden folder left out
    assert sorted(collection_name(f) for f in files) == sorted(ids)
    assert files == sorted(files, key=lambda f: f.relative_to(tmp_path / "ShapeNetCore").as_posix())
    with pytest.raises(InputError, match="no mesh files"):
        find_meshes(tmp_path / "ShapeNetCore", recursive=False)
    with pytest.raises(InputError, match="no such file or folder"):
        find_meshes(tmp_path / "nowhere")
    assert read_mesh(files[0]).name == collection_name(files[0])


def test_read_mesh_refuses_what_cannot_be_used_with_a_reason(tmp_path):
    trimesh.creation.icosphere(subdivisions=3).export(tmp_path / "big.obj")  # 1280 faces
    (tmp_path / "empty.obj").write_bytes(b"")
    (tmp_path / "junk.ply").write_bytes(b"\x00\x01 not a mesh at all")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n")
    with pytest.raises(InputError, match="1280 faces, over the limit of 1000"):
        read_mesh(tmp_path / "big.obj", IngestConfig(max_faces=1000))
    with pytest.raises(InputError, match="over the limit of 0.001 MB"):
        read_mesh(tmp_path / "big.obj", IngestConfig(max_file_mb=0.001))
    with pytest.raises(InputError, match="empty file"):
        read_mesh(tmp_path / "empty.obj")
    for bad in ("junk.ply", "flat.obj"):
        with pytest.raises(InputError) as e:
            read_mesh(tmp_path / bad)
        assert str(e.value).startswith(str(tmp_path / bad)) and "\n" not in str(e.value)


def test_amortised_projection_fits_nearly_as_well_in_far_less_work(tmp_path):
    G = load_generator("chair")
    assert has_encoder(G)
    export_family("chair", 3, 7, tmp_path)
    meshes = [(m.vertices, m.faces) for m in load_meshes(tmp_path)]
    full_cfg = ProjectionConfig(iterations=60, restarts=2, double_every=30)
    # every fit measured on as many surface samples as the full path's (the amortised path
    # measures on 2048 by default: its distances come out larger by the sampling alone)
    at = {"fit_points": full_cfg.max_points}
    enc = project(G, meshes, ProjectionConfig.amortised(0, **at), progress=False).fit
    refined = project(G, meshes, ProjectionConfig.amortised(30, **at), progress=False).fit
    full = project(G, meshes, full_cfg, progress=False).fit
    # the encoder alone lands near the shape; a few steps bring it within 10% of a full fit
    assert enc.mean() < 1.3 * full.mean() and refined.mean() <= enc.mean() and refined.mean() < 1.1 * full.mean()


def test_select_on_a_nested_tree_skips_bad_files_and_says_why(tmp_path):
    root = tmp_path / "ShapeNetCore"
    ids = _shapenet_tree(root, 6)
    bad = root / "03001627" / "zzbroken" / "models"
    bad.mkdir(parents=True)
    (bad / "model_normalized.obj").write_text("this is not an obj file\n")
    (root / "03001627" / "zzempty.obj").write_bytes(b"")
    out = tmp_path / "sel"
    cmd = [sys.executable, "-m", "shapespace", "select", str(root), "--start", ids[0], "--n", "4", "--k", "3",
           "--generator", "chair", "--out", str(out), "--refine-steps", "5"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "skipped 2 of 8" in r.stdout
    skipped = json.loads((out / "cache" / "skipped.json").read_text())
    assert sorted(Path(s["source"]).name for s in skipped) == ["model_normalized.obj", "zzempty.obj"]
    assert all(s["reason"] for s in skipped) and any(s["reason"] == "empty file" for s in skipped)
    sel = json.loads((out / "selection.json").read_text())
    assert sel["selected"][0]["name"] == ids[0] and len({e["name"] for e in sel["selected"]}) == 4
    assert all((out / "meshes" / e["file"]).is_file() and e["file"].endswith(e["name"] + ".obj")
               for e in sel["selected"])
    # a skipped start shape, and full-projection options on the amortised path: one line each
    for extra, msg in (([], "start shape cannot be used"), (["--iterations", "5"], "--iterations: is a setting")):
        args = cmd[:6] + ["zzbroken" if not extra else ids[0]] + cmd[7:] + extra
        r = subprocess.run(args, capture_output=True, text=True, timeout=600)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_killed_select_resumes_without_redoing_a_finished_mesh(tmp_path):
    export_family("chair", 12, 5, tmp_path / "col")
    files = find_meshes(tmp_path / "col")
    G = load_generator("chair")
    cfg = ProjectionConfig.amortised(4)
    ref = project_collection(files, G, tmp_path / "ref", cfg, chunk=1, generator_id="chair", progress=False)

    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "shapespace", "select", str(tmp_path / "col"), "--start", "chair_0000.obj",
           "--n", "3", "--k", "4", "--refine-steps", "4", "--chunk", "1", "--out", str(out)]
    part = out / "cache" / "projection.partial.npz"
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while not part.exists() and p.poll() is None and time.time() - t0 < 300:
        time.sleep(0.02)
    p.kill()  # SIGKILL: no handler runs
    p.wait()
    assert part.exists(), "the run ended before its first chunk was written"
    with np.load(part) as a:
        finished = len(a["reason"])
    assert 0 < finished < len(files)
    # the finished meshes' files are gone: redoing any of them would skip it as unreadable
    for f in files[:finished]:
        f.unlink()
    res = project_collection(files, G, out / "cache", cfg, chunk=1, generator_id="chair", progress=False,
                             ingest=IngestConfig())
    assert res["skipped"] == [] and len(res["sources"]) == len(files)
    for k in ("latents", "fit", "distances"):
        np.testing.assert_array_equal(res[k], ref[k])


def test_the_amortised_path_needs_an_encoder_else_select_projects_fully(caplog):
    args = argparse.Namespace(projection="amortised", refine_steps=7, iterations=None, restarts=None,
                              generator="tiny")
    assert collection_projection(args, load_generator("chair")) == ProjectionConfig.amortised(7)
    bare = StyleSphereGenerator(StyleSphereConfig(n_points=96, latent_dim=8, width=16, style_dim=8, global_dim=16))
    assert not has_encoder(bare)
    with caplog.at_level("WARNING"):
        assert collection_projection(args, bare) == ProjectionConfig()
    assert "has no encoder" in caplog.text
    args.projection = "full"
    args.iterations = 40
    full = collection_projection(args, load_generator("chair"))
    assert full.iterations == 40 and full.restarts == ProjectionConfig().restarts
