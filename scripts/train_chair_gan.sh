#!/usr/bin/env bash
# Trains the shipped chair-gan exactly as the committed weights were made: an adversarial
# fine-tune of the shipped chair VAE (init_from "chair": run scripts/train_defaults.sh first if
# you retrain that too), non-saturating loss, plain discriminator with R1 1.0, EMA 0.999, and a
# Chamfer anchor CD(G(E(x)), x) with weight 200 beside the adversarial loss; 1500 steps, batch 16,
# one thread (65 min on this 2-core machine, sharing it with one other job). It checkpoints every
# 100 steps, so re-running this script resumes a killed run. The finished weights are copied
# into the package.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
mkdir -p runs
OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$BIN/shapespace" train-generator chair \
  --config scripts/chair_gan_anchor.json --out runs/chair_gan_anchor.pt --threads 1 \
  $( [ -f runs/chair_gan_anchor.pt.train.pt ] && echo --resume )
cp runs/chair_gan_anchor.pt src/shapespace/generators/weights/chair-gan.pt
ls -la src/shapespace/generators/weights/chair-gan.pt
