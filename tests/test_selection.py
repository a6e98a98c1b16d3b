"""Landmark selection from a collection (supplement A.8)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from shapespace.landmarks.selection import select_landmarks, selection_starts
from shapespace.shapes import export_family
from shapespace.space import space_dir
from shapespace.space.storage.inputs import latent_hash


def _line_collection(M=60):
    """Shapes on a line: distance = |i - j|."""
    i = np.arange(M, dtype=float)
    return np.abs(i[:, None] - i[None])


def test_selection_starts_with_the_start_shapes_and_stays_near_them():
    d = _line_collection()
    chosen = select_landmarks(d, [0], 10, k=5, temperature=0.5, seed=0)
    assert chosen[0] == 0 and len(set(chosen)) == 10
    # k = 5 nearest not-yet-chosen: the walk can only grow a neighbourhood of the start
    assert max(chosen) < 10 * 5
    assert np.mean(chosen) < 15


def test_temperature_controls_how_far_picks_wander():
    d = _line_collection(200)
    far = lambda t: np.mean([select_landmarks(d, [100], 2, k=50, temperature=t, seed=s)[1] for s in range(200)])  # noqa: E731
    spread = lambda t: np.mean([abs(select_landmarks(d, [100], 2, k=50, temperature=t, seed=s)[1] - 100)
                                for s in range(200)])  # noqa: E731
    assert spread(0.05) < 2.0  # nearly greedy
    assert spread(10.0) > 8.0  # nearly uniform over the 50 nearest (mean |offset| about 13)
    assert 90 < far(10.0) < 110  # both sides alike


def test_selection_is_seeded_and_validates():
    d = _line_collection()
    assert select_landmarks(d, [3, 40], 12, seed=1) == select_landmarks(d, [3, 40], 12, seed=1)
    for bad in (dict(start=[]), dict(start=[0, 0]), dict(start=[99]), dict(n=61), dict(temperature=0)):
        kw = dict(start=[0], n=5, k=5, temperature=1.0)
        kw.update(bad)
        with pytest.raises(ValueError):
            select_landmarks(d, kw.pop("start"), kw.pop("n"), **kw)


def test_select_command_projects_once_and_copies_the_choice(tmp_path):
    col = tmp_path / "collection"
    export_family("table", 8, 5, col)
    out = tmp_path / "sel"
    cmd = [sys.executable, "-m", "shapespace", "select", str(col), "--start", "table_0000.obj,table_0003.obj",
           "--n", "5", "--k", "4", "--generator", "table", "--out", str(out), "--refine-steps", "12"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    sel = json.loads((out / "selection.json").read_text())
    files = [e["file"] for e in sel["selected"]]
    assert len(files) == 5 and files[0].endswith("table_0000.obj") and files[1].endswith("table_0003.obj")
    assert all((out / "meshes" / f).is_file() for f in files)
    assert (out / "cache" / "projection.npz").is_file()
    # a second run reuses the cached projection and makes the same choice
    r2 = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r2.returncode == 0 and json.loads((out / "selection.json").read_text())["selected"] == sel["selected"]
    bad = subprocess.run(cmd[:6] + ["nope.obj"] + cmd[7:], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "nope.obj: start shape not found" in bad.stderr
    assert "Traceback" not in bad.stderr

    # a build of the selection refines the collection's latents (a third of the iterations, one
    # restart) and records what each projection started from; the same files copied elsewhere
    # are projected from scratch
    start = np.load(out / "selection.npz")["latents"]
    assert start.shape[0] == 5 and np.isfinite(start).all()
    plain = tmp_path / "plain"
    shutil.copytree(out / "meshes", plain)
    for src, sp in ((out / "meshes", tmp_path / "seeded.space"), (plain, tmp_path / "plain.space")):
        b = subprocess.run([sys.executable, "-m", "shapespace", "build", str(src), "--generator", "table", "--quick",
                            "--until", "projection", "--out", str(sp)], capture_output=True, text=True, timeout=600)
        assert b.returncode == 0, b.stderr
    seeded = space_dir(tmp_path / "seeded.space").read_manifest()
    scratch = space_dir(tmp_path / "plain.space").read_manifest()
    assert [lm.start for lm in seeded.landmarks] == [latent_hash(z) for z in start]
    assert all(lm.start is None for lm in scratch.landmarks)
    fit_col = np.array([e["fit"] for e in sel["selected"]])
    fit_seeded = np.array(list(seeded.summary.projection.fit.values()))
    fit_scratch = np.array(list(scratch.summary.projection.fit.values()))
    assert fit_seeded.mean() < fit_col.mean()  # refined: closer than the collection's quick fit
    assert fit_seeded.mean() < 1.15 * fit_scratch.mean()  # and about as close as a projection from scratch
    assert seeded.stages["projection"].seconds < scratch.stages["projection"].seconds
    # another generator's latents are no start: projected from scratch
    assert selection_starts([str(out / "meshes" / f) for f in files], "another-hash") is None
