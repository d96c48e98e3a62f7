"""Table I with few hand labels: proposals on the rest, and which frames a person should label.

Starts from a folder that `table1.py` prepared (its rendered store and its split), copies the
store into `--out`, and trains one seVAE there with the same budget, batch and optimiser as
`table1.py`'s, so that its checkpoint compares with theirs (`--compare`). The validation side
keeps all its labels: every model is measured on the same frames and truth.

A withheld label here is what a real recording has: no instance ids and no objects rows, not
only cleared thin flags (the renderer gives every in-range pixel an instance, and proposals
fill only pixels without one). Modes:

- ``proposals``: hand labels on `--labeled-share` of the training images (the frames
  `table1.py --labeled-share` keeps, same `--label-seed`), the labels of every other
  training-side simulated frame withheld, `propose` on those, the seVAE trained with
  ``--proposals``. Compared with the seVAE with labels on every image (`table1.py
  --labeled-share 1`), the issue's goal is a thin-pixel MSE within 1.2x of it.
- ``suggest`` / ``random``: the labels of every training-side simulated frame withheld,
  proposals made, then `--count` frames picked by `suggest_frames` or uniformly at random
  (seeded) get their rendered truth back, as if a person had labelled them; the seVAE trains
  on those labels alone (``--with-proposals``: and on the proposals elsewhere).

Every stage is kept under `--out` and skipped when run again (an interrupted run continues).

Usage: python experiments/label_budget.py --table1 experiments/out/table1 --mode proposals
       [--out experiments/out/labels-proposals] [--count 200] [--seed 0] [--with-proposals]
       [--budget 600000] [--curve 6] [--batch 32] [--lr 5e-4] [--lr-schedule cosine|constant]
       [--warmup 100] [--labeled-share 0.333] [--label-seed 0] [--threads 0] [--compare CKPT ...]
       [--prepare-only]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
from table1 import SPLIT, ModelJob, share_labels, train_model

from depthkit.data import load_split
from depthkit.eval import evaluate_recon
from depthkit.label import propose
from depthkit.label.rewrite import rewrite_labels
from depthkit.label.suggest import SuggestConfig, suggest_frames
from depthkit.sim import THIN_LIMIT_M
from depthkit.store import Store, open_store

MODES = ("proposals", "suggest", "random")


def _block_frames(store: Store, sid: str) -> int:
    arr = store.shard(sid).array("instances")
    return int(arr.shards[0]) if arr.shards is not None else int(arr.chunks[0])


def withhold(store: Store, sid: str, frames: np.ndarray) -> None:
    """Remove the labels of `frames` of shard `sid`: their instance ids and objects rows."""
    frames = np.unique(np.asarray(frames, np.int64))
    obj = store.shard(sid).objects()
    keep = ~np.isin(np.asarray(obj["frame"], np.int64), frames)
    per = _block_frames(store, sid)

    def relabel(block: int, inst: np.ndarray) -> np.ndarray:
        lo = block * per
        mine = frames[(frames >= lo) & (frames < lo + len(inst))] - lo
        inst = inst.copy()
        inst[mine] = 0
        return inst

    rewrite_labels(store, sid, objects={c: np.asarray(v)[keep] for c, v in obj.items()}, instances=relabel)


def restore(store: Store, truth: Store, sid: str, frames: np.ndarray) -> None:
    """Give `frames` of shard `sid` their rendered labels back (from `truth`), proposals there dropped."""
    frames = np.unique(np.asarray(frames, np.int64))
    obj, src = store.shard(sid).objects(), truth.shard(sid).objects()
    keep = ~np.isin(np.asarray(obj["frame"], np.int64), frames)
    take = np.isin(np.asarray(src["frame"], np.int64), frames)
    rows = {c: np.concatenate([np.asarray(obj[c])[keep], np.asarray(src[c])[take]]) for c in obj}
    rows["thin"] = np.where(
        np.arange(len(rows["thin"])) < keep.sum(), rows["thin"], np.asarray(rows["width_m"]) < THIN_LIMIT_M
    )
    order = np.lexsort((np.asarray(rows["instance"]), np.asarray(rows["frame"])))
    rows = {c: v[order] for c, v in rows.items()}
    per = _block_frames(store, sid)
    shard = truth.shard(sid)

    def relabel(block: int, inst: np.ndarray) -> np.ndarray:
        lo = block * per
        inst = inst.copy()
        for f in frames[(frames >= lo) & (frames < lo + len(inst))]:
            inst[f - lo] = shard.read(["instances"], int(f), int(f) + 1)["instances"][0]
        return inst

    rewrite_labels(store, sid, objects=rows, instances=relabel)


def proposal_pixels(store: Store, truth: Store, withheld: dict[str, np.ndarray]) -> dict[str, float]:
    """Pixel precision and recall of the proposals on withheld frames against their rendered thin truth."""
    hit = proposed = thin = 0
    for sid, frames in withheld.items():
        src = truth.shard(sid).objects()
        is_thin = np.asarray(src["width_m"]) < THIN_LIMIT_M
        for f in frames:
            f = int(f)
            ids = np.asarray(src["instance"])[is_thin & (np.asarray(src["frame"]) == f)]
            true = np.isin(truth.shard(sid).read(["instances"], f, f + 1)["instances"][0], ids[ids > 0])
            mine = store.shard(sid).read(["instances"], f, f + 1)["instances"][0] > 0
            hit, proposed, thin = hit + int((true & mine).sum()), proposed + int(mine.sum()), thin + int(true.sum())
    return {"pixel_precision": round(hit / max(proposed, 1), 3), "pixel_recall": round(hit / max(thin, 1), 3)}


def prepare(args: argparse.Namespace, out: Path) -> dict[str, object]:
    """The copied store with this mode's labels; what was done (kept in labels.json)."""
    done = out / "labels.json"
    if done.is_file():
        return dict(json.loads(done.read_text()))
    source = Path(args.table1) / "store.zarr"
    if not source.is_dir():
        raise SystemExit(f"{source}: no store; run experiments/table1.py --out {args.table1} first")
    path = out / "store.zarr"
    if path.exists():  # an interrupted preparation: start it again from the source
        shutil.rmtree(path)
    shutil.copytree(source, path)
    store = open_store(path, "a")
    truth = open_store(source)
    every = load_split(store, SPLIT).frames(store, "train")
    train = [(sid, f) for sid, f in every if store.shard(sid).kind == "sim"]
    if args.mode == "proposals":  # table1's hand-labelled frames stay, every other one is withheld
        labelled, total = share_labels(store, every, args.labeled_share, "image", args.label_seed)
    else:
        labelled, total = 0, sum(len(f) for _, f in every)
    withheld: dict[str, np.ndarray] = {}
    for sid, frames in train:
        obj = store.shard(sid).objects()
        hand = np.unique(np.asarray(obj["frame"])[np.asarray(obj["thin"], bool)])
        withheld[sid] = frames[~np.isin(frames, hand)] if args.mode == "proposals" else frames
        withhold(store, sid, withheld[sid])
    t = time.perf_counter()
    found = propose(store)
    info: dict[str, object] = {
        "mode": args.mode,
        "hand_labelled": labelled,
        "training_images": total,
        "proposals": found.total("proposals"),
        "proposed_frames": found.total("frames"),
        "propose_seconds": round(time.perf_counter() - t, 1),
    } | proposal_pixels(store, truth, withheld)
    if args.mode != "proposals":
        ids = [sid for sid, _ in train]
        if args.mode == "suggest":
            picks = [(p.shard, p.frame) for p in suggest_frames(store, SuggestConfig(args.count, seed=args.seed), ids)]
        else:
            pool = [(sid, int(f)) for sid, frames in train for f in frames]
            chosen = np.random.default_rng(args.seed).choice(len(pool), size=min(args.count, len(pool)), replace=False)
            picks = [pool[i] for i in sorted(chosen)]
        for sid in ids:
            mine = np.array([f for s, f in picks if s == sid], np.int64)
            if mine.size:
                restore(store, truth, sid, mine)
        with_thin = 0
        for sid in ids:
            obj = store.shard(sid).objects()
            with_thin += len(np.unique(np.asarray(obj["frame"])[np.asarray(obj["thin"], bool)]))
        info |= {"picked": len(picks), "picked_with_thin": with_thin, "shards_picked": len({s for s, _ in picks})}
    done.write_text(json.dumps(info, indent=1))
    return info


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--table1", required=True, help="a folder prepared by experiments/table1.py")
    ap.add_argument("--mode", required=True, choices=MODES)
    ap.add_argument("--out", default="")
    ap.add_argument("--count", type=int, default=200, help="frames to label (suggest, random)")
    ap.add_argument("--seed", type=int, default=0, help="ties of suggest; the draw of random")
    ap.add_argument("--with-proposals", action="store_true", help="suggest/random: train on proposals too")
    ap.add_argument("--labeled-share", type=float, default=1 / 3, help="proposals: hand-labelled share")
    ap.add_argument("--label-seed", type=int, default=0)
    ap.add_argument("--budget", type=int, default=600_000, help="sample-steps (as table1.py's)")
    ap.add_argument("--curve", type=int, default=6)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--lr-schedule", default="cosine", choices=["constant", "cosine"])
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--train-seed", type=int, default=0, help="the seVAE's initial weights and batch order")
    ap.add_argument("--weights", default="batch", choices=["image", "batch"], help="seVAE nu per batch or per image")
    ap.add_argument("--compare", nargs="*", default=[], help="checkpoints to evaluate beside this one")
    ap.add_argument("--prepare-only", action="store_true", help="make the store's labels, train nothing")
    args = ap.parse_args()
    out = Path(args.out or f"{args.table1}-{args.mode}")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    info = prepare(args, out)
    print(json.dumps(info))
    if args.prepare_only:
        return
    store = open_store(out / "store.zarr")
    train_frames = sum(len(f) for _, f in load_split(store, SPLIT).frames(store, "train"))
    epochs = max(1, math.ceil(args.budget / train_frames))
    name = f"sevae-{args.mode}" + (f"-{args.count}" if args.mode != "proposals" else "")
    name += f"-s{args.train_seed}" if args.train_seed else ""  # replicates keep their own column in diagnose.py
    job = ModelJob(
        name=name,
        vanilla=False,
        store=str(out / "store.zarr"),
        run=str(out / name),
        epochs=epochs,
        train_frames=train_frames,
        segments=max(1, min(args.curve, epochs)),
        batch=args.batch,
        lr=args.lr,
        threads=args.threads or (os.cpu_count() or 1),
        lr_schedule=args.lr_schedule,
        warmup=args.warmup,
        proposals=args.mode == "proposals" or args.with_proposals,
        seed=args.train_seed,
        weights=args.weights,
    )
    checkpoint = Path(train_model(job))
    recon = evaluate_recon(
        out / "store.zarr",
        split=SPLIT,
        side="val",
        checkpoints=[checkpoint, *map(Path, args.compare)],
        fft=True,
        out=out / "recon",
    )
    print(recon.markdown)
    print(f"budget {epochs * train_frames} sample-steps ({epochs} epochs of {train_frames} frames)")
    print(f"total {time.perf_counter() - t0:.0f} s; files in {out}")


if __name__ == "__main__":
    main()
