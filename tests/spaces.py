"""Spaces the test files share: built once per test session, whichever pytest-xdist worker asks
first (the others wait on a file lock, then reuse it), and handed to each test module as its
own copy (a module may write into its space without touching another's)."""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from shapespace.generators import load_generator
from shapespace.meshes import Mesh, from_arrays, load_mesh
from shapespace.shapes import generate_family
from shapespace.space import Space
from shapespace.testing import tiny_space_config

CHAIRS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "chairs"
#: small real chairs (300-1000 vertices, thin legs, several parts): what a user explores
REAL = ("ChairNoArms1", "ChairNoArms2", "ChairNoArms4", "ChairNoArms9", "ChairNoArms13")


def session_root(tmp_path_factory) -> Path:
    """The folder every worker of this pytest session sees (xdist gives each worker a
    subfolder of it as its base temp)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def shared_build(tmp_path_factory, key: str, build: Callable[[Path], None]) -> Path:
    """``build(path)`` once per session under ``key``; returns the path of a fresh copy."""
    root = session_root(tmp_path_factory)
    done = root / f"shared-{key}"
    with open(root / f"shared-{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not (done / "DONE").exists():
            shutil.rmtree(done, ignore_errors=True)
            build(done / f"{key}.space")
            (done / "DONE").touch()
    dst = tmp_path_factory.mktemp(key) / f"{key}.space"
    shutil.copytree(done / f"{key}.space", dst)
    return dst


def five_chairs() -> list[Mesh]:
    """Five small real chairs (procedural chairs where the real ones are not here)."""
    if CHAIRS.is_dir():
        return [load_mesh(CHAIRS / f"{n}.obj", forward="+x") for n in REAL]
    return [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("chair", 5, 21)]


def chairs_space(tmp_path_factory) -> tuple[Space, list[Mesh], object, Path]:
    """The tiny space (``tiny_space_config``) of ``five_chairs`` under the shipped chair
    generator: (space, its meshes, the generator, its folder), this module's own copy."""
    meshes, G = five_chairs(), load_generator("chair")

    def build(out: Path) -> None:
        Space.build(meshes, G, out, tiny_space_config(), generator_id="chair", progress=False)

    out = shared_build(tmp_path_factory, "chairs", build)
    return Space.load(out), meshes, G, out
