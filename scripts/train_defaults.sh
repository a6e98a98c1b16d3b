#!/usr/bin/env bash
# Trains the shipped default generators (chair, table, airplane) on the procedural families,
# exactly as the committed weights were made: the TrainConfig defaults (VAE objective,
# StyleSphere architecture, pointwise, 3000 steps, batch 12, 1024 template points per step,
# 1024 shapes per family, seed 0).
# The three run in parallel, one thread each; each checkpoints every 100 steps, so re-running
# this script resumes a killed run. Finished weights are copied into the package unless
# INSTALL=0 (then they stay in $RUNS, default runs/).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
RUNS=${RUNS:-runs}
INSTALL=${INSTALL:-1}
mkdir -p "$RUNS"
for cat in chair table airplane; do
  (
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$BIN/shapespace" train-generator "$cat" \
      --out "$RUNS/$cat.pt" $( [ -f "$RUNS/$cat.pt.train.pt" ] && echo --resume ) \
      > "$RUNS/$cat.log" 2>&1 \
    && if [ "$INSTALL" = 1 ]; then cp "$RUNS/$cat.pt" "src/shapespace/generators/weights/$cat.pt"; fi
  ) &
done
wait
ls -la "$RUNS"
