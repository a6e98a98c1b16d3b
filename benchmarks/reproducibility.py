"""Is a build reproducible? The projection stage of the tests' tiny 6-chair space, built in
separate processes with the same and with different torch thread counts; prints the largest
difference between the latents of each pair (0.0 means bit for bit).

    python benchmarks/reproducibility.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from shapespace.space import space_dir

BUILD = r"""
import sys, torch
torch.set_num_threads(int(sys.argv[2]))
from shapespace.generators import load_generator
from shapespace.meshes import from_arrays
from shapespace.shapes import generate_family
from shapespace.space import build_space
from shapespace.testing import tiny_space_config
meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("chair", 6, 7)]
build_space(meshes, load_generator("chair"), sys.argv[1], tiny_space_config(), generator_id="chair",
            progress=False, until="projection")
"""


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        runs = {}
        for name, threads, env in (("a", 2, {}), ("b", 2, {}), ("c", 1, {}), ("d", 1, {"MKL_CBWR": "AUTO,STRICT"}),
                                   ("e", 2, {"MKL_CBWR": "AUTO,STRICT"})):
            out = Path(d) / f"{name}.space"
            subprocess.run([sys.executable, "-c", BUILD, str(out), str(threads)], check=True,
                           env={**__import__("os").environ, **env})
            runs[name] = space_dir(out).arrays("projection")["latents"]
        diff = lambda x, y: float(np.abs(runs[x] - runs[y]).max())  # noqa: E731
        print(f"2 threads, two processes:            max |latent difference| {diff('a', 'b'):.3g}")
        print(f"1 vs 2 threads:                      max |latent difference| {diff('a', 'c'):.3g}")
        print(f"1 vs 2 threads, MKL_CBWR=AUTO,STRICT: max |latent difference| {diff('d', 'e'):.3g}")


if __name__ == "__main__":
    main()
