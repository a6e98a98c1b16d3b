import json
import subprocess
import sys

import trimesh

from shapespace import __version__


def run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "shapespace", *args], capture_output=True, text=True, **kw)


def test_help_and_version():
    r = run("--help")
    assert r.returncode == 0
    for cmd in ("shapes", "generator", "train-generator", "demo"):
        assert cmd in r.stdout
    r = run("--version")
    assert r.returncode == 0 and __version__ in r.stdout


def test_shapes_command_writes_objs_and_meta(tmp_path):
    out = tmp_path / "chairs"
    r = run("shapes", "chair", "-n", "3", "--seed", "5", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "wrote 3 chair meshes" in r.stdout
    meta = json.loads((out / "meta.json").read_text())
    assert meta["category"] == "chair" and len(meta["shapes"]) == 3
    for s in meta["shapes"]:
        m = trimesh.load(out / s["file"], process=False)
        assert len(m.faces) == s["n_faces"]


def test_user_errors_are_one_line_without_traceback(tmp_path):
    r = run("shapes", "sofa", "--out", str(tmp_path))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert "unknown category 'sofa'" in r.stderr
    r = run("generator", "info", str(tmp_path / "nope.pt"))
    assert r.returncode == 2 and "nope.pt" in r.stderr and "Traceback" not in r.stderr


def test_train_generator_refuses_to_clobber_a_training_state(tmp_path):
    out = tmp_path / "g.pt"
    (tmp_path / "g.pt.train.pt").write_bytes(b"x")
    r = run("train-generator", "chair", "--out", str(out), "--steps", "1")
    assert r.returncode == 2
    assert "pass --resume" in r.stderr and "Traceback" not in r.stderr
