"""Switch points for every edge of the 22-real-chair landmark graph.

Needs the partial .space of benchmarks/landmarks_real_chairs.py (default runs/landmarks_chairs.space);
the flow is the space's (its config's ``flow``).
Prints the time, the distribution of t* and how much the switch at t* saves against t = 0.5;
writes the results (t_star, d_star, d_half, remapped polylines) to STAGE/switch_points.npz.

    python benchmarks/switch_points_real_chairs.py [--stage runs/landmarks_chairs.space]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from shapespace.deform.switching import SwitchConfig, switch_points
from shapespace.generators import load_generator
from shapespace.meshes import load_meshes
from shapespace.space import space_dir
from shapespace.store.atomic import write_npz

REAL_CHAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "chairs"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--stage", type=Path, default=Path("runs/landmarks_chairs.space"))
    a = ap.parse_args()
    store = space_dir(a.stage)
    man = store.read_manifest()
    st = store.arrays("geodesics")
    meshes = load_meshes(REAL_CHAIRS, forward="+x")
    assert [m.name for m in meshes] == man.names
    flow = man.space_config().flow
    G = load_generator("chair")
    cfg = SwitchConfig()
    t0 = time.time()
    res = switch_points(meshes, st["edges"], torch.from_numpy(st["nodes"]), G, cfg, flow)
    dt = time.time() - t0
    write_npz(a.stage / "switch_points.npz", edges=st["edges"], **res)
    t, ds, dh = res["t_star"], res["d_star"], res["d_half"]
    print(f"# switch points: {len(t)} edges of the 22-chair graph, {cfg.steps} flow steps per edge, "
          f"{cfg.samples} samples per mesh, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"time {dt:.0f} s ({dt / len(t):.1f} s per edge)")
    print(f"t*: mean {t.mean():.3f}, min {t.min():.3f}, max {t.max():.3f}; at the range ends "
          f"(0.35 or 0.65): {int(((t <= 0.351) | (t >= 0.649)).sum())} edges; exactly 0.5: {int((np.abs(t - 0.5) < 1e-9).sum())}")
    print(f"Chamfer between the two deforming meshes at t* / at t = 0.5: mean {np.mean(ds / dh):.3f}, "
          f"min {np.min(ds / dh):.3f}")


if __name__ == "__main__":
    main()
