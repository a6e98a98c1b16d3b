"""Where an adversarial training run stands, from its training state (``OUT.train.pt``).

Prints the discriminator and generator losses averaged over windows of the loss log (a D loss
pinned at its chance value, 2 ln 2 for the non-saturating loss and 1.0 for hinge, means the
discriminator tells nothing apart), and, for the current G and its EMA copy, how much the
samples differ from one another (mean over points of the per-point std across 16 samples, a
fraction of the shapes' own spread; near 0: every latent gives the same shape). With
``--images`` it renders 8 samples of the EMA copy (colored by template index).

    python scripts/gan_progress.py runs/chair_gan_ft.pt.train.pt [--windows 10] [--images out.png]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from shapespace.generators.train import config_from_json, make_generator
from shapespace.render import default_camera, image_grid, render_points, save_png, template_colors


def diversity(G) -> tuple[float, float]:
    """(between-sample std, within-shape spread) of 16 prior samples, means over points/axes."""
    G.eval()
    with torch.no_grad():
        pts = G(G.sample_latent(16, seed=0)).numpy()
    return float(pts.std(0).mean()), float(pts.std(1).mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("state")
    ap.add_argument("--windows", type=int, default=10)
    ap.add_argument("--images")
    a = ap.parse_args()
    st = torch.load(a.state, map_location="cpu", weights_only=True)
    cfg = config_from_json(st["config"], a.state)
    h = st["history"].numpy()  # step, total, D loss, G loss
    print(f"# {a.state}: step {st['step']}, {cfg.gan_loss} loss, {cfg.discriminator} discriminator, "
          f"R1 {cfg.r1_gamma:g}, EMA {cfg.ema_decay:g}, init_from {cfg.init_from or '-'}\n")
    print("| steps | D loss | G loss |\n|---|---|---|")
    for chunk in np.array_split(np.arange(len(h)), min(a.windows, len(h))):
        print(f"| {int(h[chunk[0], 0])}-{int(h[chunk[-1], 0])} | {h[chunk, 2].mean():.4f} | {h[chunk, 3].mean():.4f} |")
    models = {"G": "G"} | ({"G_ema": "EMA"} if "G_ema" in st else {})
    for key, name in models.items():
        G = make_generator(cfg)
        G.load_state_dict(st[key])
        between, within = diversity(G)
        print(f"\n{name}: samples differ by {between:.4f} per point (shapes' own spread {within:.4f}; "
              f"ratio {between / max(within, 1e-12):.3f})")
    if a.images:
        G.eval()
        with torch.no_grad():
            pts = G(G.sample_latent(8, seed=0)).numpy()
        cols = template_colors(G.template.numpy())
        cam = default_camera("chair")
        save_png(a.images, image_grid([render_points(p, camera=cam, colors=cols, size=(200, 200)) for p in pts], 4))
        print(f"samples: {a.images}")


if __name__ == "__main__":
    main()
