"""Packaging a user can install: the package asks for ranges (torch, the explorer's web stack, the
video encoder), so installing it into an environment that already has its own releases of them
(a CUDA torch, an older uvicorn) keeps those; the exact versions we test with live in
constraints.txt, which only our Makefile uses. A wheel built from the checkout carries the
explorer's front-end modules (committed copies of the lock file's three.js), and, installed into
a clean environment, serves a page that draws."""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import time
import zipfile
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from shapespace.testing.browser import launch, open_explorer
from shapespace.testing.browser_tests import sync_playwright_or_skip

ROOT = Path(__file__).resolve().parents[1]
#: a stored 5-landmark space of boxes (8 vertices a mesh): the explorer serves it with no build
BOXES = ROOT / "tests" / "data" / "space_v1.space"
VENDOR = ROOT / "src" / "shapespace" / "explorer" / "static" / "vendor"
THREE = ROOT / "web" / "node_modules" / "three"
#: the committed front-end files (under VENDOR) -> their files in the lock file's three package:
#: what the Makefile's `vendor` target copies
VENDORED = {
    "three.module.js": "build/three.module.min.js",
    "OrbitControls.js": "examples/jsm/controls/OrbitControls.js",
    "loaders/GLTFLoader.js": "examples/jsm/loaders/GLTFLoader.js",
    "utils/BufferGeometryUtils.js": "examples/jsm/utils/BufferGeometryUtils.js",
    "LICENSE": "LICENSE",
}
#: the dependencies pyproject gives as ranges whose exact tested versions constraints.txt pins
PINNED = ("torch", "imageio-ffmpeg", "starlette", "uvicorn", "websockets", "h11")


def _fake_dist(site: Path, name: str, version: str) -> None:
    d = site / f"{name.replace('-', '_')}-{version}.dist-info"
    d.mkdir(parents=True)
    (d / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (d / "INSTALLER").write_text("pip\n")
    (d / "RECORD").write_text("")


def _scratch_env(tmp_path: Path, fakes: dict[str, str] | None = None, ours: Path | None = None) -> tuple[Path, Path]:
    """(python, site-packages) of a new virtual environment holding the user's distributions
    ``fakes`` (records of other versions, seen first), then our own environment's packages
    (numpy, scipy, setuptools, pip itself...: a path line, so nothing is installed or
    downloaded), or those of the folder ``ours``."""
    env = tmp_path / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True)
    py = env / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    for name, version in (fakes or {}).items():
        _fake_dist(site, name, version)
    (site / "zz_ours.pth").write_text(str(ours or sysconfig.get_paths()["purelib"]) + "\n")
    return py, site


