"""Growing a space against building it whole: build n - m meshes, ``shapespace add`` the other m,
and build all n from scratch; the wall clock of each and the quality a user would notice.

Every step is a fresh ``shapespace`` process, one after the other (never two at once). It prints
the seconds of each (the add's and the full build's, and their ratio), and for both spaces of
all n landmarks: Phi / barycentric energy (the cache stage's, exact), geodesic / straight
energy, projection fit, the FEM's size, and how many facets the add solved and kept.

    python benchmarks/bench_add.py ../shared/data/real/chairs --forward +x          # 18 + 4 of 22
    python benchmarks/bench_add.py ../shared/data/real/chairs --forward +x --add 4 --seed 0 --json runs/add.json

The held-out meshes are drawn with ``--seed`` from the sorted file list. A finished step is
not run again (its seconds are kept in ``OUT/times.json``): a killed run resumes where it
stopped. Take timings alone on the machine: two heavy jobs on two cores run 2-3x slower each.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from shapespace.space import space_dir

ROOT = Path(__file__).resolve().parents[1]
EXTS = (".obj", ".ply", ".off", ".stl", ".glb")


def _run(argv: list[str], times: dict, key: str, out: Path) -> float:
    if key in times:
        return times[key]
    t0 = time.time()
    subprocess.run([sys.executable, "-m", "shapespace", *argv], check=True)
    times[key] = round(time.time() - t0, 1)
    (out / "times.json").write_text(json.dumps(times, indent=2))
    return times[key]


def _figures(space: Path) -> dict:
    man = space_dir(space).read_manifest()
    s = man.summary
    return {"landmarks": len(man.landmarks), "energy_ratio": s.cache.energy_ratio,
            "harmonic_ratio": s.cache.harmonic_ratio, "geodesic_ratio_mean": s.geodesics.ratio_mean,
            "fit_mean": s.projection.fit_mean, "fem_elements": s.fem.elements,
            "facets": s.embedding.triangles,
            "history": [h.to_dict() for h in man.history], "stage_seconds": man.seconds()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", help="a folder of mesh files")
    ap.add_argument("--add", type=int, default=4, help="meshes held out of the first build and added after it")
    ap.add_argument("--seed", type=int, default=0, help="draws the held-out meshes")
    ap.add_argument("--forward", default="-z")
    ap.add_argument("--up", default="y")
    ap.add_argument("--generator", default="chair")
    ap.add_argument("--out", default=str(ROOT / "runs" / "bench_add"))
    ap.add_argument("--json", help="also write the figures here")
    a = ap.parse_args()
    files = sorted(p for p in Path(a.meshes).iterdir() if p.suffix.lower() in EXTS)
    if not 4 <= len(files) - a.add or a.add < 1:
        ap.error(f"--add must leave at least 4 of the {len(files)} meshes for the first build")
    rng = np.random.default_rng(a.seed)
    held = sorted(rng.choice(len(files), a.add, replace=False).tolist())
    first = [f for i, f in enumerate(files) if i not in held]
    later = [files[i] for i in held]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    times = json.loads((out / "times.json").read_text()) if (out / "times.json").exists() else {}
    common = ["--generator", a.generator, "--forward", a.forward, "--up", a.up]
    n0, n = len(first), len(files)
    small, grown, full = out / f"s{n0}.space", out / f"s{n0}+{a.add}.space", out / f"s{n}.space"
    t_small = _run(["build", *map(str, first), "--out", str(small), *common], times, "build_first", out)
    if "add" not in times and not grown.exists():
        shutil.copytree(small, grown)
    t_add = _run(["add", str(grown), *map(str, later), "--forward", a.forward, "--up", a.up], times, "add", out)
    t_full = _run(["build", *map(str, files), "--out", str(full), *common], times, "build_full", out)
    g, f = _figures(grown), _figures(full)
    rec = g["history"][-1]
    print(f"\nmeshes: {n} in {a.meshes}; held out and added: {', '.join(p.stem for p in later)} (seed {a.seed})")
    print(f"build of {n0}: {t_small:.1f} s; add {a.add} to it: {t_add:.1f} s "
          f"({rec['facets_solved']} of {rec['facets_solved'] + rec['facets_kept']} facets solved, "
          f"{rec['edges_new']} new edges of {rec['edges_new'] + rec['edges_kept']}); full build of {n}: {t_full:.1f} s")
    print(f"add / full build: {t_add / t_full:.3f}; (build of {n0} + add) / full build: "
          f"{(t_small + t_add) / t_full:.3f}")
    print(f"{'':24s} {'grown (' + str(n0) + '+' + str(a.add) + ')':>16s} {'full (' + str(n) + ')':>14s}")
    for k in ("energy_ratio", "harmonic_ratio", "geodesic_ratio_mean", "fit_mean", "fem_elements", "facets"):
        print(f"{k:24s} {g[k]:16.4f} {f[k]:14.4f}" if isinstance(g[k], float) else f"{k:24s} {g[k]:16} {f[k]:14}")
    rel = g["energy_ratio"] / f["energy_ratio"] - 1
    print(f"Phi / barycentric, grown against full: {100 * rel:+.2f}%")
    print(f"stage seconds of the add: {rec['seconds']:.1f} in all; full build: {f['stage_seconds']}")
    if a.json:
        Path(a.json).write_text(json.dumps({"times": times, "grown": g, "full": f, "held_out": [p.name for p in later],
                                            "energy_ratio_rel": rel}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
