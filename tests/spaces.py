"""The spaces the test files share, one builder per kind, and what they are built from; the
fixtures of conftest.py hand them out.

Each kind is built once per test session, by whichever pytest-xdist worker asks first (the others
wait on a file lock, then reuse it), into a master folder no test writes into; each test module
gets its own copy of it (``own_copy``: a module may write into its space without touching
another's; a copy of these folders takes milliseconds)."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import torch
import trimesh
from PIL import Image
from scipy.sparse.csgraph import connected_components

from shapespace.cli import main
from shapespace.generators import load_generator, save_generator
from shapespace.generators.base import Generator
from shapespace.generators.style import StyleSphereConfig, StyleSphereGenerator
from shapespace.landmarks.embedding import EmbeddingConfig
from shapespace.landmarks.geodesics import GeodesicConfig
from shapespace.landmarks.projection import ProjectionConfig
from shapespace.meshes import Mesh, from_arrays, load_mesh, load_meshes
from shapespace.shapes import export_family, generate, generate_family
from shapespace.space import Space, SpaceConfig, build_space, space_dir
from shapespace.testing import tiny_space_config

DATA = Path(__file__).resolve().parent / "data"
CHAIRS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "chairs"
#: small real chairs (300-1000 vertices, thin legs, several parts): what a user explores
REAL = ("ChairNoArms1", "ChairNoArms2", "ChairNoArms4", "ChairNoArms9", "ChairNoArms13")
#: the stored space of five boxes under a tiny generator, written by shapespace 0.1 (manifest
#: version 1; ``test_store._v1_inputs`` rebuilds its inputs): loads in milliseconds, no build
BOXES = DATA / "space_v1.space"


# -- built once per session, copied per module ---------------------------------------------------


def session_root(tmp_path_factory) -> Path:
    """The folder every worker of this pytest session sees (xdist gives each worker a
    subfolder of it as its base temp)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def shared_build(tmp_path_factory, key: str, build: Callable[[Path], None]) -> Path:
    """``build(folder)`` once per session under ``key``; returns that folder, the master: read
    it or copy it (``own_copy``), never write into it."""
    root = session_root(tmp_path_factory)
    done = root / f"shared-{key}"
    with open(root / f"shared-{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not (done / "DONE").exists():
            shutil.rmtree(done, ignore_errors=True)
            done.mkdir()
            t = time.perf_counter()
            build(done)
            (done / "DONE").write_text(f"{time.perf_counter() - t:.1f} s\n")
    return done


def own_copy(tmp_path_factory, master: Path, key: str) -> Path:
    """A fresh copy of the master folder ``master`` for one test module."""
    dst = tmp_path_factory.mktemp(key)
    shutil.copytree(master, dst, dirs_exist_ok=True, ignore=shutil.ignore_patterns("DONE"))
    return dst


# -- "chairs": five small real chairs, the tiny space, the shipped chair generator ---------------


class Chairs(NamedTuple):
    """A module's copy of the five-chair space: the space, its meshes, the generator, its folder."""

    space: Space
    meshes: list[Mesh]
    generator: Generator
    path: Path


def five_chairs() -> list[Mesh]:
    """Five small real chairs (procedural chairs where the real ones are not here)."""
    if CHAIRS.is_dir():
        return [load_mesh(CHAIRS / f"{n}.obj", forward="+x") for n in REAL]
    return [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("chair", 5, 21)]


def build_chairs(folder: Path) -> None:
    """``chairs.space``: the tiny space (``tiny_space_config``) of ``five_chairs`` under the
    shipped chair generator."""
    Space.build(five_chairs(), load_generator("chair"), folder / "chairs.space", tiny_space_config(),
                generator_id="chair", progress=False)


def chairs_copy(folder: Path) -> Chairs:
    """The five-chair space in ``folder`` (a module's copy), with its meshes and generator."""
    out = folder / "chairs.space"
    return Chairs(Space.load(out), five_chairs(), load_generator("chair"), out)


# -- "textured": the files an artist would bring -------------------------------------------------


def _texture(seed: int) -> Image.Image:
    rng = np.random.default_rng(seed)
    return Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8))


