"""scripts/device_check.sh --dry-run: the GPU check's whole sequence on the CPU, tiny sizes."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("=== 1/5 device ===", "=== 2/5 tests: pytest -m cuda ===", "=== 3/5 demo space build (cpu) ===",
            "=== 4/5 generator benchmark (benchmarks/bench_generators.py --device cpu) ===",
            "=== 5/5 deformation benchmark (benchmarks/bench_deform.py --device cpu) ===", "=== summary ===")


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_dry_run_runs_every_step_on_the_cpu(tmp_path):
    env = {**os.environ, "PYTHON": sys.executable}  # this interpreter (the .venv of `make venv`)
    r = subprocess.run(["bash", str(ROOT / "scripts" / "device_check.sh"), "--dry-run", "--work", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    out = r.stdout
    assert r.returncode == 0, out[-4000:] + r.stderr[-2000:]
    for s in SECTIONS:
        assert s in out, s
    assert out.index(SECTIONS[0]) < out.index(SECTIONS[2]) < out.index(SECTIONS[-1])
    assert "FAILED" not in out and "TIMED OUT" not in out
    # what each step printed: the tests that run on the CPU, the build's stage seconds, the
    # benchmarks' rows, and the flow's steps/s beside the paper's
    assert "2 passed" in out
    assert "stage seconds: meshes" in out and (tmp_path / "chairs.space" / "manifest.json").is_file()
    assert "stylesphere (default)" in out and "spgan (baseline)" in out
    assert "flow steps/s on cpu" in out and "the paper's: 72" in out and "RTX 3090" in out
    assert "device_check:" in out.splitlines()[-1]
