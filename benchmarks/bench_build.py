"""A whole build, timed: this checkout against another commit's code on the same meshes.

Runs ``shapespace build`` from scratch in a fresh process for this checkout ("new") and, unless
``--no-baseline``, for the code of ``--baseline REF`` (checked out once into a git worktree
under ``--out``, run with the same interpreter and packages), one after the other, never at
once. For each it prints the seconds of every stage (from the space's manifest), the wall
clock of the whole process, its peak resident memory (``wait4``'s ru_maxrss), and the quality
figures a user would notice: projection fit (mean, max; Chamfer / bounding-box diagonal),
geodesic / straight energy (mean, max over the Delaunay edges), Phi / barycentric and Phi /
harmonic energies; then the ratios new / baseline.

    python benchmarks/bench_build.py ../shared/data/real/chairs --forward +x
    python benchmarks/bench_build.py ../shared/data/real/chairs --forward +x --limit 8
    python benchmarks/bench_build.py chairs/ --quick --no-baseline
    python benchmarks/bench_build.py ../shared/data/real/chairs --forward +x --baseline-json runs/b22.json

``--landmarks 8,22,50,100`` measures cost against size instead: MESHES is a ``select`` output
(its ``meshes/`` folder, in selection order, so each size holds the smaller ones), each size is
built from scratch in a fresh process (alone, one after the other), and the printout gives per
stage wall seconds, CPU seconds and the peak resident memory after it, the quality figures, the
FEM's size (elements, free nodes of the smallest facet), whether Phi stopped by its own test at
both levels, and each stage's growth exponent (least squares of log seconds on log n) beside
n log n's over the same sizes.

    python benchmarks/bench_build.py runs/paper_scale/chairs100.select --landmarks 8,22,50,100

``--baseline-json`` takes the baseline column from an earlier run's ``--json`` (same meshes and
options, this machine) instead of building it again: the baseline's code does not change, and
its 22-chair build takes 40 minutes. The printout names the file and when it was written.

Take timings alone on the machine: two heavy jobs on two cores run 2-3x slower each.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from shapespace.space import space_dir

ROOT = Path(__file__).resolve().parents[1]
#: main before issue 24 (exact subsets at full cost, Adam geodesics, one joint Phi problem)
DEFAULT_BASELINE = "2921899"
STAGES = ("meshes", "projection", "distances", "embedding", "geodesics", "switch", "fem", "phi", "cache")


def _worktree(ref: str, where: Path) -> Path:
    """The source tree of ``ref`` (a git worktree, made once)."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", ref], check=True, capture_output=True,
                         text=True).stdout.strip()
    tree = where / f"baseline-{sha}"
    if not (tree / "src" / "shapespace").is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--force", "--detach", str(tree), sha], check=True,
                       capture_output=True)
    return tree


def _inputs(folder: Path, limit: int, where: Path) -> Path:
    """``folder`` itself, or a folder of links to its first ``limit`` mesh files (sorted)."""
    if limit <= 0:
        return folder
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".obj", ".ply", ".off", ".stl", ".glb"))
    sub = where / f"first{limit}"
    shutil.rmtree(sub, ignore_errors=True)
    sub.mkdir(parents=True)
    for p in files[:limit]:
        (sub / p.name).symlink_to(p.resolve())
    return sub


def run_build(src: Path, meshes: Path, out: Path, extra: list[str]) -> dict:
    """One fresh ``shapespace build`` with the package at ``src``: seconds, peak RSS, manifest."""
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, "-m", "shapespace", "build", str(meshes), "--out", str(out), *extra]
    t = time.perf_counter()
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
        if os.waitstatus_to_exitcode(status) != 0:
            log.seek(0)
            sys.exit(f"bench_build: the build with {src} failed:\n{log.read().decode(errors='replace')[-3000:]}")
    man = space_dir(out).read_manifest()  # typed: an older version's manifest reads the same way
    return {"wall": wall, "rss_mb": usage.ru_maxrss / 1024, "cpu": usage.ru_utime + usage.ru_stime, "manifest": man}


def figures(r: dict) -> dict:
    m = r["manifest"]
    s, st = m.summary, m.stages
    nan = float("nan")
    out = {f"{k} s": float(st[k].seconds if k in st and st[k].seconds is not None else nan) for k in STAGES}
    out["total of stages s"] = sum(v for k, v in out.items() if v == v)
    out["wall clock s"] = r["wall"]
    out["peak RSS MB"] = r["rss_mb"]
    # the process's peak after each stage (recorded since issue 24): where it rises is the stage
    # that sets the build's memory
    for k in STAGES:
        if k in st and st[k].peak_rss_mb is not None:
            out[f"RSS after {k} MB"] = float(st[k].peak_rss_mb)
    p, g, c = s.projection, s.geodesics, s.cache
    out["projection fit mean"] = p.fit_mean if p else nan
    out["projection fit max"] = p.fit_max if p else nan
    out["geodesic/straight mean"] = g.ratio_mean if g else nan
    out["geodesic/straight max"] = g.ratio_max if g else nan
    out["Phi/barycentric"] = c.energy_ratio if c else nan
    out["Phi/harmonic"] = c.energy / c.harmonic_energy if c and c.harmonic_energy else nan
    return out


