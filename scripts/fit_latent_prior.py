"""Give shipped VAE generators the sampling prior fitted to their training latents.

    .venv/bin/python scripts/fit_latent_prior.py chair table airplane

Training does this itself since the prior was added (``Trainer.save_final`` calls
``fit_latent_prior``); this script applied the same function to weights trained before, from
the cached training pool ``runs/CATEGORY.pt.data.npz`` (rebuilt from the family if missing).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from shapespace.generators import default_generator_path, load_generator, save_generator
from shapespace.generators.data import build_point_pool, fit_latent_prior
from shapespace.generators.train import TrainConfig

for cat in sys.argv[1:]:
    G = load_generator(cat)
    data = Path("runs") / f"{cat}.pt.data.npz"
    if data.is_file():
        with np.load(data, allow_pickle=False) as d:
            pool = d["pool"]
    else:
        cfg = TrainConfig()
        pool, _ = build_point_pool(cat, cfg.n_shapes, cfg.pool_points, cfg.data_seed)
    fit_latent_prior(G, G.encoder, torch.from_numpy(pool))
    meta = dict(G.metadata)
    meta["latent_prior"] = "N(mean, cov) of the encoder means of the training shapes (scripts/fit_latent_prior.py)"
    save_generator(G, default_generator_path(cat), meta)
    print(cat, "prior set:", default_generator_path(cat))