def _seamed(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every face with its own three vertices (a UV seam everywhere, as after a flat unwrap):
    vertices (3F, 3), faces (F, 3), UVs (3F, 2) from a planar projection per face."""
    sv = v[f].reshape(-1, 3)
    uv = (sv[:, [0, 1]] - sv[:, [0, 1]].min(0)) / np.ptp(sv[:, [0, 1]], 0).max()
    uv += 0.01 * (np.arange(len(sv)) % 3)[:, None]  # the corners of one place differ: seams
    return sv, np.arange(len(sv)).reshape(-1, 3), uv


def _parts(v: np.ndarray, f: np.ndarray) -> list[np.ndarray]:
    """The faces (K, 3) of each connected part."""
    g = sp.coo_matrix((np.ones(f.size), (f.ravel(), f[:, [1, 2, 0]].ravel())), shape=(len(v), len(v)))
    _, lab = connected_components(g, directed=False)
    return [f[lab[f[:, 0]] == k] for k in np.unique(lab[f[:, 0]])]


def write_glb(path: Path, v: np.ndarray, f: np.ndarray, seed: int) -> None:
    """A multi-node textured GLB: each part of the chair its own node, placed by a translation
    (the node holds the part about its own centre), with UVs and a PNG base-colour texture."""
    scene = trimesh.Scene()
    mat = trimesh.visual.material.PBRMaterial(name=f"fabric{seed}", baseColorTexture=_texture(seed))
    for k, pf in enumerate(_parts(v, f)[:6]):
        sv, sf, uv = _seamed(v, pf)
        centre = sv.mean(0)
        g = trimesh.Trimesh(sv - centre, sf, process=False)
        g.visual = trimesh.visual.TextureVisuals(uv=uv, material=mat)
        scene.add_geometry(g, node_name=f"part{k}", geom_name=f"part{k}_mesh",
                           transform=trimesh.transformations.translation_matrix(centre))
    path.write_bytes(scene.export(file_type="glb"))


def write_obj(path: Path, v: np.ndarray, f: np.ndarray, seed: int) -> None:
    """A textured OBJ with its .mtl and PNG texture beside it (UV seams everywhere)."""
    sv, sf, uv = _seamed(v, f)
    m = trimesh.Trimesh(sv, sf, process=False)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=trimesh.visual.material.SimpleMaterial(
        name=f"wood{seed}", image=_texture(seed)))
    text, files = trimesh.exchange.obj.export_obj(m, include_texture=True, return_texture=True,
                                                  mtl_name=f"{path.stem}.mtl", include_normals=True)
    path.write_text(text)
    for name, blob in files.items():
        (path.parent / name).write_bytes(blob)


def build_textured(folder: Path) -> None:
    """``meshes/``: four procedural chairs as the files an artist would bring (two multi-node
    textured GLBs, two textured OBJs); ``textured.space``: the tiny space built from them."""
    src = folder / "meshes"
    src.mkdir()
    for k, s in enumerate(generate_family("chair", 4, 5)):
        (write_glb if k < 2 else write_obj)(src / f"{s.name}.{'glb' if k < 2 else 'obj'}", s.vertices, s.faces, k)
    Space.build(load_meshes(src), load_generator("chair"), folder / "textured.space", tiny_space_config(),
                generator_id="chair", progress=False)


def textured_copy(folder: Path) -> tuple[Path, Path, list[Mesh]]:
    """(the meshes' folder, the space's folder, the meshes) of a module's copy in ``folder``."""
    return folder / "meshes", folder / "textured.space", load_meshes(folder / "meshes")


# -- "chair_graph": the landmark graph alone (a build stopped after the geodesics) ---------------


@dataclass
class Graph:
    """The landmark graph as stored in a partial .space."""

    names: list
    latents: torch.Tensor
    fit: np.ndarray
    distances: np.ndarray
    positions: np.ndarray
    triangles: np.ndarray
    hull: np.ndarray
    edges: np.ndarray
    geodesic_nodes: torch.Tensor
    energy: np.ndarray
    linear_energy: np.ndarray


def read_graph(out) -> Graph:
    st = space_dir(out)
    man = st.read_manifest()
    p, e, g = st.arrays("projection"), st.arrays("embedding"), st.arrays("geodesics")
    return Graph(man.names, torch.from_numpy(p["latents"]), p["fit"],
                 st.arrays("distances")["distances"], e["positions"], e["triangles"], e["hull"], g["edges"],
                 torch.from_numpy(g["nodes"]), g["energy"], g["linear_energy"])


def graph_config() -> SpaceConfig:
    """The tiny space with a closer projection and a few more geodesic iterations, in chunks of 4."""
    return tiny_space_config().with_options(
        projection=ProjectionConfig(iterations=40, start_points=1024, max_points=2048, double_every=20, restarts=2),
        embedding=EmbeddingConfig(k=3, stage1_iterations=150, stage2_iterations=60),
        geodesics=GeodesicConfig(init_nodes=4, max_nodes=8, subdivide_every=15, iterations=12),
        geodesic_chunk=4,
    )


def six_chairs() -> list[Mesh]:
    """Six procedural chairs the chair generator never saw (seeds 2,000,000 on)."""
    shapes = [generate("chair", 2_000_000 + k) for k in range(6)]
    return [from_arrays(s.vertices, s.faces, name=s.name) for s in shapes]


def landmarks(meshes, G, out, cfg) -> Graph:
    """The build of ``meshes`` under ``G`` in ``out`` stopped after the geodesics: its graph."""
    build_space(meshes, G, out, cfg, generator_id="chair", progress=False, until="geodesics")
    return read_graph(out)


def build_chair_graph(folder: Path) -> None:
    """``lm.space``: the landmark graph (``graph_config``) of ``six_chairs`` under the shipped
    chair generator."""
    landmarks(six_chairs(), load_generator("chair"), folder / "lm.space", graph_config())


# -- "crowded" and "hundred": many landmarks under a tiny random generator -----------------------

#: landmarks of the crowded map, and its chairs' family seed: its embedding's Delaunay triangles
#: are well shaped (some seeds gave slivers the FEM stage refused before issue 37's fixes)
CROWDED, CROWDED_SEED = 64, 2
#: landmarks of the hundred-chair space, and the family seed of its chairs
HUNDRED, HUNDRED_SEED = 100, 1


def tiny_generator() -> StyleSphereGenerator:
    """A tiny random generator (seeded; the global torch seed kept): with it, what a test of many
    landmarks checks is the path at that count, not the shapes (the shipped generator takes
    minutes for 64 projections)."""
    with torch.random.fork_rng():
        torch.manual_seed(0)
        return StyleSphereGenerator(StyleSphereConfig(n_points=96, latent_dim=8, width=16, style_dim=8,
                                                      global_dim=16)).eval()


def build_crowded(folder: Path) -> None:
    """``crowded.space``: ``CROWDED`` procedural chairs under ``tiny_generator`` (the tiny
    space; about 22 s on the 2-core machine)."""
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("chair", CROWDED, CROWDED_SEED)]
    t = time.perf_counter()
    Space.build(meshes, tiny_generator(), folder / "crowded.space", tiny_space_config(), generator_id="tiny",
                progress=False)
    print(f"crowded space of {CROWDED} landmarks built in {time.perf_counter() - t:.1f} s")


def build_hundred(folder: Path) -> None:
    """``shapespace build`` of ``HUNDRED`` procedural chairs (OBJ files in ``chairs/``) under
    ``tiny_generator`` (the checkpoint ``tiny.pt``, ``--generator FILE``) with
    ``tiny_space_config`` (``tiny.json``, ``--config FILE``) into ``chairs.space``. About 25 s
    on the 2-core machine."""
    gen = folder / "tiny.pt"
    save_generator(tiny_generator(), gen)
    export_family("chair", HUNDRED, HUNDRED_SEED, folder / "chairs")
    cfg = folder / "tiny.json"
    cfg.write_text(json.dumps(tiny_space_config().to_dict()))
    t = time.perf_counter()
    assert main(["build", str(folder / "chairs"), "--generator", str(gen), "--config", str(cfg),
                 "--out", str(folder / "chairs.space")]) == 0
    print(f"space of {HUNDRED} landmarks built in {time.perf_counter() - t:.1f} s")
