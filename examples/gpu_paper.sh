#!/usr/bin/env bash
# The paper's Table I and Table II at full resolution (270x480) on one GPU machine.
#
#   examples/gpu_paper.sh [WORK_DIR]            # sized for one H100 and 16 CPU cores: under 9 minutes
#   SIZE=tiny examples/gpu_paper.sh [WORK_DIR]  # the same steps at a toy size (135x240), CPU: a few minutes
#
# Knobs (environment): SIZE=full|tiny, JOBS (parallel CPU processes, default: the core count),
# PRECISION (auto|fp32|bf16; auto is bf16 on a GPU with bf16), PYTHON (for experiments/nav_table.py).
#
# Table I: the seVAE, the vanilla VAE and the FFT baseline, trained for the same budget on
# simulated frames of the three presets with sensor noise (rendered here, offscreen EGL), and
# the real RealSense fixture when it is present; MSE on the validation side, whole image and
# thin-obstacle pixels.
# Table II: collision episodes flown by the planner on the geometry oracle, with
# counterfactual alternatives; the seVAE-CPN, the end-to-end ResNet-8 baseline and the blind
# CPN (state and actions only, the floor) trained for the same number of epochs; closed-loop
# flights through fresh worlds of each preset, every method from the same starts.
#
# The full size has not been timed on an H100 yet: each stage prints its seconds, so the
# counts below can be scaled to the budget.
set -euo pipefail
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
ROOT=$(dirname "$HERE")
WORK=${1:-gpu-paper}
SIZE=${SIZE:-full}
JOBS=${JOBS:-$(nproc)}
PRECISION=${PRECISION:-auto}
PYTHON=${PYTHON:-python3}
FIXTURE=${FIXTURE:-$ROOT/../shared/fixtures/realsense/single_depth_color_640x480.bag}
export DEPTHKIT_QUIET=${DEPTHKIT_QUIET:-1}

case "$SIZE" in
  full)
    HEIGHT=270 WIDTH=480
    SIM_WORLDS=3 SIM_FRAMES=150         # per process; two processes per preset: 2,700 frames
    VAE_EPOCHS=12 VAE_BATCH=64 VAE_WORKERS=4
    EPISODES=15 TIMEOUT=30 ALTERNATIVES=4  # per process; two processes per preset: 90 episodes
    CPN_EPOCHS=10 CPN_BATCH=256
    RUNS=10 DISTANCE=100 NAV_WORKERS=$JOBS
    ;;
  tiny)
    HEIGHT=135 WIDTH=240
    SIM_WORLDS=1 SIM_FRAMES=6
    VAE_EPOCHS=1 VAE_BATCH=8 VAE_WORKERS=0
    EPISODES=1 TIMEOUT=1.5 ALTERNATIVES=2
    CPN_EPOCHS=1 CPN_BATCH=64
    RUNS=1 DISTANCE=1.5 NAV_WORKERS=1
    ;;
  *)
    echo "gpu_paper.sh: SIZE must be full or tiny, got '$SIZE'" >&2
    exit 2
    ;;
esac

STORE=$WORK/store.zarr
EPIS=$WORK/episodes.zarr
PRESETS="sparse medium dense"
mkdir -p "$WORK"
T0=$SECONDS
stage() { echo "== $1 ($((SECONDS - T0)) s)"; }

# every background job of a stage must succeed
wait_all() {
  local failed=0
  for pid in "$@"; do wait "$pid" || failed=1; done
  if [ "$failed" -ne 0 ]; then echo "gpu_paper.sh: a job of this stage failed" >&2; exit 1; fi
}

stage "Table I data: ${HEIGHT}x${WIDTH}, three presets with sensor noise"
[ -e "$STORE" ] || depthkit init "$STORE" --height "$HEIGHT" --width "$WIDTH" >/dev/null
pids=()
seed=0
for preset in $PRESETS; do
  for half in 1 2; do
    if [ "$SIZE" = tiny ] && [ "$half" = 2 ]; then continue; fi
    seed=$((seed + 1))
    depthkit ingest sim "$STORE" --preset "$preset" --worlds "$SIM_WORLDS" --frames-per-world "$SIM_FRAMES" \
      --seed "$seed" --sensor-noise >/dev/null &
    pids+=($!)
  done
