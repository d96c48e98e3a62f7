"""seVAE training throughput from the store vs from memory, encoder latency at batch 1, and
the same training step in fp32 and bf16 at two sizes.

Builds a store of --frames synthetic frames (thin rods, holes) at --height x --width, then
trains the same seVAE for --steps batches twice, in alternating rounds: fed by the store loaders (`make_loader`,
shard-aware, --workers DataLoader worker processes or, with --backend thread,
loader threads; flips on) and fed from tensors already in memory (the
same frames, random batches). The ratio store / memory is the share of time the model does
not wait for data (target >= 0.95). Encoder latency is the median of --repeats forward
passes at batch 1. Runs on CUDA when available.

`--part precision` (also part of the default `all`) trains three copies of one seVAE from the
same initial weights on the same in-memory batches, in interleaved rounds, at each of
`--precision-sizes`: fp32 in the default memory layout (the path before `--precision`),
fp32 channels-last, and bf16 autocast channels-last (what `--precision bf16` runs). It
prints frames/s side by side and, after the same number of steps, each copy's validation
loss (fp32 evaluation on held-out frames). Whether bf16 can pay depends on bf16 matrix
units (AMX, AVX512-BF16): the script prints whether this CPU has them and the load average,
since other work on the machine slows every figure.

`--part cache` trains at 135x240 from a 270x480 store twice, in alternating rounds: fed by the
store loader (--workers processes) and by `InputCache` (`train sevae --cache`: frames
decoded and resampled once, the fill timed apart). `--part processes` runs the same bf16
training step in one process on all cores and in one single-threaded process per core at
once (what `experiments/table1.py --parallel` does with its two models) and prints frames/s
of each layout in all.

Usage: python bench/sevae.py [--frames 512] [--height 135 --width 240] [--batch 32] [--steps 40] [--workers 2]
       python bench/sevae.py --part precision [--precision-sizes 135x240,270x480] [--precision-batch 8]
       python bench/sevae.py --part cache [--frames 1024 --cache-steps 30]
       python bench/sevae.py --part processes [--process-steps 12]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("DEPTHKIT_QUIET", "1")

import numpy as np
import torch

from depthkit.data import StoreDataset, make_loader, make_split
from depthkit.data.normalize import normalize_depth
from depthkit.label import thin_weights
from depthkit.models import SeVAE, sevae_loss
from depthkit.models.input import batch_to_input
from depthkit.models.precision import autocast, bf16_supported, channels_last, to_layout
from depthkit.samples.frames import synthetic_frames
from depthkit.store import ShardWriter, Source, create_store
from depthkit.vehicle.camera import camera_intrinsics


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
            intrinsics=camera_intrinsics(width, height),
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


class Trainer:
    """One model and optimiser fed by one batch source; `run` times `steps` steps."""

    def __init__(self, batches: object, size: tuple[int, int], device: torch.device) -> None:
        torch.manual_seed(0)
        self.model = SeVAE(*size).to(device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.it = iter(batches)  # type: ignore[call-overload]
        self.size, self.device = size, device
        self.frames, self.seconds = 0, 0.0

    def run(self, steps: int, timed: bool = True) -> None:
        sync(self.device)
        t = time.perf_counter()
        for _ in range(steps):
            b = next(self.it)
            step(self.model, self.opt, *batch_to_input(b, self.size, self.device))
            self.frames += len(b["depth"]) if timed else 0
        sync(self.device)
        self.seconds += time.perf_counter() - t if timed else 0.0

    @property
    def rate(self) -> float:
        return self.frames / self.seconds


def forever(loader: object) -> object:
    while True:
        yield from loader  # type: ignore[misc]


def memory_batches(data: dict[str, torch.Tensor], batch: int, seed: int = 0) -> object:
    g = torch.Generator().manual_seed(seed)
    n = len(data["depth"])
    while True:
        idx = torch.randint(0, n, (batch,), generator=g)
        yield {k: v[idx] for k, v in data.items()}


PRECISION_PATHS = (("fp32", False, "fp32"), ("fp32 channels-last", True, "fp32"), ("bf16 channels-last", True, "bf16"))


class PrecisionTrainer:
    """One seVAE copy trained at one precision and layout; `run` times `steps` steps."""

    def __init__(self, size: tuple[int, int], device: torch.device, layout: bool, precision: str) -> None:
        torch.manual_seed(0)
        self.model = SeVAE(*size).to(device)
        if layout:
            channels_last(self.model)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-3)
        self.layout, self.precision, self.device = layout, precision, device
        self.frames, self.seconds = 0, 0.0

    def step(self, x: torch.Tensor, valid: torch.Tensor, weight: torch.Tensor) -> None:
        with autocast(self.precision, self.device):
            logits, mu, logvar = self.model(to_layout(x) if self.layout else x)
        loss = sevae_loss(logits.float(), x, valid, weight, mu.float(), logvar.float()).total
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()

    def run(self, batches: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]], timed: bool = True) -> None:
        sync(self.device)
        t = time.perf_counter()
        for b in batches:
            self.step(*b)
        sync(self.device)
        if timed:
            self.seconds += time.perf_counter() - t
            self.frames += sum(len(b[0]) for b in batches)

    def val_loss(self, batches: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]) -> float:
        self.model.eval()
        total, n = 0.0, 0
        with torch.no_grad():
            for x, valid, weight in batches:
                logits, mu, logvar = self.model(x)
                total += float(sevae_loss(logits, x, valid, weight, mu, logvar).total) * len(x)
                n += len(x)
        self.model.train()
        return total / n


def precision_batches(
    batch: int, n: int, size: tuple[int, int], device: torch.device
) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """`n` batches of synthetic frames (rods, holes) as training sees them: depth in [0, 1], valid, ν."""
    out = []
    for k in range(n):
        frames = synthetic_frames(batch, *size, seed=100 + k)
        depth_m = np.stack([f.depth_m for f in frames])
        valid = (depth_m > 0) & (depth_m <= 10.0)
        units = np.where(valid, np.round(depth_m * 1000), 0).astype(np.uint16)
        x = torch.from_numpy(normalize_depth(units, valid, 0.001, 10.0))[:, None]
        nu = torch.from_numpy(thin_weights(np.stack([f.instances for f in frames]), [f.thin_ids for f in frames]))
        out.append((x.to(device), torch.from_numpy(valid)[:, None].to(device), nu[:, None].to(device)))
    return out


def precision_part(args: argparse.Namespace, device: torch.device) -> None:
    """fp32 vs bf16 training steps at each size, interleaved, and the validation loss after them."""
    print(
        f"precision: bf16 matrix units on {device}: {'yes' if bf16_supported(device) else 'no'}; "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores at the start"
    )
    for text in args.precision_sizes.split(","):
        h, w = (int(v) for v in text.lower().split("x"))
        size = (h, w)
        data = precision_batches(args.precision_batch, 4, size, device)
        train, val = data[:-1], data[-1:]
        trainers = [PrecisionTrainer(size, device, layout, prec) for _, layout, prec in PRECISION_PATHS]
        for t_ in trainers:
            t_.run(train[:1], timed=False)  # warm-up: kernels, allocator
        for r in range(args.precision_rounds):
            for t_ in trainers:
                t_.run([train[(r * args.precision_steps + k) % len(train)] for k in range(args.precision_steps)])
        steps = 1 + args.precision_rounds * args.precision_steps
        print(
            f"  {h}x{w}, batch {args.precision_batch}, {args.precision_rounds} interleaved rounds x "
            f"{args.precision_steps} steps; validation loss after {steps} steps on the same batches"
        )
        base = trainers[0].frames / trainers[0].seconds
        for (name, _, _), t_ in zip(PRECISION_PATHS, trainers, strict=True):
            rate = t_.frames / t_.seconds
            print(f"    {name:20s} {rate:8.2f} frames/s  x{rate / base:4.2f}   val loss {t_.val_loss(val):10.2f}")
    print(f"  load average {os.getloadavg()[0]:.2f} at the end")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=512)
    ap.add_argument("--height", type=int, default=135)
    ap.add_argument("--width", type=int, default=240)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--backend", choices=["thread", "process"], default="process")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=4, help="memory and store steps alternate in this many rounds")
    ap.add_argument("--part", choices=["all", "loader", "precision", "cache", "processes"], default="all")
    ap.add_argument("--cache-steps", type=int, default=30, help="training steps per feed and round (--part cache)")
    ap.add_argument("--process-steps", type=int, default=12, help="timed steps per process (--part processes)")
    ap.add_argument("--precision-sizes", default="135x240,270x480")
    ap.add_argument("--precision-batch", type=int, default=8)
    ap.add_argument("--precision-steps", type=int, default=2, help="steps per round and path")
    ap.add_argument("--precision-rounds", type=int, default=3)
    args = ap.parse_args()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    if args.part in ("all", "loader"):
        loader_part(args, device)
    if args.part in ("all", "precision"):
        precision_part(args, device)
    if args.part in ("all", "cache"):
        cache_part(args, device)
    if args.part in ("all", "processes"):
        processes_part(args)


def cache_part(args: argparse.Namespace, device: torch.device) -> None:
    """Training at 135x240 from a 270x480 store: fed by the loader vs by the input cache."""
    from depthkit.train.cache import InputCache

    size, store_size = (135, 240), (270, 480)
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-cache-"))
    store = build_store(tmp, args.frames, *store_size)
    plain = StoreDataset(store, split=None, flip=False)
    t = time.perf_counter()
    cache = InputCache(plain, size)
    fill = time.perf_counter() - t
    print(
        f"cache: {len(cache)} frames {store_size[0]}x{store_size[1]} -> {size[0]}x{size[1]} filled in {fill:.1f} s "
        f"({len(cache) / fill:.0f} frames/s), {cache.depth.numel() * 9 / 1e9:.2f} GB; bf16 "
        f"{bf16_supported(device)}; load average {os.getloadavg()[0]:.2f}"
    )
    precision = "bf16" if bf16_supported(device) else "fp32"
    trainer = PrecisionTrainer(size, device, True, precision)
    seconds = {"loader": 0.0, "cache": 0.0}
    frames = {"loader": 0, "cache": 0}
    for r in range(args.rounds):
        feeds = {
            "loader": make_loader(plain, batch_size=args.batch, workers=args.workers, seed=0, epoch=r),
            "cache": cache.epoch(args.batch, seed=0, epoch=r),
        }
        for name, feed in feeds.items():
            it = iter(feed)
            for _ in range(max(1, args.workers)):  # every loader worker has started before the timing
                next(it)
            t = time.perf_counter()
            for k, batch in enumerate(it):
                if k == args.cache_steps:
                    break
                x, valid, weight = batch_to_input(batch, size, device)
                trainer.step(x, valid, weight)
                frames[name] += len(x)
            seconds[name] += time.perf_counter() - t
            del it
    rates = {k: frames[k] / seconds[k] for k in seconds}
    print(
        f"  training frames/s, {args.rounds} alternating rounds of {args.cache_steps} steps, batch {args.batch}: "
        f"loader ({args.workers} workers) {rates['loader']:.1f}, cache {rates['cache']:.1f}: "
        f"x{rates['cache'] / rates['loader']:.2f}; load average {os.getloadavg()[0]:.2f} at the end"
    )


def _threaded_steps(threads: int, steps: int, batch: int, queue: Any) -> None:
    torch.set_num_threads(threads)
    device = torch.device("cpu")
    trainer = PrecisionTrainer((135, 240), device, True, "bf16" if bf16_supported(device) else "fp32")
    data = precision_batches(batch, 2, (135, 240), device)
    trainer.run(data[:1], timed=False)
    trainer.run([data[k % 2] for k in range(steps)])
    queue.put(trainer.frames / trainer.seconds)


def processes_part(args: argparse.Namespace) -> None:
    """One process on every core vs one single-threaded process per core, at the same time."""
    import multiprocessing as mp

    cores = os.cpu_count() or 1
    ctx = mp.get_context("spawn")
    print(f"processes: bf16 training step at 135x240, batch {args.batch}, {cores} cores")
    for label, layout in ((f"1 process x {cores} threads", [cores]), (f"{cores} processes x 1 thread", [1] * cores)):
        queue = ctx.Queue()
        procs = [ctx.Process(target=_threaded_steps, args=(t, args.process_steps, args.batch, queue)) for t in layout]
        for proc in procs:
            proc.start()
        rates = [queue.get() for _ in procs]
        for proc in procs:
            proc.join()
        print(f"  {label:24s} {sum(rates):8.1f} frames/s in all ({', '.join(f'{r:.1f}' for r in rates)})")


def loader_part(args: argparse.Namespace, device: torch.device) -> None:
    """Store-fed vs memory-fed training steps and the encoder's latency."""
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

    # memory and store alternate in rounds, so that drift in the machine's speed hits both
    loader = make_loader(ds, batch_size=args.batch, workers=args.workers, seed=0, backend=args.backend)
    mem = Trainer(memory_batches(data, args.batch), size, device)
    sto = Trainer(forever(loader), size, device)
    for t_ in (mem, sto):
        t_.run(3, timed=False)  # warm-up: worker start, kernels, allocator
    per_round = max(1, args.steps // args.rounds)
    for _ in range(args.rounds):
        mem.run(per_round)
        sto.run(per_round)
    print(
        f"training, batch {args.batch}, {args.rounds} x {per_round} steps each, "
        f"{args.workers} loader workers ({args.backend}):"
    )
    print(f"  from memory  {mem.rate:9.1f} frames/s")
    print(f"  from store   {sto.rate:9.1f} frames/s   ratio {sto.rate / mem.rate:.2f} (target >= 0.95)")
    model = sto.model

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
