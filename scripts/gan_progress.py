"""Where an adversarial training run stands, from its training state (``OUT.train.pt``).

Prints the discriminator and generator losses averaged over windows of the loss log (a D loss
pinned at its chance value, 2 ln 2 for the non-saturating loss and 1.0 for hinge, means the
discriminator tells nothing apart), and, for the current G and its EMA copy, how much the
samples differ from one another (mean over points of the per-point std across 16 samples, a
fraction of the shapes' own spread; near 0: every latent gives the same shape). With
``--images`` it renders 8 samples of the EMA copy (colored by template index); with
``--curves`` it draws the loss curves (means over 20-step windows) as an SVG: D and G losses
in one panel (the chance line dashed), the Chamfer anchor's distance, when the run has one,
in a second.

    python scripts/gan_progress.py runs/chair_gan_ft.pt.train.pt [--windows 10] [--images out.png]
        [--curves out.svg]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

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


def _panel(series: dict[str, tuple[np.ndarray, np.ndarray, str]], top: float, title: str,
           ref: float | None = None, w: float = 640, h: float = 220) -> list[str]:
    """SVG elements of one panel of line plots; series: name -> (x, y, color)."""
    xs = np.concatenate([x for x, _, _ in series.values()])
    ys = np.concatenate([y for _, y, _ in series.values()] + ([np.array([ref])] if ref is not None else []))
    x0, x1 = float(xs.min()), float(max(xs.max(), xs.min() + 1))
    pad = 0.05 * float(np.ptp(ys) or 1.0)
    y0, y1 = float(ys.min()) - pad, float(ys.max()) + pad
    L, R, T, B = 60, 12, top + 24, top + h - 28

    def px(x, y):
        return L + (x - x0) / (x1 - x0) * (w - L - R), B - (y - y0) / (y1 - y0) * (B - T)

    out = [f'<text x="{L}" y="{top + 16}" font-size="13">{title}</text>',
           f'<rect x="{L}" y="{T}" width="{w - L - R}" height="{B - T}" fill="none" stroke="#999"/>']
    for v in (y0 + pad, y1 - pad):
        _, y = px(x0, v)
        out.append(f'<text x="{L - 4}" y="{y + 4:.1f}" font-size="10" text-anchor="end">{v:.4g}</text>')
    for v in (x0, x1):
        x, _ = px(v, y0)
        out.append(f'<text x="{x:.1f}" y="{B + 14}" font-size="10" text-anchor="middle">{int(v)}</text>')
    if ref is not None:
        _, y = px(x0, ref)
        out.append(f'<line x1="{L}" x2="{w - R}" y1="{y:.1f}" y2="{y:.1f}" stroke="#888" stroke-dasharray="4 3"/>')
    for k, (name, (x, y, color)) in enumerate(series.items()):
        pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in (px(u, v) for u, v in zip(x, y)))
        out.append(f'<polyline points="{pts}" fill="none" stroke="{color}" stroke-width="1.5"/>')
        out.append(f'<text x="{w - R - 8}" y="{T + 14 + 14 * k}" font-size="11" fill="{color}" '
                   f'text-anchor="end">{name}</text>')
    return out


def loss_curves_svg(h: np.ndarray, loss: str, window: int = 20) -> str:
    """An SVG of a GAN run's loss log h (steps, 4 or 5 columns), windowed means."""
    n = len(h) // window * window
    m = h[:n].reshape(-1, window, h.shape[1]).mean(1)
    chance = {"ns": 2 * math.log(2), "hinge": 2.0, "ls": 0.25}.get(loss)
    parts = _panel({"D loss": (m[:, 0], m[:, 2], "#c0392b"), "G loss": (m[:, 0], m[:, 3], "#2471a3")}, 0,
                   f"adversarial losses ({loss}; dashed: D at chance)", ref=chance)
    height = 230
    if h.shape[1] > 4:
        parts += _panel({"Chamfer G(E(x)) to x": (m[:, 0], m[:, 4], "#1e8449")}, 230, "the anchor's Chamfer distance")
        height = 460
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="640" height="{height}" font-family="sans-serif">'
            '<rect width="100%" height="100%" fill="white"/>' + "".join(parts) + "</svg>\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("state")
    ap.add_argument("--windows", type=int, default=10)
    ap.add_argument("--images")
    ap.add_argument("--curves")
    a = ap.parse_args()
    st = torch.load(a.state, map_location="cpu", weights_only=True)
    cfg = config_from_json(st["config"], a.state)
    h = st["history"].numpy()  # step, total, D loss, G loss(, anchor Chamfer)
    print(f"# {a.state}: step {st['step']}, {cfg.gan_loss} loss, {cfg.discriminator} discriminator, "
          f"R1 {cfg.r1_gamma:g}, EMA {cfg.ema_decay:g}, init_from {cfg.init_from or '-'}\n")
    anchor = h.shape[1] > 4
    print("| steps | D loss | G loss |" + (" anchor Chamfer |\n|---|---|---|---|" if anchor else "\n|---|---|---|"))
    for chunk in np.array_split(np.arange(len(h)), min(a.windows, len(h))):
        print(f"| {int(h[chunk[0], 0])}-{int(h[chunk[-1], 0])} | {h[chunk, 2].mean():.4f} | {h[chunk, 3].mean():.4f} |"
              + (f" {h[chunk, 4].mean():.5f} |" if anchor else ""))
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
    if a.curves:
        Path(a.curves).write_text(loss_curves_svg(h, cfg.gan_loss))
        print(f"loss curves: {a.curves}")


if __name__ == "__main__":
    main()
