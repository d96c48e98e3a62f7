#!/usr/bin/env bash
# A RealSense session to a trained seVAE.
#
#   examples/realsense_to_sevae.sh RECORDINGS_DIR [WORK_DIR]
#
# RECORDINGS_DIR holds realsense-viewer .bag files and/or realsense-ros bags (ROS1 .bag,
# ROS2 folders with .db3 or .mcap). Simulated frames with known thin obstacles are mixed in,
# as the paper mixes simulated and real depth. Copy this script and change what you like.
set -euo pipefail
REC=${1:?usage: $0 RECORDINGS_DIR [WORK_DIR]}
WORK=${2:-work}
STORE=$WORK/store.zarr

depthkit init "$STORE" --height 270 --width 480 --max-depth 10 2>/dev/null || true
depthkit ingest realsense "$STORE" "$REC" --every 2          # one shard per recording
depthkit ingest sim "$STORE" --preset dense --worlds 20 --frames-per-world 200 --sensor-noise
depthkit label auto "$STORE" --propose                       # thin flags + proposals for real frames
depthkit label export "$STORE" "$WORK/to-label"              # correct the proposals in CVAT / Label Studio,
# depthkit label import "$STORE" "$WORK/to-label/annotations/instances_default.json"
depthkit split "$STORE" --val 0.2 --replace   # a run again reassigns (deterministic)
depthkit preview "$STORE" "$WORK/preview.png" --n 16
depthkit train sevae "$STORE" --out "$WORK/sevae" --epochs 40 --batch 64
depthkit eval recon "$STORE" --checkpoint "$WORK/sevae/last.pt" --fft --out "$WORK/recon"
depthkit encode "$STORE" --checkpoint "$WORK/sevae/last.pt"
depthkit export-model "$WORK/sevae/last.pt" "$WORK/sevae-encoder.onnx"