done
wait_all "${pids[@]}"
if [ -f "$FIXTURE" ]; then depthkit ingest realsense "$STORE" "$FIXTURE" >/dev/null; fi
depthkit split "$STORE" --val 0.2 --replace >/dev/null  # the same split again on a resumed run

stage "Table I models: seVAE and vanilla VAE, $VAE_EPOCHS epochs each"
depthkit train sevae "$STORE" --out "$WORK/sevae" --epochs "$VAE_EPOCHS" --batch "$VAE_BATCH" \
  --workers "$VAE_WORKERS" --precision "$PRECISION" >/dev/null &
p1=$!
depthkit train sevae "$STORE" --out "$WORK/vae" --epochs "$VAE_EPOCHS" --batch "$VAE_BATCH" \
  --workers "$VAE_WORKERS" --precision "$PRECISION" --vanilla >/dev/null &
p2=$!
wait_all "$p1" "$p2"
depthkit eval recon "$STORE" --checkpoint "$WORK/sevae/last.pt" --checkpoint "$WORK/vae/last.pt" --fft \
  --out "$WORK/table1" >/dev/null

stage "Table II episodes: the planner on the geometry oracle, $ALTERNATIVES alternatives per step"
pids=()
seed=0
for preset in $PRESETS; do
  for half in 1 2; do
    if [ "$SIZE" = tiny ] && [ "$half" = 2 ]; then continue; fi
    seed=$((seed + 1))
    depthkit episodes collect "$EPIS" --preset "$preset" --episodes "$EPISODES" --seed "$seed" \
      --timeout "$TIMEOUT" --planner oracle --explore 0.3 --heading 30 --alternatives "$ALTERNATIVES" >/dev/null &
    pids+=($!)
  done
done
wait_all "${pids[@]}"
depthkit episodes build "$EPIS" --flip --balance 0.3 >/dev/null

stage "Table II models: seVAE-CPN, end-to-end and blind CPN, $CPN_EPOCHS epochs each"
depthkit train cpn "$EPIS" --vae "$WORK/sevae/last.pt" --out "$WORK/cpn" --epochs "$CPN_EPOCHS" \
  --batch "$CPN_BATCH" --precision "$PRECISION" >/dev/null &
p1=$!
depthkit train cpn "$EPIS" --end-to-end --out "$WORK/e2e" --epochs "$CPN_EPOCHS" \
  --batch "$CPN_BATCH" --precision "$PRECISION" >/dev/null &
p2=$!
depthkit train cpn "$EPIS" --blind --out "$WORK/blind" --epochs "$CPN_EPOCHS" \
  --batch "$CPN_BATCH" --precision "$PRECISION" >/dev/null &
p3=$!
wait_all "$p1" "$p2" "$p3"

stage "Table II flights: $RUNS per preset per method, ${DISTANCE} m at 1.0 m/s"
NAV=(--preset all --runs "$RUNS" --distance "$DISTANCE" --speed 1.0 --threshold 0.15 --neighbours 2
  --workers "$NAV_WORKERS" --precision "$PRECISION")
depthkit eval nav --vae "$WORK/sevae/last.pt" --cpn "$WORK/cpn/best.pt" --name seVAE-CPN \
  --out "$WORK/nav-cpn" "${NAV[@]}" >/dev/null
depthkit eval nav --cpn "$WORK/e2e/best.pt" --name end-to-end --out "$WORK/nav-e2e" "${NAV[@]}" >/dev/null
depthkit eval nav --cpn "$WORK/blind/best.pt" --name "blind CPN" --out "$WORK/nav-blind" "${NAV[@]}" >/dev/null

stage "done"
echo "## Table I: reconstruction MSE (${HEIGHT}x${WIDTH}, validation side)"
cat "$WORK/table1/recon.md"
echo
echo "## Table II: closed-loop success ($RUNS runs per preset per method)"
"$PYTHON" "$ROOT/experiments/nav_table.py" "$WORK/table2" "$WORK/nav-cpn" "$WORK/nav-e2e" "$WORK/nav-blind"
echo "paper (20 runs each): seVAE-CPN 95/80/60 %, end-to-end 95/75/45 % (sparse/medium/dense)"
echo "total $((SECONDS - T0)) s in $WORK"
