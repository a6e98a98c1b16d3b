import json
import shutil

import numpy as np
import pytest
import torch
import trimesh

import shapespace.space.build as space_mod
import shapespace.space.stages as stages_mod
from shapespace.cli import main
from shapespace.errors import InputError
from shapespace.generators import check_generator, load_generator
from shapespace.generators.base import decode
from shapespace.meshes import from_arrays
from shapespace.meshes.animation import read_glb_json
from shapespace.shapes import export_family, generate_family
from shapespace.space import STAGE_NAMES as STAGES
from shapespace.space import Space, SpaceConfig, resample_path
from shapespace.space.build import space_dir
from shapespace.space.storage.inputs import generator_hash, space_generator
from shapespace.space.storage.manifest import GeneratorRecord
from shapespace.testing import tiny_space_config


def tiny_config() -> SpaceConfig:
    return tiny_space_config()


def finished(out):
    return {k: v["finished"] + str(v["seconds"]) for k, v in json.loads((out / "manifest.json").read_text())["stages"].items()}


def test_build_writes_every_stage(chairs):
    space, meshes, G, out = chairs
    man = json.loads((out / "manifest.json").read_text())
    assert man["format"] == "shapespace-space" and set(man["stages"]) == set(STAGES)
    assert man["config"]["fem"]["elements"] == 200 and man["generator"]["id"] == "chair"
    assert [m["name"] for m in man["landmarks"]] == [m.name for m in meshes]
    for f in out.glob("*.npz"):  # no pickled objects anywhere
        with np.load(f, allow_pickle=False) as d:
            assert all(d[k].dtype != object for k in d.files)
    assert not list(out.glob("*.partial.*"))
    # the landmark meshes come back in their original transform
    re = Space.load(out)
    for a, b in zip(re.meshes, meshes):
        np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-9)
        np.testing.assert_array_equal(a.faces, b.faces)
    assert re.info().landmarks == len(meshes) == 5 and re.fem.n_nodes == len(re.clouds)


def test_inference_at_landmarks_and_inside(chairs):
    space, meshes, G, out = chairs
    with torch.no_grad():
        want = decode(G, space.latents).float()
    got = space.clouds_at(space.positions)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-5)  # landmark nodes hold G(z_i) exactly
    np.testing.assert_array_equal(space.nearest_landmark(space.positions), np.arange(len(meshes)))
    # the cloud at a point is the barycentric blend of its element's node clouds
    x = space.positions[space.triangles[0]].mean(axis=0)
    el, bc = space.fem.locate(x[None])
    blend = sum(float(bc[0, k]) * space.clouds[space.fem.elements[el[0], k]] for k in range(3))
    torch.testing.assert_close(space.clouds_at(x[None])[0], blend, rtol=0, atol=1e-6)
    with pytest.raises(InputError, match="outside"):
        space.clouds_at(np.array([[10.0, 10.0]]))


def test_deform_and_walk(chairs):
    space, meshes, G, out = chairs
    d = space.deform(0, 1, steps=30)
    assert d.frames.shape == (31, len(meshes[0].vertices), 3)
    np.testing.assert_allclose(d.frames[0].numpy(), meshes[0].vertices, atol=1e-5)
    assert (d.frames[-1] - d.frames[0]).abs().max() > 0.01  # it moved
    # a walk from landmark 0 through the middle to the landmark farthest from it switches cells
    far = int(np.argmax(((space.positions - space.positions[0]) ** 2).sum(1)))
    pts = np.stack([space.positions[0], space.positions.mean(0), space.positions[far]])
    segs = space.walk(pts, steps=40)
    assert segs[0].landmark == 0 and segs[-1].landmark == far and len(segs) >= 2
    assert segs[0].start == 0 and segs[-1].stop == 41
    assert all(a.stop == b.start for a, b in zip(segs, segs[1:]))
    np.testing.assert_allclose(segs[0].frames[0].numpy(), meshes[0].vertices, atol=1e-5)
    x = resample_path(pts, 40)
    L = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()
    steps = np.linalg.norm(np.diff(x, axis=0), axis=1)  # even in arc length (chords cut the corner)
    np.testing.assert_allclose(x[[0, -1]], pts[[0, -1]])
    assert (steps <= L / 40 + 1e-12).all() and (np.isclose(steps, L / 40).sum() >= 39)


