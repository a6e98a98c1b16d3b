"""Chunked work on a local Ray cluster: the same results as in this process (the collection's
projection; every stage of a build whose work splits by mesh, edge or facet), a killed worker
costs a retry of its chunk, and only the driver writes."""

from __future__ import annotations

import os
import signal
import sys

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'shapespace[ray]')")

from shapespace.generators import load_generator  # noqa: E402
from shapespace.landmarks.collection import IngestConfig, find_meshes  # noqa: E402
from shapespace.landmarks.projection import ProjectionConfig  # noqa: E402
from shapespace.landmarks.selection import _project_chunk, project_collection  # noqa: E402
from shapespace.meshes import from_arrays  # noqa: E402
from shapespace.shapes import export_family, generate_family  # noqa: E402
from shapespace.space.build import STAGE_NAMES, build_space  # noqa: E402
from shapespace.store.executors import Executor, RayExecutor  # noqa: E402
from shapespace.store.files import resumable_chunks  # noqa: E402
from shapespace.testing import tiny_space_config  # noqa: E402

# the workers unpickle this module's functions by value (tests/ is not on their path)
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def cluster():
    ex = RayExecutor("local", num_cpus=2)  # workers get one torch thread each
    yield ex
    ex.close()


@pytest.fixture(scope="module")
def collection(tmp_path_factory):
    d = tmp_path_factory.mktemp("col")
    export_family("chair", 6, 9, d)
    return find_meshes(d)


@pytest.fixture
def one_thread():
    """This process with one torch thread, as each Ray task has: the same arithmetic."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_collection_on_ray_equals_the_local_run(cluster, collection, tmp_path, one_thread):
    G = load_generator("chair")
    cfg = ProjectionConfig.amortised(5)
    local = project_collection(collection, G, tmp_path / "local", cfg, chunk=2, progress=False)
    on_ray = project_collection(collection, G, tmp_path / "ray", cfg, chunk=2, progress=False, executor=cluster)
    for k in ("latents", "fit", "distances"):
        np.testing.assert_array_equal(on_ray[k], local[k])
    assert on_ray["sources"] == local["sources"]
    assert not (tmp_path / "ray" / "projection.partial.npz").exists()  # the driver finished and cleaned up


def test_a_mixed_collection_on_ray_reads_each_file_in_its_own_frame(cluster, collection, tmp_path, one_thread):
    """``PATH:AXIS`` inputs (issue 37): each chunk's (path, forward) pairs reach the workers."""
    import trimesh

    from shapespace.landmarks.collection import find_mesh_inputs
    from shapespace.meshes.mesh import axes_rotation

    turned = tmp_path / "turned"  # the first three chairs facing +x, as the real chairs do
    turned.mkdir()
    for f in collection[:3]:
        m = trimesh.load(f, process=False, force="mesh")
        v = np.asarray(m.vertices) @ axes_rotation("y", "+x")
        trimesh.Trimesh(v, m.faces, process=False).export(turned / f.name)
    items = [(str(f), fw) for f, fw in find_mesh_inputs([f"{turned}:+x", *map(str, collection[3:])])]
    assert [fw for _, fw in items] == ["+x"] * 3 + ["-z"] * 3
    G, cfg = load_generator("chair"), ProjectionConfig.amortised(3)
    local = project_collection(items, G, tmp_path / "local", cfg, chunk=2, progress=False)
    on_ray = project_collection(items, G, tmp_path / "ray", cfg, chunk=2, progress=False, executor=cluster)
    for k in ("latents", "fit", "distances"):
        np.testing.assert_array_equal(on_ray[k], local[k])
    assert on_ray["forward"] == ["+x"] * 3 + ["-z"] * 3
    # the turned chairs land where their originals do (read without the axis, they would not)
    plain = project_collection(collection, G, tmp_path / "plain", cfg, chunk=2, progress=False)
    np.testing.assert_allclose(on_ray["latents"], plain["latents"], atol=1e-4)


def test_a_killed_worker_loses_only_its_chunk(cluster, collection, tmp_path, one_thread):
    G = load_generator("chair")
    cfg = ProjectionConfig.amortised(3)
    marks = tmp_path / "marks"
    marks.mkdir()

    def dies_once(s: int, e: int) -> dict:
        # the first attempt at chunk 2 kills its own worker process (SIGKILL: nothing is cleaned up)
        first = marks / f"{s}"
        if s == 2 and not first.exists():
            first.touch()
            os.kill(os.getpid(), signal.SIGKILL)
        (marks / f"ran_{s}_{os.getpid()}").touch()
        return _project_chunk(G, collection[s:e], IngestConfig(), cfg, cfg.seed + s, tuple(G.latent_shape))

    def plain(s: int, e: int) -> dict:
        return _project_chunk(G, collection[s:e], IngestConfig(), cfg, cfg.seed + s, tuple(G.latent_shape))

    got = resumable_chunks(tmp_path / "ray.partial.npz", len(collection), 2, dies_once, "ray", False, executor=cluster)
    want = resumable_chunks(tmp_path / "here.partial.npz", len(collection), 2, plain, "here", False)
    assert (marks / "2").exists()  # the kill happened
    assert len(list(marks.glob("ran_2_*"))) == 1  # and its chunk ran again, once, in another worker
    for k in ("latents", "fit"):
        np.testing.assert_array_equal(got[k], want[k])


class Recording(Executor):
    """The cluster, recording which chunk functions it ran (a remote executor, as the cluster is)."""

    def __init__(self, inner: Executor):
        self.inner, self.ran = inner, []

    def map(self, compute, ranges):
        self.ran.append(compute.__qualname__)
        return self.inner.map(compute, ranges)

    def share(self, value):
        return self.inner.share(value)


def test_build_stages_on_ray_equal_the_local_build(cluster, tmp_path, one_thread, monkeypatch):
    # a 48 MB graph budget: 12 free nodes of the table generator per batch, so Phi's facets make
    # several batches (tasks) per evaluation, and the larger ones decode their rest ungraphed
    monkeypatch.setenv("SHAPESPACE_GRAPH_MB", "48")
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("table", 5, 4)]
    G = load_generator("table")
    cfg = tiny_space_config().with_options(projection_chunk=2, geodesic_chunk=3,  # and both of Phi's levels
                                           phi={"coarse_elements": 100, "coarse_iterations": 3})
    here, on_ray, ray_ex = tmp_path / "here.space", tmp_path / "ray.space", Recording(cluster)
    build_space(meshes, G, here, cfg, progress=False)
    build_space(meshes, G, on_ray, cfg, progress=False, executor=ray_ex)
    for stage in STAGE_NAMES:
        with np.load(here / f"{stage}.npz") as a, np.load(on_ray / f"{stage}.npz") as b:
            assert set(a.files) == set(b.files)
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{stage}:{k}")
    ran = set(ray_ex.ran)
    assert {"_projection.<locals>.chunk", "_geodesics.<locals>.chunk"} <= ran
    assert "NodalEnergy.__call__.<locals>.task" in ran  # Phi's facet batches
    assert "decode_on.<locals>.task" in ran  # Phi's boundary clouds, the cache's nodes
    assert "switch_points.<locals>.task" in ran  # the switch points, by edge
