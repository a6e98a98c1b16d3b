"""The stage machinery (store.stages) and the .space format across versions."""

from __future__ import annotations

import json
import shutil
import socket
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from shapespace.errors import InputError
from shapespace.generators.style import StyleSphereConfig, StyleSphereGenerator
from shapespace.meshes import from_arrays
from shapespace.space import Space, SpaceConfig, build_space, generator_hash
from shapespace.store.executors import check_reachable
from shapespace.store.stages import Stage, StageDir, StageManifest, StageTable, run_stages

DATA = Path(__file__).parent / "data"


@dataclass
class Settings:
    a: int = 1
    b: int = 2
    size: int = 2


@dataclass
class Counter:
    calls: list = field(default_factory=list)


def _table(counter: Counter, read_undeclared: bool = False) -> StageTable:
    def first(run):
        counter.calls.append("first")
        return {"x": np.arange(4) * run.config("a")}, {"n": 4}

    def second(run):
        counter.calls.append("second")
        x = run.read("first")["x"]
        if read_undeclared:
            run.read("third")
        return run.chunks(len(x), run.config("size"), lambda s, e: {"y": x[s:e] + run.config("b")}, "second"), {}

    def third(run):
        counter.calls.append("third")
        return {"z": run.read("first")["x"] * 0}, {}

    return StageTable((Stage("first", first, config=("a",), inputs=True),
                       Stage("second", second, reads=("first",), config=("b", "size")),
                       Stage("third", third, reads=("first",))))


def _run(tmp_path, counter, settings, until=None, **kw):
    d = StageDir(tmp_path / "d", "test-format", 1, "test directory")
    d.path.mkdir(exist_ok=True)
    table = _table(counter, **kw)
    man = d.read_manifest() if d.exists() else StageManifest(format="test-format", version=1)
    cfg = {"a": settings.a, "b": settings.b, "size": settings.size}
    return run_stages(table, d, man, table.hashes(cfg, None, "inputs-1"), settings, None, until, progress=False), d


def test_hashes_follow_the_declarations_and_only_stale_stages_rerun(tmp_path):
    c = Counter()
    man, d = _run(tmp_path, c, Settings())
    assert c.calls == ["first", "second", "third"]
    np.testing.assert_array_equal(d.load("second")["y"], np.arange(4) + 2)
    assert man.summary["first"] == {"n": 4}
    c.calls.clear()
    _run(tmp_path, c, Settings())
    assert c.calls == []  # nothing changed
    _run(tmp_path, c, Settings(b=5))
    assert c.calls == ["second"]  # b is second's only
    c.calls.clear()
    _run(tmp_path, c, Settings(a=3, b=5))
    assert c.calls == ["first", "second", "third"]  # a changes first and everything that reads it
    c.calls.clear()
    (d.path / "first.npz").unlink()  # a lost file reruns its stage, and its readers after it
    _run(tmp_path, c, Settings(a=3, b=5))
    assert c.calls == ["first", "second", "third"]


def test_until_stops_early_and_a_later_run_finishes(tmp_path):
    c = Counter()
    man, _ = _run(tmp_path, c, Settings(), until="second")
    assert c.calls == ["first", "second"] and set(man.stages) == {"first", "second"}
    c.calls.clear()
    _run(tmp_path, c, Settings())
    assert c.calls == ["third"]


def test_a_stage_reading_what_it_did_not_declare_is_a_bug(tmp_path):
    with pytest.raises(RuntimeError, match="without declaring"):
        _run(tmp_path, Counter(), Settings(), read_undeclared=True)
    with pytest.raises(ValueError, match="not defined before"):
        StageTable((Stage("b", lambda r: ({}, {}), reads=("a",)),))


def test_temporary_files_of_a_killed_writer_are_cleaned(tmp_path):
    d = StageDir(tmp_path, "f", 1, "dir")
    (tmp_path / ".cache.npz.abc.tmp").write_bytes(b"x" * 100)
    (tmp_path / "cache.npz").write_bytes(b"keep")
    d.clean()
    assert not (tmp_path / ".cache.npz.abc.tmp").exists() and (tmp_path / "cache.npz").exists()


# -- the version-1 fixture: a tiny space built by shapespace 0.1 before the restructuring -----


def _v1_inputs():
    """The generator and meshes tests/data/space_v1.space was built from (seeded)."""
    torch.manual_seed(0)
    # the legacy variant: the one shapespace 0.1 had
    G = StyleSphereGenerator(StyleSphereConfig(n_points=96, latent_dim=8, width=16, style_dim=8, global_dim=16,
                                               pointwise=False))
    meshes = []
    for i, ext in enumerate([(1, 1, 1), (1.6, 0.8, 1), (0.7, 1.5, 1.2), (1.2, 1.2, 0.6), (0.9, 0.6, 1.4)]):
        b = trimesh.creation.box(extents=ext)
        meshes.append(from_arrays(b.vertices, b.faces, name=f"box_{i}"))
    return G, meshes


