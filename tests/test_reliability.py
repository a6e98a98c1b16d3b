"""Bad input over every subcommand gets one line (no traceback); damaged or tampered artifacts
are refused when opened; nothing is lost or half-written (kills, a full disk, two writers)."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import shapespace.cli.commands as commands
from shapespace.cli import main
from shapespace.errors import InputError
from shapespace.generators import load_generator, save_generator
from shapespace.meshes import load_mesh
from shapespace.shapes import export_family
from shapespace.space import STAGES, Space, SpaceConfig, SpaceDir, build_space
from shapespace.space.export import export_deformation, frame_indices
from shapespace.store import atomic
from shapespace.store.files import file_sha256
from shapespace.testing.gltf import chain_glb
from test_store import DATA, _v1_inputs


def run_or_kill(cmd: list[str], timeout: float | None = None) -> bool:
    """Run ``cmd``; True if it exits 0 in ``timeout`` s, else SIGKILL it (no cleanup handlers run)."""
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        return p.wait(timeout=timeout) == 0
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return False


@pytest.fixture(scope="module")
def space_dir(boxes):
    """The version-1 fixture (this module's copy), upgraded in place (no stage reruns; file
    hashes recorded)."""
    d = boxes.path
    G, meshes = _v1_inputs()
    man = json.loads((d / "manifest.json").read_text())
    build_space(meshes, G, d, SpaceConfig.from_dict(man["config"]), generator_id="tiny", progress=False)
    return d


@pytest.fixture(scope="module")
def files(tmp_path_factory, space_dir):
    t = tmp_path_factory.mktemp("bad")
    (t / "meshes").mkdir()
    for i, ext in enumerate([(1, 1, 1), (1.6, 0.8, 1), (0.7, 1.5, 1.2), (1.2, 1.2, 0.6)]):
        trimesh.creation.box(extents=ext).export(t / "meshes" / f"b{i}.obj")
    (t / "dups").mkdir()
    for i in range(4):
        shutil.copy(t / "meshes" / "b0.obj", t / "dups" / f"same{i}.obj")
    (t / "afile").write_text("x")
    cfgs = {"str": {"fem": {"elements": "many"}}, "list": [1, 2], "int": 7, "unknown": {"bogus": 1},
            "nan": {"flow": {"smoothing": float("nan")}}}
    for k, v in cfgs.items():
        (t / f"cfg_{k}.json").write_text(json.dumps(v))
    (t / "notjson.json").write_text("{nope")
    # nested deeply enough to exhaust the JSON parser's recursion; a value the CLI refuses
    deep = "[" * 100_000 + "]" * 100_000
    (t / "cfg_deep.json").write_text('{"fem": ' + deep + "}")
    (t / "cfg_negative.json").write_text(json.dumps({"fem": {"elements": -5}}))
    # landmark names that read as an index, or break a label's line
    for name, stems in (("digits", ["0", "1", "2", "3"]), ("crlf", ["a\r\nb", "c", "d", "e"])):
        (t / name).mkdir()
        for stem, ext in zip(stems, [(1, 1, 1), (1.6, 0.8, 1), (0.7, 1.5, 1.2), (1.2, 1.2, 0.6)]):
            trimesh.creation.box(extents=ext).export(t / name / f"{stem}.obj")
    shutil.copytree(space_dir, t / "finished.space")  # built from other meshes than t/meshes
    # damaged spaces, one fault each
    def damaged(name, edit):
        d = t / f"{name}.space"
        shutil.copytree(space_dir, d)
        edit(d)
        return d

    def manifest_edit(fn):
        def e(d):
            m = json.loads((d / "manifest.json").read_text())
            fn(m)
            (d / "manifest.json").write_text(json.dumps(m))
        return e

    damaged("stages_list", manifest_edit(lambda m: m.__setitem__("stages", [1])))
    damaged("version_str", manifest_edit(lambda m: m.__setitem__("version", "2")))
    damaged("no_norm", manifest_edit(lambda m: m["landmarks"][1].pop("normalization")))
    damaged("bad_latent_shape", manifest_edit(lambda m: m["generator"].__setitem__("latent_shape", "x")))

    def shrink_cache(d):
        with np.load(d / "cache.npz") as c:
            arrays = {k: c[k] for k in c.files}
        arrays["clouds"] = arrays["clouds"][:-3]  # fewer node clouds than FEM nodes
        atomic.write_npz(d / "cache.npz", **arrays)
        m = json.loads((d / "manifest.json").read_text())  # even with a matching hash it is refused
        m["stages"]["cache"]["sha256"] = file_sha256(d / "cache.npz")
        (d / "manifest.json").write_text(json.dumps(m))

    damaged("short_cache", shrink_cache)

    def tamper(d):
        with np.load(d / "projection.npz") as c:
            arrays = {k: c[k] for k in c.files}
        arrays["latents"] = arrays["latents"] + 0.1
        atomic.write_npz(d / "projection.npz", **arrays)

    damaged("tampered", tamper)
    damaged("truncated", lambda d: (d / "meshes.npz").write_bytes((d / "meshes.npz").read_bytes()[:100]))
    damaged("deep_manifest", lambda d: (d / "manifest.json").write_text(
        '{"junk": ' + deep + ", " + (d / "manifest.json").read_text()[1:]))
    # generator checkpoints
    G, _ = _v1_inputs()
    save_generator(G, t / "g.pt")
    with torch.no_grad():
        next(iter(G.parameters())).fill_(float("nan"))
    save_generator(G, t / "nan.pt")
    payload = torch.load(t / "g.pt", weights_only=True)
    payload["metadata"] = "{not json"
    torch.save(payload, t / "badmeta.pt")
    (t / "garbage.pt").write_bytes(b"\x80\x03garbage")
    # targets that exist and are not regular files: an atomic write's rename would replace them
    os.mkfifo(t / "fifo.pt")
    os.mkfifo(t / "fifo.mp4")
    os.mkfifo(t / "fifo.json")
    os.mkfifo(t / "fifo.obj")
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(t / "sock.pt"))
    sock.close()  # the socket file stays
    # walk and config files holding values past the flags' bounds; 10**400 overflows a float
    big = "1" + "0" * 400
    walk = {"points": [[0.0, 0.0], [0.01, 0.0]]}
    (t / "walk_steps.json").write_text(json.dumps({**walk, "steps": 10**12}))
    (t / "walk_points.json").write_text(json.dumps({"points": [[0.0, 0.0]] * 20_001}))
    (t / "walk_big.json").write_text(json.dumps(walk)[:-1] + f', "steps": {big}}}')
    (t / "walk_bigpoint.json").write_text('{"points": [[0, 0], [' + big + ", 0]]}")
    (t / "cfg_bigint.json").write_text('{"fem": {"elements": ' + big + "}}")
    (t / "cfg_bigfloat.json").write_text('{"flow": {"smoothing": ' + big + "}}")
    (t / "train_bigint.json").write_text('{"steps": ' + big + "}")
    (t / "train_bigfloat.json").write_text('{"lr": ' + big + "}")
    (t / "cfg_tpu.json").write_text(json.dumps({"flow": {"device": "tpu"}}))
    (t / "train_tpu.json").write_text(json.dumps({"device": "tpu"}))
    # a landmark name that reads as a point; a folder holding the collection's output
    (t / "pointname").mkdir()
    for stem, ext in zip(["-0.3,0.1", "c", "d", "e"], [(1, 1, 1), (1.6, 0.8, 1), (0.7, 1.5, 1.2), (1.2, 1.2, 0.6)]):
        trimesh.creation.box(extents=ext).export(t / "pointname" / f"{stem}.obj")
    # a small GLB whose nodes form a chain: the scene graph reader takes minutes over it
    (t / "chain").mkdir()
    for i in range(3):
        shutil.copy(t / "meshes" / f"b{i}.obj", t / "chain" / f"b{i}.obj")
    (t / "chain" / "chain.glb").write_bytes(chain_glb(5000))
    # coordinates under the old 1e100 bound that overflow on the way (numpy warnings)
    (t / "bigcoords").mkdir()
    for i in range(3):
        shutil.copy(t / "meshes" / f"b{i}.obj", t / "bigcoords" / f"b{i}.obj")
    (t / "bigcoords" / "far.obj").write_text("v 0 0 0\nv 1e90 0 0\nv 0 1e90 0\nv 0 0 1e90\n"
                                             "f 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    return t


def _cases(t: Path, space: Path) -> list[list[str]]:
    o = str(t / "out")
    m = str(t / "meshes")
    return [
        # output locations checked before any work
        ["build", m, "--out", str(t / "afile" / "x.space")], ["build", m, "--out", "/proc/nope/x.space"],
        ["shapes", "chair", "-n", "2", "--out", "/proc/nope"], ["shapes", "chair", "-n", "2", "--out", str(t / "afile")],
        ["deform", str(space), "--from", "box_0", "--to", "box_1", "--out", str(t / "afile" / "d")],
        ["eval", str(space), "--out", "/proc/nope"], ["landmarks", m, "--out", str(t / "afile")],
        ["demo", "--out", str(t / "afile" / "demo")],
        ["train-generator", "chair", "--out", str(t / "afile" / "g.pt"), "--steps", "1"],
        # configuration files
        *[["build", m, "--out", o + k, "--config", str(t / f"cfg_{k}.json")] for k in ("str", "list", "int", "unknown", "nan")],
        ["build", m, "--out", o, "--config", str(t / "notjson.json")],
        ["train-generator", "chair", "--out", str(t / "g2.pt"), "--config", str(t / "cfg_unknown.json")],
        # numbers, names and devices
        ["deform", str(space), "--from", "box_0", "--to", "box_1", "--filmstrip", "-2", "--out", o],
        ["deform", str(space), "--from", "²", "--to", "box_1", "--out", o],
        ["deform", str(space), "--from", "box_0", "--to", "box_1", "--steps", "²", "--out", o],
        ["deform", str(space), "--from", "box_0", "--to", "9,9", "--out", o],
        ["deform", str(space), "--from", "box_0", "--to", "nan,0", "--out", o],
        ["build", m, "--out", o, "--smoothing", "nan"], ["build", m, "--out", o, "--elements", "5"],
        ["build", m, "--out", o, "--device", "tpu"], ["build", m, "--out", o, "--device", "mps"],
        ["build", m, "--out", o, "--iterations", "0"], ["shapes", "chair", "-n", "0", "--out", o],
        ["build", str(t / "dups"), "--out", o + "dups"], ["build", str(t / "nowhere"), "--out", o],
        # damaged artifacts
        *[["info", str(t / f"{k}.space")] for k in ("stages_list", "version_str", "no_norm", "bad_latent_shape",
                                                      "short_cache", "tampered", "truncated")],
        ["deform", str(t / "short_cache.space"), "--from", "box_0", "--to", "box_1", "--out", o],
        ["explore", str(t / "tampered.space"), "--port", "0"],
        ["eval", str(t / "no_norm.space"), "--out", o],
        *[["generator", "info", str(t / f)] for f in ("nan.pt", "badmeta.pt", "garbage.pt", "none.pt")],
        ["generator", "import-spgan", str(t / "garbage.pt"), "--out", str(t / "x.pt")],
        ["select", m, "--start", "nope.obj", "--out", o],
        # counts have upper bounds (unbounded, they crashed, allocated terabytes or never ended)
        ["build", m, "--out", o, "--threads", "100000000"], ["build", m, "--out", o, "--elements", "1000000000"],
        ["build", m, "--out", o, "--flow-centers", "1000000000"], ["build", m, "--out", o, "--switch-steps", "1000000000"],
        ["deform", str(space), "--from", "box_0", "--to", "box_1", "--steps", "100000000", "--out", o],
        ["deform", str(space), "--from", "box_0", "--to", "box_1", "--filmstrip", "1000000", "--out", o],
        ["shapes", "chair", "-n", "1000000000", "--out", o], ["demo", "-n", "100000000", "--out", o + "demo"],
        ["select", m, "--start", "b0.obj", "--n", "100000000", "--out", o],
        ["train-generator", "chair", "--out", str(t / "g3.pt"), "--steps", "100000000000"],
        # 2D points far outside the space
        ["deform", str(space), "--from", "box_0", "--to", "1e300,0", "--out", o],
        ["deform", str(space), "--path", "0,0", "1e308,1e308", "--out", o],
        # a port out of range
        ["explore", str(space), "--port", "70000"], ["demo", "--port", "-1", "--out", o + "demo"],
        # JSON nested deeply enough to exhaust the parser's recursion: configs and manifests
        ["build", m, "--out", o + "deep", "--config", str(t / "cfg_deep.json")], ["info", str(t / "deep_manifest.space")],
        ["train-generator", "chair", "--out", str(t / "g4.pt"), "--config", str(t / "cfg_deep.json")],
        # conflicting presets; a config file value the command line would refuse
        ["build", m, "--out", o, "--quick", "--paper"], ["build", m, "--out", o + "neg", "--config", str(t / "cfg_negative.json")],
        # --out empty, an input mesh folder, inside a space
        ["build", m, "--out", ""], ["build", m, "--out", m], ["build", m, "--out", str(space / "inner.space")],
        # a finished space rebuilt from other inputs
        ["build", m, "--out", str(t / "finished.space")],
        # landmark names that read as an index or break a label's line
        ["build", str(t / "digits"), "--out", o + "digits"], ["build", str(t / "crlf"), "--out", o + "crlf"],
        # targets that exist and are not regular files (a FIFO, a socket): never replaced
        ["train-generator", "chair", "--out", str(t / "fifo.pt"), "--steps", "1"],
        ["train-generator", "chair", "--out", str(t / "sock.pt"), "--steps", "1"],
        ["deform", str(space), "--from", "box_0", "--to", "box_1", "--out", o, "--video", str(t / "fifo.mp4")],
        # files read only if regular and small enough; their values held to the flags' bounds
        ["build", m, "--out", o, "--config", "/dev/zero"], ["build", m, "--out", o, "--config", str(t / "fifo.json")],
        ["train-generator", "chair", "--out", str(t / "g5.pt"), "--config", "/dev/zero"],
        *[["deform", str(space), "--path", str(t / f"walk_{k}.json"), "--out", o]
          for k in ("steps", "points", "big", "bigpoint")],
        ["deform", str(space), "--path", "/dev/zero", "--out", o],
        *[["build", m, "--out", o + k, "--config", str(t / f"cfg_{k}.json")] for k in ("bigint", "bigfloat")],
        *[["train-generator", "chair", "--out", str(t / f"g{k}.pt"), "--config", str(t / f"train_{k}.json")]
          for k in ("bigint", "bigfloat")],
        # devices: one check for flags and files
        ["deform", str(space), "--from", "box_0", "--to", "box_1", "--out", o, "--device", "tpu"],
        ["deform", str(space), "--from", "box_0", "--to", "box_1", "--out", o, "--device", "cuda:99"],
        ["build", m, "--out", o + "tpu", "--config", str(t / "cfg_tpu.json")],
        ["train-generator", "chair", "--out", str(t / "gtpu.pt"), "--config", str(t / "train_tpu.json"), "--steps", "1"],
        # a name that reads as a point; a selection written into its own collection
        ["build", str(t / "pointname"), "--out", o + "pointname"],
        ["select", m, "--start", "b0.obj", "--n", "2", "--out", m],
        ["select", m, "--start", "b0.obj", "--n", "2", "--out", str(t / "meshes" / "picked")],
        # meshes that are slow or overflow by construction, or are not files
        ["build", str(t / "chain"), "--out", o + "chain"], ["build", str(t / "bigcoords"), "--out", o + "big"],
        ["locate", str(space), str(t / "fifo.obj")],
    ]


def test_bad_input_over_every_subcommand_is_one_line(files, space_dir, capsys):
    if torch.cuda.is_available():
        pytest.skip("the --device cuda case assumes a machine without CUDA")
    cases = _cases(files, space_dir) + [["build", str(files / "meshes"), "--out", str(files / "o"), "--device", "cuda"]]
    subcommands = {c[0] for c in cases}
    assert subcommands >= {"build", "landmarks", "deform", "info", "explore", "eval", "shapes", "generator",
                        "train-generator", "select", "demo"}
    for args in cases:
        t0 = time.monotonic()
        with warnings.catch_warnings():  # numpy's overflow warnings never reach the user
            warnings.simplefilter("error", RuntimeWarning)
            rc = main(args)
        err = capsys.readouterr().err.strip()
        assert rc == 2, (args, rc, err)
        assert err.startswith("shapespace: error: ") and "\n" not in err and "Traceback" not in err, (args, err)
        assert time.monotonic() - t0 < 30, args  # refused, not worked through
    # refused before any work: nothing written into the space, the mesh folder or the finished space
    assert not (space_dir / "inner.space").exists() and not (files / "meshes" / "manifest.json").exists()
    assert not (files / "meshes" / "cache").exists() and not (files / "meshes" / "picked").exists()
    Space.load(files / "finished.space")
    for special in ("fifo.pt", "fifo.mp4", "fifo.json", "fifo.obj"):  # what was there is still there
        assert stat.S_ISFIFO(os.stat(files / special).st_mode), special
    assert stat.S_ISSOCK(os.stat(files / "sock.pt").st_mode)
    assert not any((files / f"g{k}.pt").exists() for k in ("5", "bigint", "bigfloat", "tpu"))


def test_damaged_artifacts_say_what_is_wrong(files):
    msgs = {"stages_list": "stages is not an object", "version_str": "version '2' is not an integer",
            "no_norm": "landmark 1 has no valid normalization", "bad_latent_shape": "latent_shape",
            "short_cache": "clouds has shape", "tampered": "projection.npz: does not match the manifest",
            "truncated": "meshes.npz"}
    for k, msg in msgs.items():
        with pytest.raises(InputError, match=msg):
            Space.load(files / f"{k}.space")
    for f, msg in (("nan.pt", "non-finite weights"), ("badmeta.pt", "metadata is not JSON")):
        with pytest.raises(InputError, match=msg):
            load_generator(files / f)


def test_a_tampered_stage_reruns_on_build(files, tmp_path):
    d = tmp_path / "t.space"
    shutil.copytree(files / "tampered.space", d)
    G, meshes = _v1_inputs()
    man = json.loads((d / "manifest.json").read_text())
    before = {k: v["finished"] + str(v["seconds"]) for k, v in man["stages"].items()}
    build_space(meshes, G, d, SpaceConfig.from_dict(man["config"]), generator_id="tiny", progress=False)
    after = json.loads((d / "manifest.json").read_text())["stages"]
    rerun = {k for k in before if after[k]["finished"] + str(after[k]["seconds"]) != before[k]}
    assert "projection" in rerun and "meshes" not in rerun
    Space.load(d)  # sound again


def test_unexpected_errors_are_one_line_unless_debug(monkeypatch, capsys, tmp_path):
    def boom(*a, **k):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(commands, "export_family", boom)
    assert main(["shapes", "chair", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unexpected ZeroDivisionError: a bug" in err and "--debug" in err
    with pytest.raises(ZeroDivisionError):
        main(["--debug", "shapes", "chair", "--out", str(tmp_path)])


def test_meshes_read_leniently_and_refuse_clearly(tmp_path):
    body = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    (tmp_path / "latin1.obj").write_bytes(b"# caf\xe9 \xa9 2019\n" + body)
    assert load_mesh(tmp_path / "latin1.obj").n_faces == 4  # a valid file with an 8-bit comment
    (tmp_path / "huge.obj").write_bytes(body.replace(b"v 1 0 0", b"v 1e308 0 0"))
    with _no_warnings():  # no RuntimeWarnings on the way to the refusal
        with pytest.raises(InputError, match="coordinates too large"):
            load_mesh(tmp_path / "huge.obj")
    (tmp_path / "oob.obj").write_bytes(body + b"f 1 2 99\n")
    assert load_mesh(tmp_path / "oob.obj").n_faces == 4  # the face past the end is dropped


class _no_warnings:
    def __enter__(self):
        self._c = warnings.catch_warnings()
        self._c.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc):
        return self._c.__exit__(*exc)


def test_disk_full_keeps_the_previous_files_and_says_so(space_dir, files, tmp_path, monkeypatch, capsys):
    d = tmp_path / "full.space"
    shutil.copytree(space_dir, d)
    before = {p.name: p.read_bytes() for p in d.glob("*.npz")}
    real, calls = atomic.os.fsync, []

    def enospc(fd):  # the disk fills up while the second file is being written
        calls.append(fd)
        if len(calls) >= 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd)

    G, meshes = _v1_inputs()
    man = json.loads((d / "manifest.json").read_text())
    cfg = SpaceConfig.from_dict(man["config"]).with_options(fem={"elements": 50})  # fem, phi, cache rerun
    monkeypatch.setattr(atomic.os, "fsync", enospc)
    with pytest.raises(OSError, match="No space left") as e:
        build_space(meshes, G, d, cfg, generator_id="tiny", progress=False)
    assert e.value.filename == str(d / "fem.npz")  # the error names the file
    after = {p.name: p.read_bytes() for p in d.glob("*.npz")}
    assert after == before and not list(d.glob(".*.tmp"))  # complete files intact, no temporary left
    with pytest.raises(InputError, match="out of date"):  # the new settings are recorded, not half-applied
        Space.load(d)
    calls.clear()
    # through the CLI: one line naming the file
    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps(man["config"]))
    rc = main(["build", str(files / "meshes"), "--generator", str(files / "g.pt"), "--config", str(cfg_file),
               "--out", str(tmp_path / "new.space")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "No space left on device" in err and ".npz" in err
    monkeypatch.setattr(atomic.os, "fsync", real)
    build_space(meshes, G, d, SpaceConfig.from_dict(man["config"]), generator_id="tiny", progress=False)
    Space.load(d)  # back to the old settings: nothing to redo, the space is whole


def test_two_builds_into_one_space_the_second_stops(space_dir, tmp_path):
    d = tmp_path / "locked.space"
    shutil.copytree(space_dir, d)
    G, meshes = _v1_inputs()
    man = json.loads((d / "manifest.json").read_text())
    with SpaceDir(d, STAGES).lock():  # as a first build would hold it
        with pytest.raises(InputError, match="another process is writing"):
            build_space(meshes, G, d, SpaceConfig.from_dict(man["config"]), generator_id="tiny", progress=False)
    build_space(meshes, G, d, SpaceConfig.from_dict(man["config"]), generator_id="tiny", progress=False)


def test_two_derives_of_one_sibling_the_second_stops(space_dir, tmp_path):
    """Deriving a sibling (the evaluation's controls) writes under the sibling's lock as a
    build does: a second derive into it while the first runs stops at once with one line, and
    the first finishes a whole space."""
    space = Space.load(space_dir)
    G, _ = _v1_inputs()
    out = tmp_path / "s.other.space"
    cfg = replace(space.config, remap=not space.config.remap)
    keep = ("meshes", "projection", "distances", "embedding", "geodesics", "fem")
    started, release, first = threading.Event(), threading.Event(), {}

    def held_switch(run):  # the first derive waits here, inside its lock, until released
        started.set()
        release.wait(120)
        return STAGES["switch"].run(run)

    def derive_first():
        try:
            first["space"] = space.derive(G, out, cfg, keep, runs={"switch": held_switch}, progress=False)
        except BaseException as e:  # noqa: BLE001 - said by the assertion below
            first["error"] = e

    t = threading.Thread(target=derive_first)
    t.start()
    try:
        assert started.wait(120), first
        with pytest.raises(InputError, match="another process is writing"):
            space.derive(G, out, cfg, keep, progress=False)
    finally:
        release.set()
        t.join(300)
    assert "error" not in first, first
    sib = Space.load(out)
    assert sib.config.remap == cfg.remap and sib.names == space.names
    np.testing.assert_array_equal(sib.positions, space.positions)  # the kept embedding, copied


KILL_SCRIPT = r"""
import json, sys
sys.path.insert(0, sys.argv[2])
from test_store import _v1_inputs
from shapespace.space import SpaceConfig, build_space
G, meshes = _v1_inputs()
cfg = SpaceConfig.from_dict(json.loads(open(sys.argv[3]).read()))
build_space(meshes, G, sys.argv[1], cfg, generator_id="tiny", progress=False)
"""


@pytest.mark.slow
def test_kill_9_at_several_moments_then_resume_gives_the_same_space(tmp_path):
    """A build killed (SIGKILL) at several moments and resumed ends array by array identical to
    an uninterrupted build."""
    cfg = json.loads((DATA / "space_v1.space" / "manifest.json").read_text())["config"]
    cfg = SpaceConfig.from_dict(cfg).with_options(projection_chunk=1, geodesic_chunk=2).to_dict()
    (tmp_path / "cfg.json").write_text(json.dumps(cfg))
    tests = str(Path(__file__).parent)

    def run(out, timeout=None):
        return run_or_kill([sys.executable, "-c", KILL_SCRIPT, str(out), tests, str(tmp_path / "cfg.json")], timeout)

    ref = tmp_path / "ref.space"
    assert run(ref, timeout=300)
    killed = tmp_path / "killed.space"
    kills = 0
    for delay in (2.0, 4.0, 6.0, 8.0):
        if run(killed, timeout=delay):
            break
        kills += 1
    assert kills >= 1, "the build finished before the first kill: nothing was tested"
    assert run(killed, timeout=300)
    assert not list(killed.glob(".*.tmp")) and not list(killed.glob("*.partial.*"))
    for f in sorted(ref.glob("*.npz")):
        with np.load(f) as a, np.load(killed / f.name) as b:
            assert set(a.files) == set(b.files), f.name
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f.name}:{k}")


@pytest.mark.slow
def test_kill_9_of_select_then_resume_gives_the_same_selection(tmp_path):
    export_family("chair", 5, 11, tmp_path / "col")
    args = ["select", str(tmp_path / "col"), "--start", "chair_0000.obj", "--n", "3", "--k", "4",
            "--refine-steps", "6", "--chunk", "1"]

    def run(out, timeout=None):
        return run_or_kill([sys.executable, "-m", "shapespace", *args, "--out", str(out)], timeout)

    assert run(tmp_path / "ref", timeout=300)
    kills = sum(not run(tmp_path / "k", timeout=d) for d in (3.0, 6.0))
    assert kills >= 1
    assert run(tmp_path / "k", timeout=300)
    a = json.loads((tmp_path / "ref" / "selection.json").read_text())["selected"]
    b = json.loads((tmp_path / "k" / "selection.json").read_text())["selected"]
    assert [e["name"] for e in a] == [e["name"] for e in b]
    with np.load(tmp_path / "ref" / "cache" / "projection.npz") as x, \
            np.load(tmp_path / "k" / "cache" / "projection.npz") as y:
        for k in x.files:
            np.testing.assert_array_equal(x[k], y[k])
    assert not list((tmp_path / "k").rglob(".*.tmp"))


def test_deforming_again_into_a_folder_leaves_one_runs_outputs(space_dir, tmp_path, capsys):
    """A second deformation into the same --out replaces the first one's frames (none left
    over), and a walk there removes the deformation's own files."""
    out, s = tmp_path / "d", str(space_dir)
    base = ["deform", s, "--from", "box_0", "--to", "box_1", "--every", "1", "--out", str(out), "--format", "obj"]
    assert main([*base, "--steps", "20"]) == 0
    assert len(list((out / "frames").glob("frame_*"))) == 21
    assert main([*base, "--steps", "4"]) == 0
    assert sorted(p.name for p in (out / "frames").glob("frame_*")) == [f"frame_{i:04d}.obj" for i in range(5)]
    assert "5 OBJ frames" in capsys.readouterr().out
    assert main(["deform", s, "--path", "box_0", "box_2", "--steps", "3", "--every", "1", "--out", str(out),
                 "--format", "obj"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"walk.npz", "walk.glb", "walk.json"} <= names and not names & {"deformation.npz", "deformation.glb"}
    assert len(list((out / "frames").glob("frame_*"))) == 4


def test_exports_always_end_with_the_last_frame(space_dir, tmp_path):
    assert frame_indices(26, 10) == [0, 10, 20, 25] and frame_indices(21, 10) == [0, 10, 20]
    ex = export_deformation(Space.load(space_dir), "box_0", "box_1", tmp_path / "d", steps=25, every=10, n_film=2)
    assert [p.name for p in ex.frames] == ["frame_0000.obj", "frame_0010.obj", "frame_0020.obj", "frame_0025.obj"]


def test_a_build_removes_the_temporary_files_a_kill_left(space_dir, tmp_path):
    d = tmp_path / "tmp.space"
    shutil.copytree(space_dir, d)
    (d / ".meshes.npz.abc123.tmp").write_bytes(b"\0" * 1000)  # as a kill mid-write leaves it
    G, meshes = _v1_inputs()
    man = json.loads((d / "manifest.json").read_text())
    build_space(meshes, G, d, SpaceConfig.from_dict(man["config"]), generator_id="tiny", progress=False)
    assert not list(d.glob(".*.tmp"))


def test_the_same_mesh_twice_is_refused(tmp_path):
    G, meshes = _v1_inputs()
    twin = meshes[0].__class__(meshes[0].vertices.copy(), meshes[0].faces.copy(), "twin", "twin.obj",
                               meshes[0].normalization)
    with pytest.raises(InputError, match="twin.obj: is the same mesh as"):
        build_space([*meshes, twin], G, tmp_path / "d.space", progress=False)


EVAL_SCRIPT = r"""
import sys
sys.path.insert(0, sys.argv[3])
from test_store import _v1_inputs
from shapespace.cli import main
raise SystemExit(main(["eval", sys.argv[1], "--generator", sys.argv[2], "--quick", "--out", sys.argv[4]]))
"""


def _without_timings(x):
    if isinstance(x, dict):
        # resumed_at: where the cached ShapeFlow training was picked up (0 on the first run)
        return {k: _without_timings(v) for k, v in x.items() if k not in ("seconds", "time", "resumed_at")}
    if isinstance(x, list):
        return [_without_timings(v) for v in x]
    return x


@pytest.mark.slow
def test_kill_9_of_eval_then_rerun_gives_the_same_report(space_dir, files, tmp_path):
    tests = str(Path(__file__).parent)

    def run(out, timeout=None):
        return run_or_kill([sys.executable, "-c", EVAL_SCRIPT, str(space_dir), str(files / "g.pt"), tests, str(out)],
                           timeout)

    assert run(tmp_path / "ref", timeout=600)
    assert not run(tmp_path / "k", timeout=6.0)  # killed part way
    assert run(tmp_path / "k", timeout=600)
    a = json.loads((tmp_path / "ref" / "metrics.json").read_text())
    b = json.loads((tmp_path / "k" / "metrics.json").read_text())
    assert _without_timings(a) == _without_timings(b)
    assert (tmp_path / "k" / "index.md").stat().st_size > 500 and not list((tmp_path / "k").rglob(".*.tmp"))


def test_points_far_outside_the_space_are_refused_not_indexed(space_dir):
    """Point location (what `deform --to x,y`, `--path`, walk files and the explorer use) refuses
    a point beyond the space's reach, clamped or not, instead of failing on an index or
    overflowing into a wrong element."""
    fem = Space.load(space_dir).fem
    for p in ([1e300, 0.0], [np.inf, 0.0], [np.nan, 0.5], [-1e6, 1e6]):
        for clamp in (False, True):
            with pytest.raises(InputError, match="far outside the exploration space"):
                fem.locate(np.array([p]), clamp=clamp)
    el, _ = fem.locate(fem.nodes[:3])  # inside: located as before
    assert len(el) == 3


def test_ctrl_c_during_start_up_is_one_line(tmp_path):
    """SIGINT while the package still imports (seconds, for torch) or once the command runs: one
    line, exit 130, no KeyboardInterrupt traceback."""
    p = subprocess.Popen([sys.executable, "-m", "shapespace", "shapes", "chair", "-n", "5000", "--out",
                          str(tmp_path / "s")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(0.5)  # the interpreter is up, the imports are not done
    p.send_signal(signal.SIGINT)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 130 and err.strip() == "shapespace: interrupted", (p.returncode, err)

