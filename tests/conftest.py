"""Shared test settings, the spaces the test files share (built by tests/spaces.py), and the
``cuda`` marker's hook."""

import os
import shutil
from pathlib import Path

import pytest
import torch

import spaces
from shapespace.meshes import Mesh
from shapespace.runtime import keep_freed_memory
from shapespace.space import Space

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
#: whole files in collection order (``pytest_configure``), so the long ones start at once and
#: the short ones fill the gaps, and the workers finish together. By the seconds each took under
#: `make test` (two workers) on 2026-12-22, a shared space's build counted in the first file
#: that asks for it: the five chairs' (about 17 s) in test_evaluation, and test_explorer,
#: test_cli, test_update, test_space, test_locate and test_notebook, later, find them built
LONGEST_FIRST = ("test_reliability.py", "test_evaluation.py", "test_scale.py", "test_landmarks.py", "test_ray.py",
                 "test_device_check.py", "test_explorer.py", "test_cli.py", "test_phi.py", "test_train_ddp.py",
                 "test_selection.py", "test_update.py", "test_explorer_security.py", "test_collection.py",
                 "test_demo.py", "test_explorer_crowded.py", "test_assets.py", "test_space.py", "test_layers.py",
                 "test_runtime.py", "test_packaging.py", "test_generators.py", "test_deform.py",
                 "test_portable_blender.py", "test_portable_web.py", "test_spgan_import.py", "test_embedding.py",
                 "test_projection.py")


def pytest_configure(config):
    """Keep the collection order (``LONGEST_FIRST``) for pytest-xdist: by default
    (``--loadscope-reorder``) it sorts its ``--dist loadfile`` queue by tests per file, which
    leaves long files of few tests (test_ray, test_device_check, test_landmarks) to the end,
    where one worker runs them while the other has finished."""
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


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


# -- the spaces the test files share -------------------------------------------------------------
# One session-scoped builder per kind of space (``*_build``: its master folder, built once per
# session across the xdist workers, see tests/spaces.py; no test writes into it), and a
# module-scoped fixture that hands each test module its own copy. A test that is about building
# (resuming, killing, rebuilding with other settings) builds its own space instead.


@pytest.fixture(scope="session")
def chairs_build(tmp_path_factory) -> Path:
    """The master folder of the five-chair space (``spaces.build_chairs``)."""
    return spaces.shared_build(tmp_path_factory, "chairs", spaces.build_chairs)


@pytest.fixture(scope="module")
def chairs(chairs_build, tmp_path_factory) -> spaces.Chairs:
    """This module's copy of the tiny space of five small real chairs under the shipped chair
    generator: (space, meshes, generator, path). test_space, test_update, test_evaluation,
    test_explorer (as ``space``), test_cli, test_locate, test_notebook."""
    return spaces.chairs_copy(spaces.own_copy(tmp_path_factory, chairs_build, "chairs"))


@pytest.fixture(scope="module")
def boxes(tmp_path_factory) -> Space:
    """This module's copy of the stored space of five boxes (``spaces.BOXES``, manifest version
    1: nothing to build), as ``boxes.space``. test_bake and test_explorer_security (as
    ``space``), test_portable_web, test_portable_blender, test_reliability."""
    out = tmp_path_factory.mktemp("boxes") / "boxes.space"
    shutil.copytree(spaces.BOXES, out)
    return Space.load(out)


#: the kinds the ``space`` fixture hands out: a test module names one as its ``SPACE``
SPACE_KINDS = {"chairs": lambda request: request.getfixturevalue("chairs").space,
               "boxes": lambda request: request.getfixturevalue("boxes")}


@pytest.fixture(scope="module")
def space(request) -> Space:
    """The Space alone, for a module whose tests want nothing else: of the kind its module-level
    ``SPACE`` names (``SPACE_KINDS``), this module's copy."""
    kind = getattr(request.module, "SPACE", None)
    if kind not in SPACE_KINDS:
        raise pytest.UsageError(f"{request.module.__name__} asks for the `space` fixture: set SPACE to one of "
                                f"{sorted(SPACE_KINDS)}")
    return SPACE_KINDS[kind](request)


@pytest.fixture(scope="session")
def textured_build(tmp_path_factory) -> Path:
    """The master folder of the textured space (``spaces.build_textured``)."""
    return spaces.shared_build(tmp_path_factory, "textured", spaces.build_textured)


@pytest.fixture(scope="module")
def textured(textured_build, tmp_path_factory) -> tuple[Path, Path, list[Mesh]]:
    """This module's copy of the tiny space of four procedural chairs as textured files (two
    multi-node GLBs, two OBJs with .mtl and PNG): (the files' folder, the space's folder, the
    meshes loaded from the files). test_assets."""
    return spaces.textured_copy(spaces.own_copy(tmp_path_factory, textured_build, "textured"))


@pytest.fixture(scope="session")
def chair_graph_build(tmp_path_factory) -> Path:
    """The master folder of the landmark graph of six chairs (``spaces.build_chair_graph``)."""
    return spaces.shared_build(tmp_path_factory, "chair_graph", spaces.build_chair_graph)


@pytest.fixture(scope="module")
def chair_graph(chair_graph_build, tmp_path_factory) -> tuple[Path, spaces.Graph]:
    """This module's copy of the partial space (stopped after the geodesics, ``graph_config``)
    of six procedural chairs under the shipped chair generator: (its folder, its graph).
    test_landmarks."""
    out = spaces.own_copy(tmp_path_factory, chair_graph_build, "chair_graph") / "lm.space"
    return out, spaces.read_graph(out)


@pytest.fixture(scope="session")
def crowded_build(tmp_path_factory) -> Path:
    """The master folder of the crowded space (``spaces.build_crowded``)."""
    return spaces.shared_build(tmp_path_factory, "crowded", spaces.build_crowded)


@pytest.fixture(scope="module")
def crowded(crowded_build, tmp_path_factory) -> Space:
    """This module's copy of the tiny space of 64 procedural chairs (``spaces.CROWDED``) under a
    tiny random generator. test_explorer_crowded."""
    return Space.load(spaces.own_copy(tmp_path_factory, crowded_build, "crowded") / "crowded.space")


@pytest.fixture(scope="session")
def hundred_build(tmp_path_factory) -> Path:
    """The master folder of the hundred-chair space (``spaces.build_hundred``)."""
    return spaces.shared_build(tmp_path_factory, "hundred", spaces.build_hundred)


@pytest.fixture(scope="module")
def hundred(hundred_build, tmp_path_factory) -> tuple[Path, Path, Path]:
    """This module's copy of the space ``shapespace build`` made of 100 procedural chairs (OBJ
    files) under a tiny random generator (a checkpoint file) with the tiny space's settings (a
    config file): (the space's folder, the generator file it was built with, the copy's folder
    holding the chairs and the config). test_scale."""
    root = spaces.own_copy(tmp_path_factory, hundred_build, "hundred")
    return root / "chairs.space", hundred_build / "tiny.pt", root
