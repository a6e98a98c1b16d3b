"""Shared test settings, and the ``cuda`` marker's hook."""

import os

import pytest
import torch

from shapespace.runtime import keep_freed_memory

keep_freed_memory()  # as the CLI does: the in-process builds reuse torch's buffers

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one pytest worker per core: each computes on one torch thread, and so do
    # the processes its tests start (CLI runs, kill tests), so workers never oversubscribe the
    # cores and a test comparing its own process with a child compares the same arithmetic
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"
    torch.set_num_threads(1)


#: set to 1 to run the ``cuda`` tests on the CPU instead of skipping them (they then compare
#: the CPU with itself: a check of the tests' own code on a machine without a GPU)
CUDA_TESTS_ON_CPU = "SHAPESPACE_CUDA_TESTS_ON_CPU"


#: the files that take longest, collected first: pytest-xdist (``--dist loadfile``) hands out
#: whole files in collection order, so the long ones start at once and the short ones fill the
#: gaps, and the workers finish together (alphabetically, test_space came last and ran alone);
#: test_space comes first because it builds the space test_evaluation, test_explorer and
#: test_update share (tests/spaces.py), so they find it built
LONGEST_FIRST = ("test_space.py", "test_landmarks.py", "test_update.py", "test_scale.py", "test_assets.py",
                 "test_phi.py", "test_evaluation.py", "test_reliability.py", "test_ray.py", "test_explorer.py",
                 "test_explorer_crowded.py", "test_cli.py", "test_train_ddp.py", "test_demo.py",
                 "test_device_check.py", "test_collection.py", "test_runtime.py", "test_deform.py",
                 "test_projection.py", "test_orientation.py")


def pytest_collection_modifyitems(config, items):
    """Collect the longest files first (the order inside a file is kept); skip the tests marked
    ``cuda`` where ``torch.cuda.is_available()`` is False."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable
    marked = [item for item in items if item.get_closest_marker("cuda") is not None]
    if not marked or os.environ.get(CUDA_TESTS_ON_CPU) == "1":
        return
    if torch.cuda.is_available():
        return
    build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}, no device seen"
    skip = pytest.mark.skip(reason=f"needs a CUDA GPU: torch.cuda.is_available() is False (torch "
                                   f"{torch.__version__}, {build}); scripts/device_check.sh runs these on a GPU")
    for item in marked:
        item.add_marker(skip)