def test_rebuild_reuses_and_reruns_only_what_changed(chairs, tmp_path):
    space, meshes, G, out = chairs
    copy = tmp_path / "copy.space"  # the module's space stays as it is, for the other tests
    shutil.copytree(out, copy)
    before = finished(copy)
    Space.build(meshes, G, copy, tiny_config(), generator_id="chair", progress=False)
    assert finished(copy) == before  # nothing reran
    cfg = tiny_config()
    cfg.fem.elements = 260
    Space.build(meshes, G, copy, cfg, generator_id="chair", progress=False)
    after = finished(copy)
    changed = {k for k in STAGES if after[k] != before[k]}
    assert changed == {"fem", "phi", "cache"}


def test_a_space_built_before_the_lbfgs_solvers_loads_with_what_it_was_built_with(chairs, tmp_path):
    """A manifest written before the L-BFGS geodesics, restart pruning and the metric
    preconditioner (no such settings in its config) loads, and its config says what that
    build did (Adam, every restart, no metric), not today's defaults."""
    space, meshes, G, out = chairs
    old = tmp_path / "old.space"
    shutil.copytree(out, old)
    man = json.loads((old / "manifest.json").read_text())
    for sub, name in (("geodesics", "method"), ("geodesics", "metric_damping"), ("geodesics", "tol"),
                      ("projection", "prune_at"), ("phi", "metric_damping")):
        del man["config"][sub][name]
    d = space_dir(old)
    for name, h in d.hashes(d.parse_manifest(man)).items():  # the hashes such a build recorded
        man["stages"][name]["hash"] = h
    (old / "manifest.json").write_text(json.dumps(man))
    loaded = Space.load(old)
    assert loaded.config.geodesics.method == "adam" and loaded.config.projection.prune_at == 0
    assert loaded.config.phi.metric_damping == 0.0
    np.testing.assert_array_equal(loaded.clouds_at(space.positions[:2]), space.clouds_at(space.positions[:2]))
    # a fresh build's config says today's defaults
    assert space.config.geodesics.method == "lbfgs" and space.config.projection.prune_at > 0


