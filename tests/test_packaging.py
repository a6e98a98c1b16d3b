"""Packaging a user can install: the package asks for a torch range, so installing it into an
environment that already has its own torch (a CUDA build, an older release) keeps that torch;
the exact CPU pin we test with lives in constraints.txt, which only our Makefile uses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _fake_dist(site: Path, name: str, version: str) -> None:
    d = site / f"{name}-{version}.dist-info"
    d.mkdir(parents=True)
    (d / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (d / "INSTALLER").write_text("pip\n")
    (d / "RECORD").write_text("")


@pytest.mark.parametrize("user_torch", ["2.5.1+cu121", "2.16.0"])
def test_installing_keeps_the_users_torch(tmp_path, user_torch):
    """A scratch environment with the user's torch (a distribution record of another version,
    seen before ours) and everything else we need: pip, resolving ``pip install .`` offline,
    plans to install shapespace alone."""
    env = tmp_path / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True)
    py = env / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    _fake_dist(site, "torch", user_torch)
    # our own environment's packages after the user's (numpy, scipy, setuptools, pip itself...)
    (site / "zz_ours.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    report = tmp_path / "report.json"
    env_vars = {**os.environ, "PIP_CONFIG_FILE": os.devnull, "PIP_CONSTRAINT": "", "PIP_NO_INDEX": "1",
                "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    r = subprocess.run([str(py), "-m", "pip", "install", "--dry-run", "--no-build-isolation", "--no-index",
                        "--report", str(report), "--quiet", str(ROOT)], capture_output=True, text=True,
                       env=env_vars, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    planned = [item["metadata"]["name"].lower() for item in json.loads(report.read_text())["install"]]
    assert planned == ["shapespace"], planned


def test_the_exact_pin_lives_in_the_constraints_the_makefile_uses():
    # the package supports Python 3.10, whose standard library has no tomllib
    tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library from Python 3.11")
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    wanted = [d for d in deps if d.replace(" ", "").startswith("torch")]
    assert len(wanted) == 1 and "==" not in wanted[0] and "<" in wanted[0]
    pins = [ln.strip() for ln in (ROOT / "constraints.txt").read_text().splitlines() if ln.startswith("torch")]
    assert pins == [f"torch=={torch.__version__.split('+')[0]}"]
    assert "-c constraints.txt" in (ROOT / "Makefile").read_text()
