"""Every speed figure the project claims, in one run, as one table with the machine it ran on.

Runs: generator forward (bench_generators.py), projection and geodesics (timed here on
procedural chairs with the default configs), Phi (nodal, default config) and a build end to
end (8 procedural chairs, ``SpaceConfig.quick()``), deformation steps/s against scipy
(bench_deform.py), explorer latency (bench_explorer.py). Prints the table and writes it, with
the scripts' full output, to --out (default docs/benchmarks.md). About 10 minutes on 2 cores.

    python benchmarks/run_all.py [--out docs/benchmarks.md]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent


def run(script: str, *args: str) -> str:
    r = subprocess.run([sys.executable, str(HERE / script), *args], capture_output=True, text=True, check=True)
    return r.stdout


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} ({torch.get_num_threads()} threads), "
            f"Python {platform.python_version()}, {platform.system()}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=HERE.parent / "docs" / "benchmarks.md")
    a = ap.parse_args()
    torch.set_num_threads(2)
    from shapespace.generators import load_generator
    from shapespace.landmarks.geodesics import optimize_geodesics
    from shapespace.landmarks.projection import project
    from shapespace.mapping.phi import fit_phi
    from shapespace.meshes import from_arrays
    from shapespace.shapes import generate_family
    from shapespace.space import Space, SpaceConfig

    rows: list[tuple[str, str, str]] = []
    logs: dict[str, str] = {}

    out = run("bench_generators.py")
    logs["bench_generators.py"] = out
    for line in out.splitlines():
        m = re.match(r"(\S+(?: \S+)*?)\s+(\d+)\s+(\d+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)x", line)
        if m:
            rows.append((f"generator forward: {m.group(1)}", f"{m.group(4)} ms/shape (batch {m.group(3)})",
                         "bench_generators.py"))

    G = load_generator("chair")
    for p in G.parameters():
        p.requires_grad_(False)
    shapes = generate_family("chair", 8, 500)
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in shapes]
    t0 = time.time()
    res = project(G, [(m.vertices, m.faces) for m in meshes[:4]], progress=False)
    t_proj = (time.time() - t0) / 4
    rows.append(("projection (default config, 4 meshes batched)", f"{t_proj:.1f} s/mesh", "run_all.py"))
    z = res.latents
    t0 = time.time()
    optimize_geodesics(G, z[[0, 0, 1, 1, 2, 2, 3, 3]], z[[1, 2, 2, 3, 3, 0, 0, 1]], progress=False)
    rows.append(("geodesics (default config, 8 edges batched)", f"{(time.time() - t0) / 8:.1f} s/edge", "run_all.py"))

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        space = Space.build(meshes, G, Path(tmp) / "b.space", SpaceConfig.quick(), generator_id="chair", progress=False)
        rows.append(("build end to end (8 procedural chairs, SpaceConfig.quick())", f"{time.time() - t0:.0f} s",
                     "run_all.py"))
        st = space.manifest.seconds()
        rows.append(("  of which projection / geodesics / switch / phi / cache",
                     f"{st['projection']:.0f} / {st['geodesics']:.0f} / {st['switch']:.0f} / {st['phi']:.0f} / "
                     f"{st['cache']:.0f} s", "run_all.py"))
        from shapespace.mapping.fem import FEMConfig, triangulate

        fem = triangulate(space.positions, space.triangles, FEMConfig())
        t0 = time.time()
        r = fit_phi(G, fem, space.positions, space.triangles, space.latents, space.edge_nodes, progress=False)
        rows.append((f"Phi, nodal default (FEM {len(fem.elements)} elements, {fem.n_nodes} nodes)",
                     f"{r.seconds:.0f} s", "run_all.py"))

    out = run("bench_deform.py")
    logs["bench_deform.py"] = out
    for line in out.splitlines():
        if line.startswith("scipy RBFInterpolator"):
            rows.append(("deformation: scipy RBFInterpolator (baseline)", line.split(":")[1].split("(")[0].strip(),
                         "bench_deform.py"))
        m = re.match(r"(.+?)\s{2,}([\d.]+)\s+([\d.]+)\s+([\d.e+-]+)\s+([\d.e+-]+)$", line)
        if m:
            rows.append((f"deformation: {m.group(1).strip()}", f"{m.group(2)} steps/s = {m.group(3)}x scipy, "
                                                             f"max error {m.group(4)}", "bench_deform.py"))
        if line.startswith("default flow on"):
            rows.append(("deformation: " + line.split(":")[0], line.split(":")[1].strip(), "bench_deform.py"))

    with tempfile.TemporaryDirectory() as tmp:
        js = Path(tmp) / "e.json"
        out = run("bench_explorer.py", "--json", str(js), "--space", str(Path(tmp) / "e.space"))
        logs["bench_explorer.py"] = out
        e = json.loads(js.read_text())
    d, L = e["drag"], e["load"]
    rows.append((f"explorer: pointer move -> vertices drawn ({max(e['vertices'])}-vertex mesh, browser)",
                 f"median {d['median_ms']:.1f} ms, p90 {d['p90_ms']:.1f} ms", "bench_explorer.py"))
    rows.append(("explorer: playback of precomputed frames", f"{e['playback_fps']:.1f} frames/s", "bench_explorer.py"))
    rows.append((f"explorer: load, {L['clients']} clients x {L['moves_each']} moves", f"{L['errors']} errors, median "
                 f"{L['median_ms']:.0f} ms, {L['moves_per_s']:.0f} moves/s", "bench_explorer.py"))

    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    width = max(len(r[0]) for r in rows)
    print(f"# benchmarks, {when}\n# machine: {machine()}")
    for name, val, src in rows:
        print(f"{name:<{width}}  {val}  [{src}]")
    md = ["# Benchmarks", "", f"The latest run of `python benchmarks/run_all.py` ({when}).", "",
          f"Machine: {machine()}.", "", "| figure | value | from |", "|---|---|---|"]
    md += [f"| {n.strip()} | {v} | `{s}` |" for n, v, s in rows]
    md += ["", "## Full output of the scripts", ""]
    for k, v in logs.items():
        md += [f"### {k}", "", "```", v.strip(), "```", ""]
    a.out.write_text("\n".join(md))


if __name__ == "__main__":
    main()
