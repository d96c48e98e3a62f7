"""seVAE training throughput from the store vs from memory, and encoder latency at batch 1.

Builds a store of --frames synthetic frames (thin rods, holes) at --height x --width, then
trains the same seVAE for --steps batches twice: fed by the store loaders (`make_loader`,
shard-aware, --workers DataLoader worker processes or, with --backend thread,
loader threads; flips on) and fed from tensors already in memory (the
same frames, random batches). The ratio store / memory is the share of time the model does
not wait for data (target >= 0.95). Encoder latency is the median of --repeats forward
passes at batch 1. Runs on CUDA when available.

Usage: python bench/sevae.py [--frames 512] [--height 135 --width 240] [--batch 32] [--steps 30] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("DEPTHKIT_QUIET", "1")

import torch

from depthkit.data import StoreDataset, make_loader, make_split
from depthkit.geometry import Intrinsics
from depthkit.models import SeVAE, sevae_loss
from depthkit.store import ShardWriter, Source, create_store
from depthkit.synthetic import synthetic_frames
from depthkit.train.data import prepare_batch


def build_store(root: Path, frames: int, height: int, width: int) -> Path:
    store = create_store(root / "s.zarr", height=height, width=width)
    per_seq = 128
    for s in range(max(1, frames // per_seq)):
        fr = synthetic_frames(per_seq, height, width, seed=s)
        with ShardWriter(
            store,
            f"seq{s}",
            source=Source("sim", "bench", f"{s:064x}"),
            sequence=f"seq{s}",
            intrinsics=Intrinsics.from_fov(width, height, 87),
        ) as w:
            for i, f in enumerate(fr):
                w.append(f.depth_m, timestamp_ns=i, instances=f.instances)
                for k in f.thin_ids:
                    w.add_object(i, k, pixels=int((f.instances == k).sum()), width_m=0.02, thin=True, label="rod")
            w.commit()
    make_split(store, val=0.01)
    return Path(store.path)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def step(model: SeVAE, opt: torch.optim.Optimizer, x: torch.Tensor, valid: torch.Tensor, weight: torch.Tensor) -> None:
    logits, mu, logvar = model(x)
    loss = sevae_loss(logits, x, valid, weight, mu, logvar).total
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def train_rate(batches: object, model: SeVAE, steps: int, size: tuple[int, int], device: torch.device) -> float:
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    it = iter(batches)  # type: ignore[call-overload]
    for _ in range(3):  # warm-up: worker start, kernels, allocator
        step(model, opt, *prepare_batch(next(it), size, device))
    sync(device)
    t = time.perf_counter()
    n = 0
    for _ in range(steps):
        b = next(it)
        step(model, opt, *prepare_batch(b, size, device))
        n += len(b["depth"])
    sync(device)
    return n / (time.perf_counter() - t)


def forever(loader: object) -> object:
    while True:
        yield from loader  # type: ignore[misc]


def memory_batches(data: dict[str, torch.Tensor], batch: int, seed: int = 0) -> object:
    g = torch.Generator().manual_seed(seed)
    n = len(data["depth"])
    while True:
        idx = torch.randint(0, n, (batch,), generator=g)
        yield {k: v[idx] for k, v in data.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=512)
    ap.add_argument("--height", type=int, default=135)
    ap.add_argument("--width", type=int, default=240)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--backend", choices=["thread", "process"], default="process")
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    size = (args.height, args.width)
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-sevae-"))
    t = time.perf_counter()
    store = build_store(tmp, args.frames, *size)
    ds = StoreDataset(store, split=None, flip=True)
    print(
        f"store: {len(ds)} frames {size[0]}x{size[1]} built in {time.perf_counter() - t:.1f} s; device {device}"
        f"{' (' + torch.cuda.get_device_name() + ')' if device.type == 'cuda' else ''}, "
        f"torch threads {torch.get_num_threads()}"
    )
    plain = StoreDataset(store, split=None, flip=False)
    items = [plain[i] for i in range(len(plain))]
    data = {k: torch.stack([it[k] for it in items]) for k in ("depth", "valid", "weight")}
    if device.type == "cuda":
        data = {k: v.pin_memory() for k, v in data.items()}

    torch.manual_seed(0)
    model = SeVAE(*size).to(device)
    r_mem = train_rate(memory_batches(data, args.batch), model, args.steps, size, device)
    torch.manual_seed(0)
    model = SeVAE(*size).to(device)
    loader = make_loader(ds, batch_size=args.batch, workers=args.workers, seed=0, backend=args.backend)
    r_store = train_rate(forever(loader), model, args.steps, size, device)
    print(f"training, batch {args.batch}, {args.steps} steps, {args.workers} loader workers ({args.backend}):")
    print(f"  from memory  {r_mem:9.1f} frames/s")
    print(f"  from store   {r_store:9.1f} frames/s   ratio {r_store / r_mem:.2f} (target >= 0.95)")

    enc = model.eval()
    x = torch.rand(1, 1, *size, device=device)
    times = []
    with torch.no_grad():
        for _ in range(5):
            enc.encode(x)
        for _ in range(args.repeats):
            sync(device)
            t = time.perf_counter()
            enc.encode(x)
            sync(device)
            times.append(time.perf_counter() - t)
    print(
        f"encoder latency at batch 1: median {1e3 * statistics.median(times):.2f} ms, "
        f"p90 {1e3 * sorted(times)[int(0.9 * len(times))]:.2f} ms over {args.repeats} runs"
    )


if __name__ == "__main__":
    main()
