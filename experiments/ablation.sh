#!/usr/bin/env bash
# Which of the Table I pipeline fixes matter, and how far few hand labels go: every run at the
# same budget of sample-steps, seed, data and optimiser, against the fixed pipeline, with the
# labels-on-every-image seVAE as the upper bound and the vanilla VAE as the reference (the
# paper's ratios are to it).
#
# Every run is `experiments/table1.py` or `experiments/label_budget.py` with one option
# changed; each resumes where it stopped, so run this script again after an interruption.
# Runs that share rendered worlds share one folder with a --name of their own (table1.py
# re-shares the training labels in place before each training; the validation side keeps all
# its labels, so every model is measured on the same frames); label_budget.py copies the store
# into a folder of its own. `diagnose.py` breaks every checkpoint's thin-pixel MSE down at the
# end (labelled / unlabelled / validation, distance, clean / noisy, dropped / kept pixels,
# latent distance of a view's two renders). Two runs at a time, one thread each: on a 2-core
# CPU that beats one after the other.
#
# Stages (STAGE=sweep|fixes|labels|suggest|nu|diagnose|all, default all):
#   sweep    the learning rate (LRS, default 1e-4 2e-4 5e-4 1e-3), the same for both VAEs, on worlds
#            and a training seed not reported elsewhere (7)
#   fixes    the fixed pipeline and the vanilla VAE; then labels per world, weights per image and
#            noisy renders only, each on a fork of the mixed folder (table1.py --fork-from)
#   labels   a third hand-labelled plus proposals on the rest (label_budget.py --mode proposals)
#            beside the upper bound
#   suggest  COUNT frames labelled as `label suggest` picks them against COUNT picked at random
#            (SEED=k: a replicate with its own random draw and training seed)
#   nu       the seVAE with nu_min raised to NU_MIN (default 50): do near rods lose by their weight?
#   diagnose the breakdown of every checkpoint made so far
# Fixes 1 (weights from valid pixels) and 2 (the paper's grids at 135x240) have no switch back.
#
# Usage: bash experiments/ablation.sh [OUT] (default experiments/out/ablation); BUDGET=100000
# WORLDS=6 FRAMES=200 LR=5e-4 LRS=... SCHEDULE=cosine WARMUP=100 COUNT=200 SUGGEST_BUDGET=$BUDGET SEED=0
# NU_MIN=50
# override.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-experiments/out/ablation}
PY=${PYTHON:-.venv/bin/python}
STAGE=${STAGE:-all}
BUDGET=${BUDGET:-100000}
OPT=(--lr "${LR:-5e-4}" --lr-schedule "${SCHEDULE:-cosine}" --warmup "${WARMUP:-100}" --curve 2)
T=("$PY" experiments/table1.py --worlds "${WORLDS:-6}" --frames "${FRAMES:-200}" --budget "$BUDGET" "${OPT[@]}")
L=("$PY" experiments/label_budget.py --table1 "$OUT/mixed" "${OPT[@]}" --threads 1)
want() { [ "$STAGE" = all ] || [ "$STAGE" = "$1" ]; }
both() { "$@" & }  # one of two runs at once; `wait` joins them and fails if either failed
join() { local ok=0; for p in $(jobs -p); do wait "$p" || ok=1; done; return $ok; }

if [ "$STAGE" = sweep ]; then  # worlds and training seed 7: neither is reported elsewhere
  for lr in ${LRS:-1e-4 2e-4 5e-4 1e-3}; do
    "${T[@]}" --out "$OUT/sweep" --world-seed 7 --seed 7 --models sevae,vae --parallel --name="-lr$lr" --lr "$lr"
  done
  exit 0
fi
if want fixes || want labels || want suggest; then
  # the fixed pipeline (clean and noisy renders, labels per image, weights per image) and the vanilla VAE
  "${T[@]}" --out "$OUT/mixed" --models sevae,vae --parallel
fi
if want labels; then
  "${L[@]}" --mode proposals --prepare-only  # its copy of the store, before the labels are re-shared
  both "${T[@]}" --out "$OUT/mixed" --models sevae --name=-all-labelled --labeled-share 1 --threads 1
  both "${L[@]}" --mode proposals --budget "$BUDGET"
  join
fi
if want suggest; then
  S=(--count "${COUNT:-200}" --budget "${SUGGEST_BUDGET:-$BUDGET}")
  [ "${SEED:-0}" = 0 ] || S+=(--seed "$SEED" --train-seed "$SEED")  # a replicate: its own draw and training seed
  sfx=$([ "${SEED:-0}" = 0 ] && echo "" || echo "-s$SEED")
  both "${L[@]}" --mode suggest "${S[@]}" --out "$OUT/mixed-suggest$sfx"
  both "${L[@]}" --mode random "${S[@]}" --out "$OUT/mixed-random$sfx"
  join
fi
if want fixes; then  # forks of the mixed folder: the same worlds, split and validation frames, trained at once
  F=(--models sevae --threads 1 --fork-from "$OUT/mixed")
  both "${T[@]}" --out "$OUT/mixed-world" "${F[@]}" --name=-world-labels --label-unit world
  both "${T[@]}" --out "$OUT/mixed-image" "${F[@]}" --name=-image-weights --weights image
  join
  "${T[@]}" --out "$OUT/noisy-only" "${F[@]}" --clean-share 0 --name=-noisy-only
fi
if [ "$STAGE" = nu ]; then  # the floor of nu raised for every thin pixel (near rods of > 400 pixels sit on it)
  "${T[@]}" --out "$OUT/mixed-nu" --models sevae --threads 1 --fork-from "$OUT/mixed" --name="-nu${NU_MIN:-50}" \
    --nu-min "${NU_MIN:-50}"
  exit 0
fi
if want diagnose || [ "$STAGE" = all ]; then
  ckpts=()
  for c in "$OUT"/mixed/{sevae,vae}*/last.pt "$OUT"/{mixed-*,noisy-only}/sevae-*/last.pt; do [ -f "$c" ] && ckpts+=("$c"); done
  "$PY" experiments/diagnose.py --table1 "$OUT/mixed" "${ckpts[@]}"
fi
