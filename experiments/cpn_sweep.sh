#!/usr/bin/env bash
# The learning rate of the three Table II networks (seVAE-CPN, end-to-end, blind CPN), the same
# for all three, chosen on validation BCE: episodes collected on worlds the table does not fly
# (--collect-seed 10: collection seeds 10-12, the table's are 0-2), each lr trained with
# `table2.py --train-only` into run folders of its own. Every run resumes where it stopped.
#
# Usage: VAE=SEVAE.pt bash experiments/cpn_sweep.sh [OUT] (default experiments/out/cpn-sweep);
# LRS="5e-5 1.5e-4 5e-4" EPISODES=120 EPOCHS=5 override.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-experiments/out/cpn-sweep}
PY=${PYTHON:-.venv/bin/python}
: "${VAE:?set VAE to a seVAE checkpoint}"
for lr in ${LRS:-5e-5 1.5e-4 5e-4}; do
  "$PY" experiments/table2.py --vae "$VAE" --out "$OUT" --episodes "${EPISODES:-120}" --epochs "${EPOCHS:-5}" \
    --collect-seed 10 --name="-lr$lr" --lr "$lr" --train-only
done