def _prefix(select_dir: Path, n: int, where: Path) -> Path:
    """A folder ``where/n<n>/meshes`` of links to the first ``n`` meshes of a ``select`` output
    (its files are named by rank); the build follows the links to the selection's latents."""
    src = select_dir / "meshes" if (select_dir / "meshes").is_dir() else select_dir
    files = sorted(p for p in src.iterdir() if p.suffix.lower() in (".obj", ".ply", ".off", ".stl", ".glb"))
    if len(files) < n:
        sys.exit(f"bench_build: {src}: {len(files)} meshes, fewer than {n}")
    sub = where / f"n{n}" / "meshes"
    shutil.rmtree(sub.parent, ignore_errors=True)
    sub.mkdir(parents=True)
    for p in files[:n]:
        (sub / p.name).symlink_to(p.resolve())
    return sub


def exponent(ns: list[int], ys: list[float]) -> float:
    """The least-squares slope of log y on log n."""
    import numpy as np

    x, y = np.log(np.asarray(ns, float)), np.log(np.maximum(np.asarray(ys, float), 1e-9))
    return float(np.polyfit(x, y, 1)[0])


def scale_figures(r: dict) -> dict:
    """``figures`` plus the CPU seconds of every stage, the FEM's size and Phi's stopping."""
    out = figures(r)
    m = r["manifest"]
    st, s, nan = m.stages, m.summary, float("nan")
    for k in STAGES:
        if k in st and st[k].cpu_seconds is not None:
            out[f"{k} CPU s"] = float(st[k].cpu_seconds)
    out["CPU s"] = r["cpu"]
    fem = s.fem
    out["FEM elements"] = float(fem.elements) if fem else nan
    out["FEM nodes"] = float(fem.nodes) if fem else nan
    out["smallest facet's free nodes"] = float(fem.min_facet_free_nodes) if fem and fem.min_facet_free_nodes is not None \
        else nan
    for lv in s.phi.levels if s.phi else ():
        out[f"Phi {lv.level} converged"] = float(lv.stopped == "converged")
        out[f"Phi {lv.level} iterations"] = float(lv.iterations)
    out["edges"] = float(s.geodesics.edges) if s.geodesics else nan
    return out


def _paper_scale_build(folder: Path, select_dir: Path, n: int) -> dict | None:
    """The build of ``benchmarks/paper_scale.py`` (its record in ``folder/steps.json``: wall, CPU
    seconds and peak RSS of the build process, alone) whose landmarks are the first ``n`` of
    ``select_dir``, if it made one: the same measurement, not run twice."""
    steps = json.loads((folder / "steps.json").read_text()) if (folder / "steps.json").exists() else {}
    want = Path(select_dir).resolve() / "meshes"
    for key, r in steps.items():
        cmd = r.get("command", [])
        if not key.endswith("/build") or not cmd or Path(cmd[1]).resolve() != want:
            continue
        man = space_dir(Path(cmd[cmd.index("--out") + 1])).read_manifest()
        if len(man.landmarks) == n and set(man.stages) >= set(STAGES):
            return {"wall": r["wall_s"], "rss_mb": r["peak_mb"], "cpu": r["cpu_s"], "manifest": man}
    return None


