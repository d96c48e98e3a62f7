#!/usr/bin/env bash
# The paper's two experiments in depthkit's own worlds, at a budget you choose.
#
#   examples/reproduce_paper.sh [WORK_DIR] [NYU_MAT]
#
# Table I: seVAE vs vanilla VAE vs FFT reconstruction (whole image and thin obstacles).
# Table II: closed-loop success of seVAE + CPN vs the end-to-end baseline in sparse,
# medium and dense worlds. Defaults are sized for one GPU machine; divide the counts for a
# CPU run (experiments/table1.py is Table I at a CPU budget; Table II is experiments/table2.py).
set -euo pipefail
WORK=${1:-paper}
NYU=${2:-}
STORE=$WORK/store.zarr

# --- data for the seVAE: simulated with sensor noise, plus real NYU depth if given
for preset in sparse medium dense; do
  depthkit ingest sim "$STORE" --preset "$preset" --worlds 14 --frames-per-world 250 --sensor-noise --seed 1
done
if [ -n "$NYU" ]; then depthkit ingest nyu "$STORE" "$NYU"; depthkit label auto "$STORE"; fi
depthkit split "$STORE" --val 0.2 --replace   # a run again reassigns (deterministic)
depthkit train sevae "$STORE" --out "$WORK/sevae" --epochs 40
depthkit train sevae "$STORE" --out "$WORK/vae" --epochs 40 --vanilla
depthkit eval recon "$STORE" --checkpoint "$WORK/sevae/last.pt" --checkpoint "$WORK/vae/last.pt" --fft \
  --out "$WORK/table1"

# --- Table II in one command: planner-driven collision episodes with counterfactual
# alternatives in all three presets, the CPN on the seVAE's latents, the end-to-end baseline
# and the blind CPN (the floor) for the same epochs, each learnt method's planner threshold
# and margin chosen on separate worlds (seed 0), then 20 runs per preset per method at
# 1.0 m/s with 95 % intervals. Resumes where it stopped when run again.
ROOT=$(cd "$(dirname "$0")/.." && pwd)
"${PYTHON:-python}" "$ROOT/experiments/table2.py" --vae "$WORK/sevae/last.pt" --out "$WORK/table2" \
  --episodes 2000 --epochs 10 --runs 20 --speed 1.0 --workers "${JOBS:-4}"
