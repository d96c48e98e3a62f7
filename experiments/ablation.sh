#!/usr/bin/env bash
# Which of the Table I pipeline fixes matter: each factor changed alone against the fixed
# pipeline, at the same budget of sample-steps, seed and data, with the labels-on-every-image
# seVAE as the upper bound and the vanilla VAE as the reference (the paper's ratios are to it).
#
# Every run is `experiments/table1.py` with one option changed; each resumes where it stopped,
# so run this script again after an interruption. Runs that share rendered worlds share one
# --out with a --name of their own (the training labels are re-shared in place before each
# training; the validation side keeps all its labels, so every model is measured on the same
# frames). The call that closes a folder evaluates all its checkpoints side by side
# (recon/recon.md). `--clean-share 0` renders other images and gets a folder of its own.
#
# First the learning rate (fix 5), the same for both VAEs, chosen on worlds of another seed
# (--world-seed 7) that no reported run uses. Fixes 1 (weights from valid pixels) and 2 (the
# paper's grids at 135x240) have no switch back: every run has them.
#
# Usage: bash experiments/ablation.sh [OUT] (default experiments/out/ablation);
# BUDGET=100000 WORLDS=6 FRAMES=200 LR=5e-4 override the defaults; STAGE=sweep runs the sweep only.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-experiments/out/ablation}
PY=${PYTHON:-.venv/bin/python}
T=("$PY" experiments/table1.py --worlds "${WORLDS:-6}" --frames "${FRAMES:-200}" --budget "${BUDGET:-100000}" --curve 2)

for lr in 2e-4 5e-4 1e-3; do
  "${T[@]}" --out "$OUT/sweep" --world-seed 7 --models sevae,vae --parallel --name "-lr$lr" --lr "$lr"
done
[ "${STAGE:-all}" = sweep ] && exit 0

LR=${LR:-5e-4}
# the fixed pipeline (clean and noisy renders, labels per image, weights per image) and the vanilla VAE
"${T[@]}" --lr "$LR" --out "$OUT/mixed" --models sevae,vae --parallel
# one factor at a time, on the same worlds
"${T[@]}" --lr "$LR" --out "$OUT/mixed" --models sevae --name -world-labels --label-unit world
"${T[@]}" --lr "$LR" --out "$OUT/mixed" --models sevae --name -batch-weights --weights batch
# the upper bound: thin labels on every training image
"${T[@]}" --lr "$LR" --out "$OUT/mixed" --models sevae --name -all-labelled --labeled-share 1
# the fixed pipeline's labels again, and every checkpoint of the folder in one table
"${T[@]}" --lr "$LR" --out "$OUT/mixed" --models sevae,vae --compare \
  "$OUT/mixed/sevae-world-labels/last.pt" "$OUT/mixed/sevae-batch-weights/last.pt" \
  "$OUT/mixed/sevae-all-labelled/last.pt"
# noisy renders only, as the seVAE trained before (other images: a folder of its own)
"${T[@]}" --lr "$LR" --out "$OUT/noisy-only" --models sevae --clean-share 0
