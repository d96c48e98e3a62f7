#!/usr/bin/env bash
# The paper's two experiments in depthkit's own worlds, at a budget you choose.
#
#   examples/reproduce_paper.sh [WORK_DIR] [NYU_MAT]
#
# Table I: seVAE vs vanilla VAE vs FFT reconstruction (whole image and thin obstacles).
# Table II: closed-loop success of seVAE + CPN vs the end-to-end baseline in sparse,
# medium and dense worlds. Defaults are sized for one GPU machine; divide the counts for a
# CPU run (experiments/table1.py and experiments/table2.py are the small CPU versions).
set -euo pipefail
WORK=${1:-paper}
NYU=${2:-}
STORE=$WORK/store.zarr
EPISODES=$WORK/episodes.zarr

# --- data for the seVAE: simulated with sensor noise, plus real NYU depth if given
depthkit ingest sim "$STORE" --preset dense --worlds 40 --frames-per-world 250 --sensor-noise
if [ -n "$NYU" ]; then depthkit ingest nyu "$STORE" "$NYU"; depthkit label auto "$STORE"; fi
depthkit split "$STORE" --val 0.2
depthkit train sevae "$STORE" --out "$WORK/sevae" --epochs 40
depthkit train sevae "$STORE" --out "$WORK/vae" --epochs 40 --vanilla
depthkit eval recon "$STORE" --checkpoint "$WORK/sevae/last.pt" --checkpoint "$WORK/vae/last.pt" --fft \
  --out "$WORK/table1"

# --- collision episodes and the CPN
depthkit episodes collect "$EPISODES" --preset dense --episodes 2000 --timeout 30
depthkit episodes build "$EPISODES" --flip --balance 0.3
depthkit episodes stats "$EPISODES"
depthkit train cpn "$EPISODES" --datapoints default --vae "$WORK/sevae/last.pt" --out "$WORK/cpn" --epochs 50
depthkit train cpn "$EPISODES" --datapoints default --end-to-end --out "$WORK/e2e" --epochs 50
# what the image adds: the same CPN with zeros for the latent (its validation BCE is the floor)
depthkit train cpn "$EPISODES" --datapoints default --blind --out "$WORK/blind" --epochs 50

# --- Table II
depthkit eval nav --vae "$WORK/sevae/last.pt" --cpn "$WORK/cpn/best.pt" --name seVAE-CPN \
  --preset all --runs 20 --out "$WORK/table2-modular"
depthkit eval nav --cpn "$WORK/e2e/best.pt" --name end-to-end --preset all --runs 20 --out "$WORK/table2-e2e"
