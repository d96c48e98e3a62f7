"""Latency of one planning decision: seVAE encoder + a 3,328-sequence CPN pass + selection.

Printed on 1 CPU thread and on all threads, for fp32 (the default layout), fp32
channels-last and bf16 autocast channels-last (`--precision`), beside the paper's figures on a Jetson Xavier
NX (11 ms encoder + 29 ms CPN), for reference only: different hardware.

Usage: python bench/plan.py [--repeats 20]
"""

from __future__ import annotations

import argparse
import copy
import os
import time

import numpy as np
import torch

from depthkit.models.cpn import CPN
from depthkit.models.precision import autocast, bf16_supported, channels_last, to_layout
from depthkit.models.sevae import SeVAE
from depthkit.planning.planner import Planner, PlannerConfig, cpn_scorer


def timed(fn, repeats: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats * 1e3


PATHS = (("fp32", False, "fp32"), ("fp32 channels-last", True, "fp32"), ("bf16 channels-last", True, "bf16"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    torch.manual_seed(0)
    vae = SeVAE(270, 480).eval()
    cpn = CPN().eval()
    image = torch.rand(1, 1, 270, 480)
    state = np.zeros(6, np.float32)
    goal = np.array([1.0, 0.0, 0.0])
    print("one decision at 270x480, 256 primitives x 13 sigma points = 3,328 sequences, T = 15")
    print(f"bf16 matrix units: {'yes' if bf16_supported() else 'no'}; load average {os.getloadavg()[0]:.2f}")
    print(f"{'threads':>8s} {'path':>20s} {'encoder ms':>11s} {'CPN+select ms':>14s} {'total ms':>9s}")
    for threads in sorted({1, os.cpu_count() or 1}):
        torch.set_num_threads(threads)
        for name, layout, precision in PATHS:
            model = channels_last(copy.deepcopy(vae)) if layout else vae
            x = to_layout(image) if layout else image

            def encode(m: torch.nn.Module = model, x: torch.Tensor = x, p: str = precision) -> torch.Tensor:
                with torch.no_grad(), autocast(p):
                    return m.encode(x).float()  # type: ignore[operator]

            enc = timed(encode, args.repeats)
            planner = Planner(cpn_scorer(cpn, encode()[0], precision), PlannerConfig())
            plan = timed(lambda: planner.decide(state, goal, 0.0), args.repeats)  # noqa: B023
            print(f"{threads:8d} {name:>20s} {enc:11.1f} {plan:14.1f} {enc + plan:9.1f}")
    print("paper (Jetson Xavier NX): encoder 11 ms + CPN 29 ms = 40 ms")


if __name__ == "__main__":
    main()
