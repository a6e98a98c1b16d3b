"""Generator forward speed on this machine: the shipped default architecture (StyleSphere)
against the SP-GAN architecture as the baseline, measured in the same run, on --device (CUDA
timings synchronise the device around each timed loop).

    python benchmarks/bench_generators.py [--threads 2] [--batch 64] [--device cuda]
"""

from __future__ import annotations

import argparse
import platform
import time

import torch

from shapespace.generators import SPGANConfig, SPGANGenerator, StyleSphereGenerator, available_defaults, load_generator
from shapespace.runtime import keep_freed_memory


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def ms_per_shape(g, batch: int, repeats: int, grad: bool = False, subset: int = 0) -> float:
    z = g.sample_latent(batch, seed=0)  # on the generator's device
    if grad:
        z.requires_grad_(True)
    kw = {"template_idx": torch.randperm(g.n_points)[:subset].to(g.device)} if subset else {}
    ctx = torch.enable_grad() if grad else torch.no_grad()
    with ctx:
        y = g(z, **kw)  # warm-up
        if grad:
            y.square().sum().backward()
        sync(g.device)
        t = time.perf_counter()
        for _ in range(repeats):
            y = g(z, **kw)
            if grad:
                y.square().sum().backward()
        sync(g.device)
        dt = time.perf_counter() - t
    return 1000 * dt / (repeats * batch)


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)} (cuda)"
    return f"{platform.processor() or platform.machine()} (cpu)"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--spgan-batch", type=int, default=4, help="batch of the SP-GAN baseline (slow on a CPU)")
    ap.add_argument("--spgan-repeats", type=int, default=1)
    ap.add_argument("--spgan-points", type=int, default=2048, help="template points of the SP-GAN baseline")
    ap.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    a = ap.parse_args()
    keep_freed_memory()  # as the CLI does: freed activations are reused, not mapped anew each step
    torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    default = load_generator("chair") if "chair" in available_defaults() else StyleSphereGenerator()
    default = default.to(dev)
    spgan = SPGANGenerator(SPGANConfig(n_points=a.spgan_points)).eval().to(dev)
    for p in list(default.parameters()) + list(spgan.parameters()):
        p.requires_grad_(False)  # as in projection, geodesics and Phi: gradients w.r.t. z only
    enc = getattr(default, "encoder", None)
    n_default = sum(p.numel() for p in default.parameters()) - (sum(p.numel() for p in enc.parameters()) if enc else 0)
    rows = []
    base = ms_per_shape(spgan, a.spgan_batch, a.spgan_repeats)
    for name, g, b, sub in [("stylesphere (default)", default.eval(), a.batch, 0),
                            ("stylesphere, 512 points", default.eval(), a.batch, 512),
                            ("spgan (baseline)", spgan, a.spgan_batch, 0)]:
        fwd = base if g is spgan else ms_per_shape(g, b, a.repeats, subset=sub)
        bwd = ms_per_shape(g, b, a.spgan_repeats if g is spgan else a.repeats, grad=True, subset=sub)
        n = sum(p.numel() for p in g.parameters()) if g is spgan else n_default
        rows.append((name, n, b, fwd, bwd))
    print(f"# generator forward, {device_name(dev)}, torch {torch.__version__}, {a.threads} threads")
    print(f"{'generator':24s} {'params':>9s} {'batch':>5s} {'fwd ms/shape':>13s} {'fwd+bwd ms/shape':>17s} {'speed-up':>9s}")
    for name, n, b, f, fb in rows:
        print(f"{name:24s} {n:9d} {b:5d} {f:13.2f} {fb:17.2f} {base / f:8.1f}x")
    print(f"batch of {a.batch} with the default: {rows[0][3] * a.batch:.0f} ms forward on {dev}")


if __name__ == "__main__":
    main()
