"""End-to-end baseline training step (ResNet-8 + CPN) in fp32 and bf16, side by side.

Three copies of one EndToEndCPN, from the same initial weights, train on the same random
depth images, states, action sequences and labels in interleaved rounds: fp32 in the
default memory layout (the path before `--precision`), fp32 channels-last (what
`train cpn --end-to-end` runs in fp32 now) and bf16 autocast channels-last (`--precision
bf16`). Prints datapoints/s and the ratio to the first, and the load average, since other
work on the machine slows every figure; an epoch's time is its datapoints over that rate.

Usage: python bench/e2e.py [--height 135 --width 240] [--batch 32] [--rounds 3] [--steps 2]
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from depthkit.models.cpn import EndToEndCPN, cpn_loss
from depthkit.models.precision import autocast, bf16_supported, channels_last, to_layout

PATHS = (("fp32", False, "fp32"), ("fp32 channels-last", True, "fp32"), ("bf16 channels-last", True, "bf16"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--height", type=int, default=135)
    ap.add_argument("--width", type=int, default=240)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=2, help="steps per round and path")
    args = ap.parse_args()
    g = torch.Generator().manual_seed(0)
    b, size = args.batch, (args.height, args.width)
    batch = (
        torch.rand(b, 1, *size, generator=g),
        torch.randn(b, 6, generator=g),
        torch.randn(b, 15, 4, generator=g),
        (torch.rand(b, 15, generator=g) < 0.2).float(),
    )
    copies = []
    for _, layout, precision in PATHS:
        torch.manual_seed(0)
        model = EndToEndCPN(*size)
        if layout:
            channels_last(model)
        copies.append((model, torch.optim.Adam(model.parameters(), lr=5e-4), layout, precision))

    def step(model: EndToEndCPN, opt: torch.optim.Optimizer, layout: bool, precision: str) -> None:
        image, state, actions, labels = batch
        with autocast(precision):
            logits = model(to_layout(image) if layout else image, state, actions)
        loss = cpn_loss(logits.float(), labels)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    print(
        f"end-to-end CPN training at {size[0]}x{size[1]}, batch {b}; bf16 matrix units: "
        f"{'yes' if bf16_supported() else 'no'}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    for c in copies:
        step(*c)  # warm-up
    seconds = [0.0] * len(copies)
    for _ in range(args.rounds):
        for k, c in enumerate(copies):
            t = time.perf_counter()
            for _ in range(args.steps):
                step(*c)
            seconds[k] += time.perf_counter() - t
    n = args.rounds * args.steps * b
    for (name, _, _), s in zip(PATHS, seconds, strict=True):
        print(f"  {name:20s} {n / s:8.1f} datapoints/s  x{seconds[0] / s:4.2f}")
    print(f"  load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
