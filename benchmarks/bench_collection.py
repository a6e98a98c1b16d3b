"""``select`` at scale: a synthetic collection of procedural chairs on disk (a nested tree of
folders), 50 landmarks selected end to end, with each projection path.

Prints, per path: seconds per mesh, total seconds, the driver's peak memory, and the
extrapolation to 50,000 meshes on a cluster from the measured per-mesh cost. Paths: the
amortised projection (the default of ``select``: encoder + refinement steps), the same on Ray
with 2 local workers (``--ray local``), and the full projection, timed on a sample of the
collection only (all of it would take hours: that is the point). Goal on this 2-core machine:
the 2,000-mesh selection in under 15 minutes with the amortised path.

Each measured run starts from an empty output folder; finished runs are kept in
--out/results.json, so a killed benchmark continues with the next run. Run it alone.

    python benchmarks/bench_collection.py [--n 2000] [--landmarks 50] [--out runs/bench_collection]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from shapespace.generators import load_generator
from shapespace.landmarks.collection import find_meshes
from shapespace.landmarks.projection import ProjectionConfig, project
from shapespace.meshes import load_meshes
from shapespace.shapes import export_family
from shapespace.store.atomic import write_json

PER_FOLDER = 100
#: the CLI, then its own peak resident memory (KiB) as the last line of stderr
PEAK = ("import resource, sys; from shapespace.cli import main; rc = main(sys.argv[1:]); "
        "print('PEAK_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); sys.exit(rc)")


def write_collection(root: Path, n: int) -> list[Path]:
    """n procedural chairs in folders of 100 (``part_XX/chair_NNNN.obj``), reused if present."""
    for i in range((n + PER_FOLDER - 1) // PER_FOLDER):
        d = root / f"part_{i:02d}"
        k = min(PER_FOLDER, n - i * PER_FOLDER)
        if not (d.is_dir() and len(list(d.glob("*.obj"))) == k):
            export_family("chair", k, 1000 + i, d)
    return find_meshes(root)


def run_select(root: Path, out: Path, landmarks: int, extra: list[str], env: dict | None = None) -> dict:
    """One ``shapespace select`` from scratch in a child process: wall time and the peak RSS of
    that process (with Ray: the driver's; the workers are separate processes)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-c", PEAK, "select", str(root), "--start", "part_00/chair_0000.obj",
           "--n", str(landmarks), "--k", "200", "--out", str(out), *extra]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})})
    sec = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"select failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    peak = int(r.stderr.rsplit("PEAK_KB ", 1)[1].split()[0]) / 1024
    sel = json.loads((out / "selection.json").read_text())
    return {"seconds": sec, "peak_mib": peak, "selected": len(sel["selected"]), "stdout": r.stdout.strip()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--landmarks", type=int, default=50)
    ap.add_argument("--full-sample", type=int, default=4, help="meshes the full projection is timed on")
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--out", default="runs/bench_collection")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res_path = out / "results.json"
    res = json.loads(res_path.read_text()) if res_path.exists() else {}
    if res.get("n") != args.n:
        res = {"n": args.n}
    t0 = time.perf_counter()
    files = write_collection(out / "collection", args.n)
    print(f"collection: {len(files)} meshes in {out / 'collection'} ({time.perf_counter() - t0:.0f} s to write or "
          f"find)", flush=True)
    runs = {"amortised": ("amortised", [], None)}
    if not args.no_ray:
        runs["amortised on Ray, 2 local workers"] = ("ray", ["--ray", "local"], {"SHAPESPACE_RAY_CPUS": "2"})
    for name, (slug, extra, env) in runs.items():
        if name not in res:
            r = run_select(out / "collection", out / slug, args.landmarks, extra, env)
            res[name] = {**r, "seconds_per_mesh": r["seconds"] / len(files)}
            write_json(res_path, res)
        r = res[name]
        print(f"  {name}: {r['seconds']:.0f} s ({r['seconds_per_mesh'] * 1000:.0f} ms/mesh), peak {r['peak_mib']:.0f} "
              f"MiB; {r['stdout'].splitlines()[0]}", flush=True)
    if "full" not in res:
        G = load_generator("chair")
        for p in G.parameters():
            p.requires_grad_(False)
        sample = [(m.vertices, m.faces) for m in load_meshes(files[: args.full_sample])]
        t = time.perf_counter()
        project(G, sample, ProjectionConfig(), progress=True)
        res["full"] = {"seconds_per_mesh": (time.perf_counter() - t) / len(sample), "sample": len(sample)}
        write_json(res_path, res)
    full = res["full"]["seconds_per_mesh"]
    print(f"  full projection: {full:.1f} s/mesh on a sample of {res['full']['sample']} (the whole collection: "
          f"{full * len(files) / 3600:.1f} h)", flush=True)

    cores = os.cpu_count() or 1
    print(f"\n| path | s / mesh | {len(files)} meshes | peak memory (driver) | 50,000 meshes, 1 / 10 / 50 machines of {cores} "
          f"cores |")
    print("|---|---|---|---|---|")
    for name in runs:
        r = res[name]
        ext = " / ".join(_hours(r["seconds_per_mesh"] * 50_000 / m) for m in (1, 10, 50))
        print(f"| {name} | {r['seconds_per_mesh']:.3f} | {r['seconds'] / 60:.1f} min | {r['peak_mib']:.0f} MiB | {ext} |")
    ext = " / ".join(_hours(full * 50_000 / m) for m in (1, 10, 50))
    print(f"| full projection | {full:.2f} | {full * len(files) / 60:.0f} min (extrapolated) | - | {ext} |")
    a = res["amortised"]
    print(f"\namortised vs full, per mesh: {full / a['seconds_per_mesh']:.0f}x faster (end to end, reading and "
          f"distances included)")
    print(f"goal (2,000 meshes under 15 min, amortised): {'met' if a['seconds'] < 900 else 'not met'} "
          f"({a['seconds'] / 60:.1f} min for {len(files)})")
    print("(the extrapolation assumes per-mesh work dominates; the (M, M) distance matrix of select grows as M^2: "
          "50,000 meshes need a kNN retrieval instead of the dense matrix)")


def _hours(sec: float) -> str:
    return f"{sec / 3600:.1f} h" if sec >= 3600 else f"{sec / 60:.0f} min"


if __name__ == "__main__":
    main()
