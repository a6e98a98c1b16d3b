#!/usr/bin/env bash
# Trains the shipped default generators (chair, table, airplane) on the procedural families,
# exactly as the committed weights were made: the TrainConfig defaults (VAE objective,
# StyleSphere architecture, 3000 steps, batch 12, 1024 template points per step, 1024 shapes per family, seed 0).
# The three run in parallel, one thread each; each checkpoints every 100 steps, so re-running
# this script resumes a killed run. Finished weights are copied into the package.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
mkdir -p runs
for cat in chair table airplane; do
  (
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$BIN/shapespace" train-generator "$cat" \
      --out "runs/$cat.pt" $( [ -f "runs/$cat.pt.train.pt" ] && echo --resume ) \
      > "runs/$cat.log" 2>&1 \
    && cp "runs/$cat.pt" "src/shapespace/generators/weights/$cat.pt"
  ) &
done
wait
ls -la src/shapespace/generators/weights/
