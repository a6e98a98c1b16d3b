#!/usr/bin/env bash
# Trains the shipped chair-gan exactly as the committed weights were made: an adversarial
# fine-tune of the shipped chair VAE (init_from "chair": run scripts/train_defaults.sh first if
# you retrain that too), non-saturating loss, plain discriminator with R1 1.0, EMA 0.999, and a
# Chamfer anchor CD(G(E(x)), x) with weight 200 beside the adversarial loss; 1500 steps, batch 16,
# one thread (65 min on this 2-core machine, sharing it with one other job). It checkpoints every
# 100 steps, so re-running this script resumes a killed run. The finished weights are copied
# into the package unless INSTALL=0 (then they stay in $RUNS, default runs/). THREADS: torch
# threads (default 1).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
RUNS=${RUNS:-runs}
INSTALL=${INSTALL:-1}
THREADS=${THREADS:-1}
mkdir -p "$RUNS"
OMP_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS "$BIN/shapespace" train-generator chair \
  --config scripts/chair_gan_anchor.json --out "$RUNS/chair_gan_anchor.pt" --threads "$THREADS" \
  $( [ -f "$RUNS/chair_gan_anchor.pt.train.pt" ] && echo --resume )
if [ "$INSTALL" = 1 ]; then
  cp "$RUNS/chair_gan_anchor.pt" src/shapespace/generators/weights/chair-gan.pt
fi
ls -la "$RUNS/chair_gan_anchor.pt"
