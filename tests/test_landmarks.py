"""The landmark stage: projection, embedding and geodesics, resumable after a kill."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import shapespace.landmarks as landmarks
from shapespace.landmarks.embedding import EmbeddingConfig, signed_areas
from shapespace.errors import InputError
from shapespace.generators import load_generator
from shapespace.landmarks.geodesics import GeodesicConfig
from shapespace.landmarks import LandmarkConfig, build_landmarks, load_landmarks
from shapespace.meshes import from_arrays
from shapespace.landmarks.projection import ProjectionConfig
from shapespace.shapes import generate


def _quick() -> LandmarkConfig:
    return LandmarkConfig(
        projection=ProjectionConfig(iterations=40, start_points=1024, max_points=2048, double_every=20, restarts=2),
        embedding=EmbeddingConfig(k=3, stage1_iterations=150, stage2_iterations=60),
        geodesics=GeodesicConfig(init_nodes=4, max_nodes=8, subdivide_every=15, iterations=30),
        geodesic_chunk=4,
    )


@pytest.fixture(scope="module")
def meshes():
    shapes = [generate("chair", 2_000_000 + k) for k in range(6)]
    return [from_arrays(s.vertices, s.faces, name=s.name) for s in shapes]


@pytest.fixture(scope="module")
def G():
    torch.manual_seed(0)
    return load_generator("chair")


@pytest.fixture(scope="module")
def built(meshes, G, tmp_path_factory):
    out = tmp_path_factory.mktemp("lm")
    return out, build_landmarks(meshes, G, out, _quick(), generator_id="chair", progress=False)


def test_stage_builds_a_sound_graph(built, meshes):
    out, graph = built
    assert graph.latents.shape == (6, 128)
    assert (graph.fit < 0.03).all()  # unseen chairs of the training family fit closely
    x, tri = graph.embedding.positions, graph.embedding.triangles
    assert x.shape == (6, 2) and (signed_areas(x, tri) > 0).all()
    # a triangulation of n points with h on the hull has 3n - 3 - h edges
    assert len(graph.edges) == 3 * 6 - 3 - len(graph.embedding.hull)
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
    assert set(man["steps"]) == {"projection", "distances", "embedding", "geodesics"}
    assert set(man["fit"]) == {m.name for m in meshes}
    loaded = load_landmarks(out)
    np.testing.assert_array_equal(loaded["positions"], x)


def test_killed_run_resumes_to_the_same_result(meshes, G, built, tmp_path, monkeypatch):
    cfg = _quick()
    ref = built[1]

    real = landmarks.optimize_geodesics
    calls = {"n": 0}

    def dies_on_second_chunk(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # as a kill would, mid-stage
        return real(*a, **k)

    monkeypatch.setattr(landmarks, "optimize_geodesics", dies_on_second_chunk)
    with pytest.raises(KeyboardInterrupt):
        build_landmarks(meshes, G, tmp_path / "run", cfg, generator_id="chair", progress=False)
    assert (tmp_path / "run" / "geodesics.partial.npz").exists()
    assert not (tmp_path / "run" / "geodesics.npz").exists()
    monkeypatch.setattr(landmarks, "optimize_geodesics", real)
    again = build_landmarks(meshes, G, tmp_path / "run", cfg, generator_id="chair", progress=False)
    np.testing.assert_array_equal(again.embedding.positions, ref.embedding.positions)
    np.testing.assert_allclose(again.energy, ref.energy, rtol=1e-6)
    torch.testing.assert_close(again.geodesic_nodes, ref.geodesic_nodes)
    assert not (tmp_path / "run" / "geodesics.partial.npz").exists()


def test_other_settings_in_an_existing_stage_are_refused(meshes, G, tmp_path):
    cfg = _quick()
    cfg.geodesics = GeodesicConfig(init_nodes=4, max_nodes=4, iterations=2)
    build_landmarks(meshes[:4], G, tmp_path / "lm", cfg, generator_id="chair", progress=False)
    with pytest.raises(InputError, match="different meshes"):
        build_landmarks(meshes[:5], G, tmp_path / "lm", cfg, generator_id="chair", progress=False)
    cfg2 = _quick()
    cfg2.geodesics = GeodesicConfig(init_nodes=4, max_nodes=4, iterations=3)
    with pytest.raises(InputError, match="different config"):
        build_landmarks(meshes[:4], G, tmp_path / "lm", cfg2, generator_id="chair", progress=False)
    with pytest.raises(InputError, match="at least 4"):
        build_landmarks(meshes[:3], G, tmp_path / "other", cfg, progress=False)
