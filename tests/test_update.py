"""Landmarks added to and removed from a built space without a rebuild (``space.update``)."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from shapespace.cli import main
from shapespace.errors import InputError
from shapespace.evaluation.experiments import energy_totals, nodal_maps
from shapespace.meshes import load_mesh, mesh_bytes
from shapespace.shapes import generate_family
from shapespace.space import Space, space_dir
from shapespace.space import stages as build_mod
from shapespace.space.storage.directory import SpaceDir
from shapespace.space.update import add_landmarks, remove_landmarks
from spaces import CHAIRS


def new_chair_file(tmp_path) -> tuple[Path, list[str]]:
    """A chair the shared space does not hold, as a file, and the CLI options to read it: a
    sixth small real chair, or a procedural one where the real ones are not here."""
    if CHAIRS.is_dir():
        return CHAIRS / "ChairNoArms3.obj", ["--forward", "+x"]
    s = generate_family("chair", 1, 77)[0]
    f = tmp_path / "chair_new.obj"
    f.write_bytes(mesh_bytes(s.vertices, s.faces, "obj"))
    return f, []


def new_chair(tmp_path):
    f, opts = new_chair_file(tmp_path)
    return load_mesh(f, forward=opts[1] if opts else "-z")


def copy_space(src, dst):
    shutil.copytree(src, dst)
    return dst


def facet_keys(sp: Space) -> dict[frozenset, int]:
    return {frozenset(sp.names[v] for v in t): f for f, t in enumerate(sp.triangles)}


def facet_arrays(sp: Space, f: int) -> dict[bytes, tuple]:
    """Per node of facet f (by its exact coordinates): its Phi latent and cached cloud."""
    nodes = np.unique(sp.fem.elements[sp.fem.facet == f])
    return {sp.fem.nodes[v].tobytes(): (sp.phi[v].numpy(), sp.clouds[v].numpy()) for v in nodes}


def test_add_keeps_untouched_facets_bit_for_bit_and_solves_only_the_touched(chairs, tmp_path, monkeypatch, capsys):
    space, meshes, G, path = chairs
    out = copy_space(path, tmp_path / "grown.space")
    solved = []
    real_fit = build_mod.fit_phi

    def counting_fit(G_, fem, positions, triangles, *a, **k):
        solved.append(len(triangles))
        return real_fit(G_, fem, positions, triangles, *a, **k)

    monkeypatch.setattr(build_mod, "fit_phi", counting_fit)
    f, opts = new_chair_file(tmp_path)
    assert main(["add", str(out), str(f), *opts]) == 0
    assert f"added {f.stem}" in capsys.readouterr().out
    grown = Space.load(out)
    assert grown.names == space.names + [f.stem]
    assert np.array_equal(grown.positions[: len(space.names)], space.positions)  # old landmarks stay put
    old_keys, new_keys = facet_keys(space), facet_keys(grown)
    kept = [k for k in new_keys if k in old_keys]
    touched = [k for k in new_keys if k not in old_keys]
    assert kept and touched
    rec = grown.manifest.history[-1]
    assert rec.facets_solved == len(touched) and rec.facets_kept == len(kept)
    assert solved == [len(touched)]  # Phi solved once, on the touched facets only
    # every stage went through the build's runner (its records: hashes of the build's table,
    # CPU time), marked as reusing the space before
    recs = grown.manifest.stages
    assert set(recs) == set(build_mod.STAGE_NAMES) and all(r.update and r.cpu_seconds is not None for r in recs.values())
    assert grown.manifest.summary.phi.update.facets_solved == len(touched)
    kept_edges = {tuple(sorted(grown.names[v] for v in e)) for e in grown.edges} & \
        {tuple(sorted(space.names[v] for v in e)) for e in space.edges}
    assert rec.edges_kept == len(kept_edges) and rec.edges_new == len(grown.edges) - len(kept_edges)
    old_proj, new_proj = space.arrays("projection"), grown.arrays("projection")
    for k in ("latents", "chamfer", "fit"):  # the kept landmarks' projection rows, bit for bit
        assert np.array_equal(new_proj[k][: len(space.names)], old_proj[k])
    for k in kept:  # every node of a kept facet: the same place, latent and cloud, bit for bit
        a, b = facet_arrays(space, old_keys[k]), facet_arrays(grown, new_keys[k])
        assert a.keys() == b.keys()
        for p in a:
            assert np.array_equal(a[p][0], b[p][0]) and np.array_equal(a[p][1], b[p][1])
        da = np.sort(space.energy_density()["phi"][space.fem.facet == old_keys[k]])
        db = np.sort(grown.energy_density()["phi"][grown.fem.facet == new_keys[k]])
        assert np.array_equal(da, db)
    # it explores: a walk into the new landmark switches to its mesh; and it evaluates
    new = len(grown.names) - 1
    segs = grown.walk(np.stack([grown.positions[0], grown.positions[new]]), steps=24)
    assert segs[-1].landmark == new and torch.isfinite(segs[-1].frames).all()
    e = energy_totals(grown, nodal_maps(grown, G))
    assert 0 < e["phi"] <= e["barycentric"] * 1.05
    # info lists the update; the new landmark's file is located in its own cell
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["landmarks"] == len(space.names) + 1 and info["history"][0]["op"] == "add"
    assert main(["locate", str(out), str(f), *opts, "--json"]) == 0
    loc = json.loads(capsys.readouterr().out)
    assert loc["name"] == f.stem and loc["inside"] and loc["projection_fit"] > 0
    for argv, what in ((["add", str(out), str(f), *opts], "already a landmark"),
                       (["add", str(out), str(f), "--max-fit", "2"], "--max-fit"),
                       (["remove", str(out), "no_such_chair"], "no such landmark")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert what in err and len(err.splitlines()) == 1
    # removing it again gives back the original layout
    assert main(["remove", str(out), f.stem]) == 0
    assert f"removed {f.stem}" in capsys.readouterr().out
    back = Space.load(out)
    assert back.names == space.names
    assert np.array_equal(back.positions, space.positions) and np.array_equal(back.triangles, space.triangles)
    assert [h.op for h in back.manifest.history] == ["add", "remove"]


def test_a_killed_add_leaves_the_space_as_it_was_and_resumes(chairs, tmp_path, monkeypatch):
    space, meshes, G, path = chairs
    out = copy_space(path, tmp_path / "killed.space")

    def killed(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(build_mod, "fit_phi", killed)
    with pytest.raises(KeyboardInterrupt):
        add_landmarks(out, [new_chair(tmp_path)], G, progress=False)
    assert Space.load(out).names == space.names  # untouched until the commit
    store = space_dir(out)
    staging = store.staging()  # the stages finished before the kill, kept for the rerun
    assert staging.file("projection").exists() and staging.file("embedding").exists()
    monkeypatch.undo()
    geodesic_calls = []
    real = build_mod.optimize_geodesics
    monkeypatch.setattr(build_mod, "optimize_geodesics", lambda *a, **k: geodesic_calls.append(1) or real(*a, **k))
    monkeypatch.setattr(build_mod, "project", lambda *a, **k: pytest.fail("projected again after the kill"))
    # and this time killed right after the commit's marker, before a file moved
    monkeypatch.setattr(SpaceDir, "finish_update", lambda self: None)
    add_landmarks(out, [new_chair(tmp_path)], G, progress=False)
    assert geodesic_calls == []  # the new edges' geodesics came from the checkpoint
    assert store.update_pending()
    monkeypatch.undo()
    sp = Space.load(out)  # the next reader rolls the commit forward
    assert len(sp.names) == len(space.names) + 1 and not store.update_dir.exists()


def test_refusals_name_the_mesh(chairs, tmp_path):
    space, meshes, G, path = chairs
    out = copy_space(path, tmp_path / "refuse.space")
    with pytest.raises(InputError, match="same mesh as"):
        add_landmarks(out, [dataclasses.replace(meshes[1], name="another_name")], G, progress=False)
    with pytest.raises(InputError, match="already a landmark"):
        c = new_chair(tmp_path)
        c.name = space.names[0]
        add_landmarks(out, [c], G, progress=False)
    with pytest.raises(InputError, match="projects badly"):
        add_landmarks(out, [new_chair(tmp_path)], G, progress=False, max_fit=1e-6)
    with pytest.raises(InputError, match="at least 4"):
        remove_landmarks(out, space.names[:2], G, progress=False)
    assert Space.load(out).names == space.names