def run_scaling(args) -> None:
    sizes = sorted({int(x) for x in args.landmarks.split(",")})
    if not sizes or sizes[0] < 4:
        sys.exit("bench_build: --landmarks: sizes of at least 4, comma-separated")
    extra = ["--generator", args.generator, "--threads", str(args.threads)] + (["--quick"] if args.quick else [])
    res = {}
    for n in sizes:
        rec = args.out / f"n{n}.json"  # a finished size is kept: a killed run resumes with the next
        reused = _paper_scale_build(args.reuse, args.meshes, n) if args.reuse and not args.quick else None
        if reused is not None:
            print(f"{n} landmarks: the build recorded in {args.reuse}", flush=True)
            res[n] = scale_figures(reused)
            continue
        if rec.exists():
            res[n] = json.loads(rec.read_text())
            print(f"{n} landmarks: measured before ({rec})", flush=True)
            continue
        meshes = _prefix(args.meshes.resolve(), n, args.out)
        print(f"building {n} landmarks ...", flush=True)
        res[n] = scale_figures(run_build(ROOT / "src", meshes, args.out / f"n{n}" / "space.space", extra))
        rec.write_text(json.dumps(res[n]))
        print(f"  {res[n]['wall clock s']:.1f} s wall, peak {res[n]['peak RSS MB']:.0f} MB", flush=True)
    import torch

    a = torch.randn(2048, 2048)
    torch.mm(a, a)
    t = time.perf_counter()
    for _ in range(4):
        torch.mm(a, a)
    gflops = 4 * 2 * 2048**3 / (time.perf_counter() - t) / 1e9
    print(f"\n{time.strftime('%Y-%m-%d')}: {args.meshes} (first n in selection order), generator {args.generator}, "
          f"{args.threads} threads, torch matmul {gflops:.0f} GFLOP/s" + (", --quick" if args.quick else ""))
    print("| figure | " + " | ".join(f"n={n}" for n in sizes) + " | growth exponent |")
    print("|---|" + "---|" * (len(sizes) + 1))
    nlogn = exponent(sizes, [n * math.log(n) for n in sizes])
    for key in res[sizes[-1]]:
        vals = [res[n].get(key, float("nan")) for n in sizes]
        timed = key.endswith(" s") and len(sizes) > 1 and all(v == v and v > 0 for v in vals)
        fmt = (lambda v: f"{v:.1f}") if key.endswith(" s") or key.endswith("MB") else (lambda v: f"{v:.4g}")
        print(f"| {key} | " + " | ".join(fmt(v) if v == v else "-" for v in vals)
              + (f" | {exponent(sizes, vals):.2f} |" if timed else " | |"))
    print(f"(n log n over these sizes grows with exponent {nlogn:.2f})")
    if args.json:
        args.json.write_text(json.dumps({"sizes": sizes, "figures": {str(n): res[n] for n in sizes},
                                         "gflops": gflops, "nlogn_exponent": nlogn}, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("meshes", type=Path, help="a folder of landmark meshes")
    ap.add_argument("--forward", default="-z")
    ap.add_argument("--generator", default="chair")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--limit", type=int, default=0, help="only the first N meshes (sorted by name)")
    ap.add_argument("--quick", action="store_true", help="the --quick preset")
    ap.add_argument("--baseline", default=DEFAULT_BASELINE, help=f"commit to compare with (default {DEFAULT_BASELINE})")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--baseline-json", type=Path, help="the baseline figures of an earlier run's --json")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_build")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--landmarks", help="cost against size: comma-separated landmark counts (MESHES: a select output)")
    ap.add_argument("--reuse", type=Path, help="--landmarks: take a size's figures from the build of this "
                                                "paper_scale.py folder (same selection, defaults) where it made one")
    args = ap.parse_args()
    if not args.meshes.is_dir():
        sys.exit(f"bench_build: {args.meshes}: not a folder of meshes")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.landmarks:
        run_scaling(args)
        return
    meshes = _inputs(args.meshes.resolve(), args.limit, args.out)
    extra = ["--forward", args.forward, "--generator", args.generator, "--threads", str(args.threads)]
    extra += ["--quick"] if args.quick else []
    runs = {"new": ROOT / "src"}
    res, reused = {}, None
    if args.baseline_json:
        old = json.loads(args.baseline_json.read_text())
        if "baseline" not in old.get("figures", {}):
            sys.exit(f"bench_build: {args.baseline_json}: no baseline figures in it")
        if int(old.get("meshes", -1)) != len(list(meshes.iterdir())):
            sys.exit(f"bench_build: {args.baseline_json}: measured on {old.get('meshes')} meshes, not these")
        reused = (args.baseline_json, time.strftime("%Y-%m-%d %H:%M", time.localtime(args.baseline_json.stat().st_mtime)))
    elif not args.no_baseline:
        runs["baseline"] = _worktree(args.baseline, args.out) / "src"
    for name, src in runs.items():
        print(f"building with {name} ({src}) ...", flush=True)
        res[name] = figures(run_build(src, meshes, args.out / f"{name}.space", extra))
    if reused:
        res["baseline"] = old["figures"]["baseline"]
    n = len(list(meshes.iterdir()))
    print(f"\n{n} meshes from {args.meshes}, generator {args.generator}, {args.threads} threads"
          + (", --quick" if args.quick else "") + (f"; baseline {args.baseline}" if "baseline" in res else "")
          + (f" (its figures from {reused[0]}, written {reused[1]})" if reused else ""))
    cols = list(res)
    print("| figure | " + " | ".join(cols) + (" | new / baseline |" if "baseline" in res else " |"))
    print("|---|" + "---|" * (len(cols) + ("baseline" in res)))
    for key in res["new"]:
        vals = [res[c].get(key, float("nan")) for c in cols]
        fmt = (lambda v: f"{v:.1f}") if key.endswith(" s") or key.endswith("MB") else (lambda v: f"{v:.4f}")
        row = f"| {key} | " + " | ".join(fmt(v) if v == v else "-" for v in vals)
        if "baseline" in res:
            b = res["baseline"].get(key, float("nan"))
            row += f" | {vals[0] / b:.3f}" if b and b == b else " | -"
        print(row + " |")
    if args.json:
        args.json.write_text(json.dumps({"meshes": n, "args": vars(args) | {"meshes": str(args.meshes),
                                         "out": str(args.out), "json": str(args.json)}, "figures": res}, indent=1,
                                        default=str))


if __name__ == "__main__":
    main()
