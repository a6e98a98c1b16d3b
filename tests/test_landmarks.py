"""The landmark graph: projection, embedding and geodesics, as the first stages of a build
(``build_space(..., until="geodesics")``, ``shapespace landmarks``), resumable after a kill."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import shapespace.space.stages as stages
from shapespace.cli import main
from shapespace.errors import InputError
from shapespace.generators import load_generator
from shapespace.landmarks.embedding import signed_areas
from shapespace.shapes import export_family
from shapespace.space import Space, space_dir
from shapespace.testing import tiny_space_config
from spaces import graph_config, landmarks, read_graph, six_chairs


@pytest.fixture(scope="module")
def meshes():
    """What the shared graph (``chair_graph``) is built from: the tests build it again."""
    return six_chairs()


@pytest.fixture(scope="module")
def G():
    torch.manual_seed(0)
    return load_generator("chair")


def test_stage_builds_a_sound_graph(chair_graph, meshes):
    out, graph = chair_graph
    assert graph.latents.shape == (6, 128)
    assert (graph.fit < 0.03).all()  # unseen chairs of the training family fit closely
    x, tri = graph.positions, graph.triangles
    assert x.shape == (6, 2) and (signed_areas(x, tri) > 0).all()
    # a triangulation of n points with b on its boundary has 3n - 3 - b edges (b counts the
    # points snapped onto a hull edge too: qhull's hull leaves collinear points out)
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    _, count = np.unique(e, axis=0, return_counts=True)
    assert len(graph.edges) == 3 * 6 - 3 - int((count == 1).sum())
    assert (graph.energy <= graph.linear_energy + 1e-9).all()
    assert graph.geodesic_nodes.shape[:2] == (len(graph.edges), 8)
    # geodesic endpoints are the landmarks' latents
    torch.testing.assert_close(graph.geodesic_nodes[:, 0], graph.latents[graph.edges[:, 0]])
    torch.testing.assert_close(graph.geodesic_nodes[:, -1], graph.latents[graph.edges[:, 1]])
    # distances are symmetric, zero on the diagonal, and larger between less similar shapes
    d = graph.distances
    np.testing.assert_allclose(d, d.T)
    assert (np.diag(d) == 0).all() and (d[~np.eye(6, dtype=bool)] > 0).all()
    man = json.loads((out / "manifest.json").read_text())
    assert set(man["stages"]) == {"meshes", "projection", "distances", "embedding", "geodesics"}
    assert set(space_dir(out).read_manifest().summary.projection.fit) == {m.name for m in meshes}
    with pytest.raises(InputError, match="unfinished space"):  # a partial space is not explorable yet
        Space.load(out)


def test_killed_run_resumes_to_the_same_result(meshes, G, chair_graph, tmp_path, monkeypatch):
    cfg = graph_config()
    ref = chair_graph[1]

    real = stages.optimize_geodesics
    calls = {"n": 0}

    def dies_on_second_chunk(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # as a kill would, mid-stage
        return real(*a, **k)

    monkeypatch.setattr(stages, "optimize_geodesics", dies_on_second_chunk)
    with pytest.raises(KeyboardInterrupt):
        landmarks(meshes, G, tmp_path / "run", cfg)
    assert list((tmp_path / "run").glob("geodesics.partial.*.npz"))
    assert not (tmp_path / "run" / "geodesics.npz").exists()
    monkeypatch.setattr(stages, "optimize_geodesics", real)
    again = landmarks(meshes, G, tmp_path / "run", cfg)
    np.testing.assert_array_equal(again.positions, ref.positions)
    np.testing.assert_allclose(again.energy, ref.energy, rtol=1e-6)
    torch.testing.assert_close(again.geodesic_nodes, ref.geodesic_nodes)
    assert not list((tmp_path / "run").glob("geodesics.partial.*.npz"))


def finished(out):
    # the hash too: a rerun within the timestamp's resolution (a fast stage) still shows
    return {k: v["hash"] + v["finished"] + str(v["seconds"])
            for k, v in json.loads((out / "manifest.json").read_text())["stages"].items()}


def test_other_settings_in_an_existing_stage_rerun_only_what_they_change(meshes, G, tmp_path):
    # one stage machinery: a changed setting reruns its stage and those after it (the old
    # landmark stage refused instead); other meshes rerun everything
    cfg = graph_config().with_options(geodesics={"init_nodes": 4, "max_nodes": 4, "iterations": 2})
    landmarks(meshes[:4], G, tmp_path / "lm", cfg)
    before = finished(tmp_path / "lm")
    landmarks(meshes[:4], G, tmp_path / "lm", cfg.with_options(geodesics={"iterations": 3}))
    after = finished(tmp_path / "lm")
    assert {k for k in after if after[k] != before[k]} == {"geodesics"}
    landmarks(meshes[:5], G, tmp_path / "lm", cfg)
    again = finished(tmp_path / "lm")
    assert all(again[k] != after[k] for k in after) and len(read_graph(tmp_path / "lm").names) == 5
    with pytest.raises(InputError, match="at least 4"):
        landmarks(meshes[:3], G, tmp_path / "other", cfg)


def test_a_partial_space_is_finished_by_build_without_redoing_a_stage(meshes, G, tmp_path, capsys):
    export_family("chair", 5, 50, tmp_path / "meshes")
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps(tiny_space_config().to_dict()))
    out = tmp_path / "p.space"
    # the old command is the same build stopped after the geodesics
    assert main(["landmarks", str(tmp_path / "meshes"), "--config", str(cfg), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "stages done: meshes, projection, distances, embedding, geodesics" in text and "geodesic/linear" in text
    first = finished(out)
    assert set(first) == {"meshes", "projection", "distances", "embedding", "geodesics"}
    assert main(["info", str(out)]) == 0 and "to do: switch" in capsys.readouterr().out
    assert main(["build", str(tmp_path / "meshes"), "--config", str(cfg), "--out", str(out), "--until",
                 "fem"]) == 0
    second = finished(out)
    assert {k: second[k] for k in first} == first and "fem" in second and "phi" not in second
    capsys.readouterr()
    assert main(["build", str(tmp_path / "meshes"), "--config", str(cfg), "--out", str(out)]) == 0
    third = finished(out)
    assert {k: third[k] for k in second} == second and set(third) == set(stages.STAGE_NAMES)
    assert Space.load(out).fem.n_nodes > 5
    # what a build from files prints and stores (the CLI build of test_space's shared five chairs)
    text = capsys.readouterr().out
    assert "5 landmarks" in text and "Dirichlet energy: Phi" in text and "barycentric baseline" in text
    assert Space.load(out).manifest.config == json.loads(cfg.read_text())