#: pip offline, without this machine's configuration (its index, find-links, constraints)
PIP_ENV = {**{k: v for k, v in os.environ.items() if not k.startswith("PIP_")}, "PIP_CONFIG_FILE": os.devnull,
           "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}


def _plan(py: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    """``pip install .`` of the checkout, resolved offline (a dry run) in ``py``'s environment;
    the plan is in ``tmp_path / "report.json"``."""
    return subprocess.run([str(py), "-m", "pip", "install", "--dry-run", "--no-build-isolation", "--no-index",
                           "--report", str(tmp_path / "report.json"), "--quiet", str(ROOT)],
                          capture_output=True, text=True, env=PIP_ENV, timeout=300)


def _planned(tmp_path: Path) -> list[str]:
    return [item["metadata"]["name"].lower() for item in json.loads((tmp_path / "report.json").read_text())["install"]]


def _versions(py: Path, names) -> dict[str, str]:
    code = "import importlib.metadata as m, json, sys; print(json.dumps({n: m.version(n) for n in sys.argv[1:]}))"
    r = subprocess.run([str(py), "-c", code, *names], capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


@pytest.mark.parametrize("user_torch", ["2.5.1+cu121", "2.16.0"])
def test_installing_keeps_the_users_torch(tmp_path, user_torch):
    """A scratch environment with the user's torch (a distribution record of another version,
    seen before ours) and everything else we need: pip, resolving ``pip install .`` offline,
    plans to install shapespace alone."""
    py, _ = _scratch_env(tmp_path, {"torch": user_torch})
    r = _plan(py, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert _planned(tmp_path) == ["shapespace"]


#: a user's own releases of the web stack and the video encoder, other than ours, in our ranges
USERS_STACK = {"starlette": "1.0.1", "uvicorn": "0.35.0", "websockets": "15.0.1", "imageio-ffmpeg": "0.6.0"}


def test_installing_keeps_the_users_web_stack(tmp_path):
    """The same with the user's starlette, uvicorn, websockets and imageio-ffmpeg: pip keeps
    them (no exact pins in the package). And a uvicorn past our cap is not taken: offline, pip
    finds nothing to install in its place and says so (so the records are what pip sees)."""
    py, _ = _scratch_env(tmp_path / "in", USERS_STACK)
    assert _versions(py, USERS_STACK) == USERS_STACK
    r = _plan(py, tmp_path / "in")
    assert r.returncode == 0, r.stderr[-3000:]
    assert _planned(tmp_path / "in") == ["shapespace"]
    py, _ = _scratch_env(tmp_path / "out", {**USERS_STACK, "uvicorn": "0.99.0"})
    r = _plan(py, tmp_path / "out")
    assert r.returncode != 0 and "uvicorn" in r.stderr, (r.returncode, r.stderr[-3000:])


def test_the_exact_pin_lives_in_the_constraints_the_makefile_uses():
    """No ``==`` in the package's dependencies; the versions installed here (what `make venv`
    installs with ``-c constraints.txt``) are exactly constraints.txt's pins."""
    # the package supports Python 3.10, whose standard library has no tomllib
    tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library from Python 3.11")
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert not [d for d in deps if "==" in d]
    for name in PINNED:
        wanted = [d for d in deps if re.match(rf"{re.escape(name)}\s*[<>=!~]", d)]
        assert len(wanted) == 1 and ">=" in wanted[0] and "<" in wanted[0].replace("<=", ""), (name, wanted)
    pins = [ln.strip() for ln in (ROOT / "constraints.txt").read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]
    installed = {n: importlib.metadata.version(n).split("+")[0] for n in PINNED}
    assert installed["torch"] == torch.__version__.split("+")[0]
    assert sorted(pins) == sorted(f"{n}=={v}" for n, v in installed.items())
    assert "-c constraints.txt" in (ROOT / "Makefile").read_text()


# -- the vendored front end ---------------------------------------------------------------------


def _lock_version() -> str:
    return json.loads((ROOT / "web" / "package-lock.json").read_text())["packages"]["node_modules/three"]["version"]


def _revision(module: str) -> str:
    """three.js's REVISION constant in (minified) three.module.js: ``export { ..., t as REVISION }``
    with ``const t="170"``."""
    name = re.search(r"\b([\w$]+) as REVISION\b", module)
    if name is None:  # unminified: export const REVISION = '170';
        return re.search(r"\bREVISION\s*=\s*['\"](\w+)['\"]", module).group(1)
    return re.search(rf"(?<![\w$.]){re.escape(name.group(1))}\s*=\s*['\"](\w+)['\"]", module).group(1)


def test_the_vendored_three_is_the_lock_files_release():
    """The committed copies (no Node needed to install the package) are the files the Makefile
    copies, three.js's LICENSE among them, of the release web/package-lock.json locks, and git
    does not ignore them."""
    assert sorted(p.relative_to(VENDOR).as_posix() for p in VENDOR.rglob("*") if p.is_file()) == sorted(VENDORED)
    makefile = (ROOT / "Makefile").read_text()
    for dst, src in VENDORED.items():
        assert f"cp web/node_modules/three/{src} $(VENDOR)/{dst}" in makefile
    version = _lock_version()
    assert re.fullmatch(r"0\.\d+\.\d+", version)
    assert _revision((VENDOR / "three.module.js").read_text()) == version.split(".")[1]
    license_text = (VENDOR / "LICENSE").read_text()
    assert "The MIT License" in license_text and "three.js authors" in license_text
    if shutil.which("git") and (ROOT / ".git").exists():
        r = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "--no-index", *(str(VENDOR / f) for f in VENDORED)],
                           capture_output=True, text=True)
        assert r.returncode == 1 and not r.stdout, f"git ignores {r.stdout}"  # 1: none is ignored


def test_the_vendored_files_are_the_lock_files_package():
    """Byte for byte, the files of web/node_modules (``npm ci`` from the lock file; `make venv`
    runs it): `make vendor` refreshes the copies when they differ."""
    if not (THREE / "package.json").exists():
        pytest.skip("web/node_modules is not installed (`make venv` runs `npm ci --prefix web`)")
    assert json.loads((THREE / "package.json").read_text())["version"] == _lock_version()
    stale = [dst for dst, src in VENDORED.items() if (VENDOR / dst).read_bytes() != (THREE / src).read_bytes()]
    assert not stale, f"{stale} differ from web/node_modules/three: run `make vendor`"


# -- the wheel, installed into a clean environment ----------------------------------------------


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, site-packages, wheel): the wheel built from the checkout's files (a copy of
    pyproject.toml, README.md and src/, so the build writes nothing into the checkout), installed
    with --no-deps into a new virtual environment whose dependencies are our environment's
    packages (a path line to links to them, our own editable shapespace left out)."""
    tmp = tmp_path_factory.mktemp("wheel")
    tree = tmp / "checkout"
    shutil.copytree(ROOT / "src", tree / "src", ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
    for f in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / f, tree / f)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet",
                        "-w", str(tmp / "dist"), str(tree)], capture_output=True, text=True, env=PIP_ENV,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    (wheel,) = (tmp / "dist").glob("shapespace-*.whl")
    ours = tmp / "ours"
    ours.mkdir()
    for p in Path(sysconfig.get_paths()["purelib"]).iterdir():
        if "shapespace" not in p.name.lower():  # its record, its editable finder and .pth
            (ours / p.name).symlink_to(p)
    py, site = _scratch_env(tmp, ours=ours)
    r = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "--quiet", str(wheel)],
                       capture_output=True, text=True, env=PIP_ENV, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return py, site, wheel


def test_the_wheel_installs_a_working_package_with_the_explorer(installed):
    """The wheel carries the vendored modules and their LICENSE; in the new environment
    ``import shapespace`` is the installed copy (not src/), ``pip check`` finds every
    dependency's range met, and the explorer finds its front-end modules."""
    py, site, wheel = installed
    with zipfile.ZipFile(wheel) as z:
        for f in VENDORED:
            assert z.read(f"shapespace/explorer/static/vendor/{f}") == (VENDOR / f).read_bytes(), f
    for f in VENDORED:
        assert (site / "shapespace" / "explorer" / "static" / "vendor" / f).read_bytes() == (VENDOR / f).read_bytes()
    # the static page's files and the Blender-side script of `shapespace export` come too
    portable = ROOT / "src" / "shapespace" / "portable"
    for f in [*sorted(p.name for p in (portable / "static").iterdir()), "blender_scene.py.in"]:
        src = portable / "static" / f if f != "blender_scene.py.in" else portable / f
        inst = site / "shapespace" / "portable" / ("static/" + f if f != "blender_scene.py.in" else f)
        assert inst.read_bytes() == src.read_bytes(), f
    code = ("import shapespace, shapespace.explorer.app as a; print(shapespace.__file__);"
            " print('/vendor/three.module.js' in a.static_files())")
    r = subprocess.run([str(py), "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    where, found = r.stdout.split()
    assert Path(where).resolve() == (site / "shapespace" / "__init__.py").resolve() and found == "True", r.stdout
    r = subprocess.run([str(py), "-m", "pip", "check"], capture_output=True, text=True, env=PIP_ENV, timeout=120)
    assert r.returncode == 0 and "No broken requirements" in r.stdout, r.stdout + r.stderr
    assert (py.parent / "shapespace").exists()  # the console script


def test_the_installed_explorer_draws_in_a_browser(installed, tmp_path):
    """The installed ``shapespace explore SPACE --port 0`` (on the stored space of boxes) serves
    a page that loads every module and draws its map and its first mesh in Chromium, with no
    error."""
    sync_playwright = sync_playwright_or_skip()
    py, _, _ = installed
    space = tmp_path / "boxes.space"
    shutil.copytree(BOXES, space)
    log = tmp_path / "stderr.txt"
    with open(log, "w") as err:
        proc = subprocess.Popen([str(py.parent / "shapespace"), "explore", str(space), "--port", "0"],
                                stdout=subprocess.PIPE, stderr=err, text=True,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        line = proc.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:\d+/\?token=[A-Za-z0-9_-]{40,}", line)
        if m is None:
            time.sleep(1)  # a refusal: let it finish writing why
            pytest.fail(f"no URL from `shapespace explore`: {line!r}, {log.read_text()[-3000:]}")
        srv = SimpleNamespace(url=m.group(0))  # what open_explorer reads of a server
        errors = []
        with sync_playwright() as p:
            b = launch(p)
            pg = b.new_page(viewport={"width": 1240, "height": 760})
            pg.on("pageerror", lambda e: errors.append(f"page: {e}"))
            pg.on("console", lambda msg: errors.append(f"console: {msg.text}") if msg.type == "error" else None)
            pg.on("requestfailed", lambda rq: errors.append(f"failed: {rq.url}"))
            pg.on("response", lambda rs: errors.append(f"{rs.status}: {rs.url}") if rs.status >= 400 else None)
            try:
                open_explorer(pg, srv)  # the first mesh and the map drawn
            except Exception as e:  # a timeout: what the page said is the news
                raise AssertionError(f"the page did not draw: {errors}") from e
            drawn = pg.evaluate("(() => ({map: document.querySelector('canvas#map') !== null,"
                                " view: document.querySelector('#view canvas') !== null,"
                                " errors: shapespace.metrics.errors}))()")
            b.close()
        assert drawn == {"map": True, "view": True, "errors": []}, drawn
        assert not errors, errors
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(timeout=30)
        proc.stdout.close()
