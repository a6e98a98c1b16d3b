"""Chunked work on a local Ray cluster: the same results as in this process, a killed worker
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
from shapespace.space.build import build_space  # noqa: E402
from shapespace.store.executors import RayExecutor  # noqa: E402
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


def test_build_stages_on_ray_equal_the_local_build(cluster, tmp_path, one_thread):
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("table", 5, 4)]
    G = load_generator("table")
    cfg = tiny_space_config().with_options(projection_chunk=2, geodesic_chunk=3)
    build_space(meshes, G, tmp_path / "here.space", cfg, progress=False, until="geodesics")
    build_space(meshes, G, tmp_path / "ray.space", cfg, progress=False, until="geodesics", executor=cluster)
    for stage in ("projection", "geodesics"):
        with np.load(tmp_path / "here.space" / f"{stage}.npz") as a, np.load(tmp_path / "ray.space" / f"{stage}.npz") as b:
            assert set(a.files) == set(b.files)
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{stage}:{k}")
