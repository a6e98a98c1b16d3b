"""Template-subset decoding of the shipped chair generators: exact, what it costs, and what the
old subset-normalized decoding got wrong.

Both the default ``chair`` (pointwise StyleSphere: a subset costs its share of a decode) and
``chair-v1`` (the legacy variant shipped before 2026-12-18: a subset needs the full template's
point statistics) are measured, one after the other, in the same run.

``G(z, template_idx=idx)`` returns exactly ``G(z)[:, idx]`` (value and derivatives). Before, the
subset was decoded on its own (its normalization statistics and pooled feature taken over the
subset); that decoding is reproduced here as ``G._decode(z, G.template[idx])`` to measure its
error. Prints, for k template points of 2048:
- the mean distance between corresponding points of the old subset decoding and G(z)[:, idx],
  beside the mean distance between corresponding points of two different shapes;
- the relative error of the directional derivative d/dz G along random directions;
- the time of a forward+backward pass: full, exact subset, old subset (32 latents, 2 threads).

    python benchmarks/subset_decoding.py [--latents 32] [--generators chair,chair-v1]
"""

from __future__ import annotations

import argparse
import time

import torch

from shapespace.generators import load_generator
from shapespace.runtime import keep_freed_memory


def timed(fn, repeats: int = 3) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--latents", type=int, default=32)
    ap.add_argument("--generators", default="chair,chair-v1")
    args = ap.parse_args()
    keep_freed_memory()  # as the CLI does: freed activations are reused, not mapped anew each step
    torch.set_num_threads(2)
    for name in args.generators.split(","):
        measure(name, args.latents)


def measure(name: str, latents: int) -> None:
    G = load_generator(name)
    print(f"{name} (pointwise: {bool(getattr(G, 'decodes_pointwise', False))})")
    for p in G.parameters():
        p.requires_grad_(False)
    z = G.sample_latent(latents, seed=0)
    v = torch.randn(z.shape, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        full = G(z)
    between = float((full[0::2] - full[1::2]).norm(dim=-1).mean())
    print(f"mean distance between corresponding points of two different shapes: {between:.4f}")
    _, d_full = torch.func.jvp(lambda x: G(x), (z,), (v,))
    for k in (128, 256, 1024):
        idx = torch.randperm(G.n_points, generator=torch.Generator().manual_seed(k))[:k]
        with torch.no_grad():
            exact = G(z, template_idx=idx)
            old = G._decode(z, G.template[idx])
        err_exact = float((exact - full[:, idx]).norm(dim=-1).max())
        err_old = float((old - full[:, idx]).norm(dim=-1).mean())
        _, d_old = torch.func.jvp(lambda x: G._decode(x, G.template[idx]), (z,), (v,))
        _, d_ex = torch.func.jvp(lambda x: G(x, template_idx=idx), (z,), (v,))
        ref = d_full[:, idx]
        rel = lambda d: float((d - ref).norm() / ref.norm())  # noqa: E731
        zg = z.clone().requires_grad_(True)
        t_full = timed(lambda: G(zg).square().sum().backward())
        t_ex = timed(lambda: G(zg, template_idx=idx).square().sum().backward())
        t_old = timed(lambda: G._decode(zg, G.template[idx]).square().sum().backward())
        print(f"k={k:4d}: exact subset max error {err_exact:.1e}; old subset mean error {err_old:.4f} "
              f"({err_old / between:.2f} of the between-shape distance); directional derivative relative error "
              f"exact {rel(d_ex):.1e}, old {rel(d_old):.3f}; forward+backward of {latents} latents: full "
              f"{t_full:.3f} s, exact subset {t_ex:.3f} s ({t_ex / t_full:.2f}x), old subset {t_old:.3f} s")


if __name__ == "__main__":
    main()
