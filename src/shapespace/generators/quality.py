"""Generator quality: the point-cloud GAN metrics SP-GAN reports, and correspondence.

- MMD-CD: mean over reference shapes of the Chamfer distance to the closest generated shape
  (fidelity; lower is better).
- COV-CD: fraction of reference shapes that are the nearest reference of some generated shape
  (diversity; higher is better).
- 1-NNA: leave-one-out 1-nearest-neighbour accuracy telling generated from reference shapes
  (50% is ideal: the two sets are indistinguishable).
- Part consistency: for each template index, how often its point lands on the same semantic
  part across shapes (1.0: a template point always means the same part).

Chamfer here is the sum of the two mean squared nearest-neighbour distances.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.geometry import chamfer_distance, nearest_neighbors


def pairwise_chamfer(a: torch.Tensor, b: torch.Tensor, batch: int = 64, progress: bool = False) -> torch.Tensor:
    """(n, N, 3) x (m, M, 3) -> (n, m) Chamfer distances, evaluated in blocks of pairs."""
    n, m = a.shape[0], b.shape[0]
    out = torch.empty(n, m, dtype=torch.float64)
    with torch.no_grad():
        for i in tqdm(range(n), desc="pairwise chamfer", disable=not progress, leave=False):
            for j0 in range(0, m, batch):
                bj = b[j0:j0 + batch]
                out[i, j0:j0 + bj.shape[0]] = chamfer_distance(a[i:i + 1].expand(bj.shape[0], -1, -1), bj).double()
    return out


def gan_metrics(generated: torch.Tensor, reference: torch.Tensor, progress: bool = False) -> dict:
    """MMD-CD, COV-CD and 1-NNA-CD between (n, N, 3) generated and (m, M, 3) reference clouds."""
    d_gr = pairwise_chamfer(generated, reference, progress=progress)  # (n, m)
    d_gg = pairwise_chamfer(generated, generated, progress=progress)
    d_rr = pairwise_chamfer(reference, reference, progress=progress)
    mmd = d_gr.min(dim=0).values.mean().item()
    cov = torch.unique(d_gr.argmin(dim=1)).numel() / reference.shape[0]
    # 1-NNA over the union, leave-one-out
    n, m = d_gr.shape
    big = torch.full((1,), float("inf"), dtype=torch.float64)
    top = torch.cat([d_gg + torch.diag(big.expand(n)), d_gr], dim=1)
    bottom = torch.cat([d_gr.T, d_rr + torch.diag(big.expand(m))], dim=1)
    full = torch.cat([top, bottom], dim=0)
    labels = torch.cat([torch.zeros(n), torch.ones(m)])
    pred = labels[full.argmin(dim=1)]
    nna = (pred == labels).double().mean().item()
    return {"mmd_cd": mmd, "cov_cd": cov, "1nna_cd": nna, "n_generated": n, "n_reference": m}


def part_consistency(labels: np.ndarray) -> float:
    """(S, N) integer part labels of template point i in shape s -> mean over i of the share
    of shapes agreeing with the most common label of i (1.0 = perfectly consistent)."""
    labels = np.asarray(labels)
    S, N = labels.shape
    k = int(labels.max()) + 1
    counts = np.zeros((N, k), dtype=np.int64)
    np.add.at(counts, (np.broadcast_to(np.arange(N), (S, N)).ravel(), labels.ravel()), 1)
    return float((counts.max(axis=1) / S).mean())


def label_points(points: torch.Tensor, surface: torch.Tensor, surface_labels: torch.Tensor) -> torch.Tensor:
    """Label each of (B, N, 3) points with the label of its nearest (B, M, 3) surface sample."""
    _, idx = nearest_neighbors(points, surface)
    return torch.gather(surface_labels, 1, idx)