def test_damaged_and_foreign_files(chairs, tmp_path):
    space, meshes, G, out = chairs
    bad = tmp_path / "bad.space"
    bad.mkdir()
    with pytest.raises(InputError, match="no manifest"):
        Space.load(bad)
    (bad / "manifest.json").write_text('{"format": "something-else"}')
    with pytest.raises(InputError, match="not a shapespace .space"):
        Space.load(bad)
    (bad / "manifest.json").write_text("{not json")
    with pytest.raises(InputError, match="unreadable manifest"):
        Space.load(bad)
    copy = tmp_path / "copy.space"
    shutil.copytree(out, copy)
    (copy / "fem.npz").write_bytes(b"garbage")
    with pytest.raises(InputError, match="fem.npz"):
        Space.load(copy)
    # settings edited by hand (or a build killed after the manifest was updated): stale, said so
    man = json.loads((copy / "manifest.json").read_text())
    man["config"]["fem"]["elements"] = 999
    (copy / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(InputError, match="out of date.*fem, phi, cache"):
        Space.load(copy)
    with pytest.raises(InputError, match="at least 4"):
        Space.build(meshes[:3], G, tmp_path / "few.space", tiny_config(), progress=False)


def test_cli_info_deform_walk_replay(chairs, tmp_path, capsys):
    space, meshes, G, out = chairs
    assert main(["info", str(out)]) == 0
    assert f"{len(meshes)} landmarks" in capsys.readouterr().out
    a, b = space.names[0], space.names[1]
    assert main(["deform", str(out), "--from", a, "--to", b, "--steps", "20", "--every", "10",
                 "--out", str(tmp_path / "d")]) == 0
    assert len(list((tmp_path / "d" / "frames").glob("*.obj"))) == 3
    assert (tmp_path / "d" / "filmstrip.png").stat().st_size > 1000 and (tmp_path / "d" / "map.png").exists()
    c = space.positions.mean(0)
    p = [f"{space.positions[0][0]},{space.positions[0][1]}", f"{c[0]},{c[1]}", space.names[2]]
    assert main(["deform", str(out), "--path", *p, "--steps", "24", "--out", str(tmp_path / "w")]) == 0
    first = np.load(tmp_path / "w" / "walk.npz", allow_pickle=False)
    # the walk file replays exactly
    assert main(["deform", str(out), "--path", str(tmp_path / "w" / "walk.json"), "--out", str(tmp_path / "r")]) == 0
    again = np.load(tmp_path / "r" / "walk.npz", allow_pickle=False)
    assert set(first.files) == set(again.files)
    for k in first.files:
        np.testing.assert_array_equal(first[k], again[k])
    # with a cross-fade: the fading frames in the npz, both meshes in the animated walk.glb
    assert main(["deform", str(out), "--path", *p, "--steps", "24", "--blend", "6", "--out", str(tmp_path / "b")]) == 0
    blended = np.load(tmp_path / "b" / "walk.npz", allow_pickle=False)
    assert len(blended["landmark"]) > 1  # from landmark 0 to landmark 2: at least one switch, so a fade
    assert any(k.startswith("fade_in_") for k in blended.files) and any(k.startswith("fade_out_") for k in blended.files)
    plain_glb = read_glb_json((tmp_path / "w" / "walk.glb").read_bytes())
    blend_glb = read_glb_json((tmp_path / "b" / "walk.glb").read_bytes())
    plain = np.load(tmp_path / "w" / "walk.npz", allow_pickle=False)
    picks = [0, 10, 20, 24]  # every 10th of 25 frames, and the last
    shown = [s for s, (a, b) in enumerate(zip(plain["start"], plain["stop"])) if any(a <= t < b for t in picks)]
    assert len(plain_glb["nodes"]) == len(shown)  # one mesh per run of one landmark's chosen frames
    # every 10th of 25 frames, and the last: each run's first chosen frame the base, the others targets
    assert sum(len(m["primitives"][0].get("targets", [])) + 1 for m in plain_glb["meshes"]) == 4
    assert len(blend_glb["nodes"]) >= len(plain_glb["nodes"]) and "animations" in blend_glb
    capsys.readouterr()
    assert main(["deform", str(out), "--path", *p, "--blend", "-1", "--out", str(tmp_path / "x")]) == 2
    assert "--blend" in capsys.readouterr().err
    assert main(["deform", str(out), "--path", "9,9", "0,0", "--out", str(tmp_path / "x")]) == 2
    assert "outside the exploration space" in capsys.readouterr().err
    assert main(["deform", str(out), "--from", "nope", "--to", b, "--out", str(tmp_path / "x")]) == 2
    assert "no such landmark" in capsys.readouterr().err


def test_cli_build_refuses_missing_meshes_and_a_file_as_the_space(tmp_path, capsys):
    """(A whole build from files through the CLI, its printout and its stored config are checked
    by test_landmarks' partial-space test, which `build` finishes.)"""
    export_family("chair", 4, 50, tmp_path / "meshes")
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps(tiny_config().to_dict()))
    assert main(["build", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.space")]) == 2
    assert "nowhere" in capsys.readouterr().err
    (tmp_path / "file.space").write_text("not a directory")
    assert main(["build", str(tmp_path / "meshes"), "--config", str(cfg), "--out", str(tmp_path / "file.space")]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_killed_build_resumes_from_the_last_chunk(tmp_path, monkeypatch):
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("chair", 5, 60)]
    G = load_generator("chair")
    cfg = tiny_config()
    cfg.projection_chunk = 2
    real = stages_mod.project
    calls = []

    def dies_on_second_chunk(generator, ms, *a, **k):
        calls.append(len(ms))
        if len(calls) == 2:
            raise KeyboardInterrupt  # the user's Ctrl-C in the middle of the stage
        return real(generator, ms, *a, **k)

    monkeypatch.setattr(stages_mod, "project", dies_on_second_chunk)
    with pytest.raises(KeyboardInterrupt):
        Space.build(meshes, G, tmp_path / "k.space", cfg, progress=False)
    assert list((tmp_path / "k.space").glob("projection.partial.*.npz"))  # the first chunk survived
    calls.clear()
    def counts(generator, ms, *a, **k):
        calls.append(len(ms))
        return real(generator, ms, *a, **k)

    monkeypatch.setattr(stages_mod, "project", counts)
    # the stages after the projection are not what this test is about: stop there
    man = space_mod.build_space(meshes, G, tmp_path / "k.space", cfg, progress=False, until="projection")
    assert calls == [2, 1]  # only the chunks not finished before the kill
    assert "projection" in man.stages and not list((tmp_path / "k.space").glob("*.partial.*"))
    with np.load(tmp_path / "k.space" / "projection.npz", allow_pickle=False) as d:
        assert len(d["latents"]) == 5


class PlainGenerator(torch.nn.Module):
    """A generator written here, not one of ours: only what ``generators.base.Generator`` asks."""

    n_points = 64
    latent_shape = (6,)

    def __init__(self):
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.register_buffer("sphere", torch.nn.functional.normalize(torch.randn(64, 3, generator=g), dim=1))
        self.lin = torch.nn.Linear(6, 3)

    @property
    def device(self):
        return self.sphere.device

    def forward(self, z):  # (B, 6) -> (B, 64, 3): the sphere stretched per axis and moved
        s = self.lin(z)
        return self.sphere[None] * (1.0 + 0.3 * torch.tanh(s))[:, None, :] + 0.1 * z[:, None, 3:6]

    def sample_latent(self, n, seed=None):
        return torch.randn(n, 6, generator=torch.Generator().manual_seed(seed or 0))


def test_a_space_builds_with_a_generator_written_elsewhere(tmp_path):
    G = PlainGenerator()
    check_generator(G)
    meshes = []
    for i, ext in enumerate([(1, 1, 1), (1.6, 0.8, 1), (0.7, 1.5, 1.2), (1.2, 1.2, 0.6), (0.9, 0.6, 1.4)]):
        b = trimesh.creation.box(extents=ext)
        meshes.append(from_arrays(b.vertices, b.faces, name=f"box_{i}"))
    cfg = tiny_config().with_options(projection={"start_points": 256, "max_points": 256},
                                     switch={"samples": 128}, fem={"elements": 60})
    space = Space.build(meshes, G, tmp_path / "plain.space", cfg, generator_id="plain", progress=False)
    assert space.clouds.shape[1:] == (64, 3) and space.latents.shape == (5, 6)
    with torch.no_grad():
        torch.testing.assert_close(space.clouds_at(space.positions), G(space.latents).float(), rtol=0, atol=1e-5)
    d = space.deform("box_0", "box_1", steps=8)
    assert d.frames.shape == (9, 8, 3) and (d.frames[-1] - d.frames[0]).abs().max() > 1e-3


def test_a_space_finds_the_generator_it_was_built_with(tmp_path):
    """A space built with a shipped default whose weights were retrained since still gets its
    own weights (the earlier defaults stay installed as NAME-v1); weights nobody ships, or a
    generator the user names with other weights, are refused with one line."""
    def recorded(gid: str, weights: str) -> GeneratorRecord:  # what a manifest says (sizes unused)
        return GeneratorRecord(gid, weights, 1, (1,))

    for name in ("chair", "table"):
        old = load_generator(f"{name}-v1")
        assert generator_hash(old) != generator_hash(load_generator(name))  # retrained
        G = space_generator(recorded(name, generator_hash(old)), "old.space")
        assert generator_hash(G) == generator_hash(old) and G.config.pointwise is False
    new = load_generator("chair")
    assert new.config.pointwise is True
    man = recorded("chair", generator_hash(new))
    assert generator_hash(space_generator(man, "new.space")) == generator_hash(new)
    with pytest.raises(InputError, match="no longer ships"):
        space_generator(recorded("chair", "0" * 16), "lost.space")
    with pytest.raises(InputError, match="pass it with --generator"):
        space_generator(recorded("tiny", "0" * 16), "tests/data/space_v1.space")
    with pytest.raises(InputError, match="weights differ"):
        space_generator(man, "new.space", name="table")
