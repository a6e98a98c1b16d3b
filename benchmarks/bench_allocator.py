"""glibc's allocator with and without ``shapespace.runtime.keep_freed_memory``.

Runs one geodesic optimisation of the shipped chair generator (``--edges`` edges, 8 nodes,
``--steps`` Adam steps, 256-point template subsets decoded exactly, 2 threads) in two fresh
processes, without and with the setting, and prints wall time, user and system CPU time and
minor page faults of each, and the speed-up. Without the setting glibc returns every freed
buffer over its 32 MB mmap ceiling to the kernel, which maps and zeroes it again on the next
step (system time).

    python benchmarks/bench_allocator.py [--edges 8] [--steps 20]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import torch
if sys.argv[1] == "1":
    from shapespace.runtime import keep_freed_memory
    assert keep_freed_memory()
from shapespace.generators import load_generator
from shapespace.landmarks.geodesics import GeodesicConfig, optimize_geodesics
torch.set_num_threads(2)
edges, steps = int(sys.argv[2]), int(sys.argv[3])
G = load_generator("chair")
for p in G.parameters():
    p.requires_grad_(False)
z = G.sample_latent(2 * edges, seed=3)
cfg = GeodesicConfig(iterations=steps, init_nodes=8, max_nodes=8, subdivide_every=10**6)
r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
optimize_geodesics(G, z[:edges], z[edges:], cfg, progress=False)
r1 = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"wall": time.perf_counter() - t0, "user": r1.ru_utime - r0.ru_utime,
                  "sys": r1.ru_stime - r0.ru_stime, "faults": r1.ru_minflt - r0.ru_minflt}))
"""


def run(keep: bool, edges: int, steps: int) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, "1" if keep else "0", str(edges), str(steps)],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--edges", type=int, default=8)
    ap.add_argument("--steps", type=int, default=20)
    a = ap.parse_args()
    rows = {"glibc default": run(False, a.edges, a.steps), "keep_freed_memory": run(True, a.edges, a.steps)}
    print(f"# geodesic optimisation: {a.edges} edges, 8 nodes, {a.steps} steps, 2 threads")
    print("| allocator | wall s | user s | system s | minor faults |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['wall']:.1f} | {r['user']:.1f} | {r['sys']:.1f} | {r['faults']} |")
    base, new = rows["glibc default"], rows["keep_freed_memory"]
    print(f"speed-up: {base['wall'] / new['wall']:.2f}x wall, system time {base['sys']:.1f} -> {new['sys']:.1f} s")


if __name__ == "__main__":
    main()