def test_a_version_1_space_loads_and_deforms_as_before(tmp_path):
    copy = tmp_path / "v1.space"
    shutil.copytree(DATA / "space_v1.space", copy)
    assert json.loads((copy / "manifest.json").read_text())["version"] == 1
    space = Space.load(copy)
    want = np.load(DATA / "space_v1_expected.npz", allow_pickle=False)
    d = space.deform("box_0", "box_2", steps=10)
    np.testing.assert_allclose(d.frames.numpy(), want["frames"], atol=1e-6)
    np.testing.assert_allclose(space.clouds_at(np.array([[0.0, 0.0]])).numpy(), want["clouds"], atol=1e-6)
    assert space.flow.centers == 256  # the old field name "centres" is read
    # loading never writes: the directory is still version 1
    assert json.loads((copy / "manifest.json").read_text())["version"] == 1


def test_build_upgrades_a_version_1_space_in_place_without_rerunning(tmp_path, caplog):
    copy = tmp_path / "v1.space"
    shutil.copytree(DATA / "space_v1.space", copy)
    old = json.loads((copy / "manifest.json").read_text())
    G, meshes = _v1_inputs()
    assert generator_hash(G) == old["generator"]["hash"]  # the same weights (seeded)
    cfg = SpaceConfig.from_manifest(old["config"])  # what it was built with (no setting newer than it)
    with caplog.at_level("WARNING"):
        man = build_space(meshes, G, copy, cfg, generator_id="tiny", progress=False)
    assert "upgraded from manifest version 1" in caplog.text
    assert man.version == 2 and man.upgraded_from == 1
    assert {k: v.finished for k, v in man.stages.items()} == {k: v["finished"] for k, v in old["stages"].items()}
    assert "centres" not in man.config["flow"] and "flow" not in man.config["switch"]
    assert Space.load(copy).fem.n_nodes == 43


def test_preserve_detail_on_a_built_space_reruns_nothing_and_the_space_shows_it(tmp_path, caplog, monkeypatch):
    """How a space is shown (the flow's detail settings) is no part of what it is: building a
    finished space again with detail preserved keeps every stage file and record, and the space
    then deforms with detail preserved; a setting that defines it (the smoothing lambda) is
    said to rerun switch, phi and cache before they run."""
    import shapespace.space.build as build_mod

    copy = tmp_path / "v1.space"
    shutil.copytree(DATA / "space_v1.space", copy)
    G, meshes = _v1_inputs()
    cfg = SpaceConfig.from_manifest(json.loads((copy / "manifest.json").read_text())["config"])
    before = dict(build_space(meshes, G, copy, cfg, generator_id="tiny", progress=False).stages)  # the upgrade
    files = {p.name: p.read_bytes() for p in copy.glob("*.npz")}
    shown = cfg.with_options(flow={"preserve_detail": True, "detail_iterations": 2, "detail_scale": 0.2})
    with caplog.at_level("WARNING"):
        after = build_space(meshes, G, copy, shown, generator_id="tiny", progress=False)
    assert after.stages == before and "rerunning" not in caplog.text
    assert {p.name: p.read_bytes() for p in copy.glob("*.npz")} == files
    space = Space.load(copy)
    assert space.flow.preserve_detail is True and space.flow.detail_iterations == 2
    assert space.config.identity() == cfg.identity()
    monkeypatch.setattr(build_mod, "run_stages", lambda table, store, man, *a, **k: man)  # say it, run nothing
    with caplog.at_level("WARNING"):
        build_space(meshes, G, copy, shown.with_options(flow={"smoothing": 30.0}), generator_id="tiny", progress=False)
    assert "flow.smoothing changed: rerunning switch, phi, cache" in caplog.text


def test_config_files_are_checked_field_by_field():
    SpaceConfig.from_dict(SpaceConfig.quick().to_dict())  # round trip
    for bad, msg in [([1, 2], "must be a JSON object"), ({"fem": {"elements": "many"}}, "fem.elements must be an integer"),
                     ({"fem": 3}, "fem must be a JSON object"), ({"nope": 1}, "unknown setting nope"),
                     ({"flow": {"smoothing": True}}, "flow.smoothing must be a finite number"),
                     ({"flow": {"smoothing": float("nan")}}, "flow.smoothing must be a finite number"),
                     ({"phi": {"method": "magic"}}, "Phi method")]:
        with pytest.raises(InputError, match=msg):
            SpaceConfig.from_dict(bad, "cfg.json")


def test_a_ray_address_nothing_listens_at_is_refused_at_once():
    """`--ray HOST:PORT` with no head there: one line naming --ray, not Ray's minutes of retries."""
    with socket.socket() as s:  # a port that is bound but not listening: refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
            with pytest.raises(InputError, match=r"--ray: nothing answers at .*127\.0\.0\.1"):
                check_reachable(address, timeout=2.0)
    with socket.socket() as s:  # a head that listens passes
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        check_reachable(f"127.0.0.1:{s.getsockname()[1]}", timeout=2.0)
    check_reachable("auto")  # left to Ray
