"""Where a CPN's validation score comes from: padded vs unpadded datapoints, image vs blind.

Near the end of a collision episode the horizon is padded, and only collision datapoints
are padded there, so the padding itself says "a crash is coming". This script scores
trained CPNs (the seVAE-CPN and the blind one of ``experiments/table2.py``) on the validation
datapoints of a set, separately for padded and unpadded rows, and prints the share of
positives in each. With ``--pad random`` datapoints a blind CPN scores padded rows almost as
well as the seVAE-CPN does; with ``--pad hold`` it cannot.

Usage: python experiments/cpn_padding.py --store experiments/out/table2/episodes.zarr --datapoints hold
       --cpn experiments/out/table2/cpn-hold/best.pt --blind experiments/out/table2/blind-hold/best.pt
       --vae experiments/out/table1/sevae/last.pt
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from depthkit.episodes.build import load_datapoints
from depthkit.models.load import load_cpn
from depthkit.store import open_store
from depthkit.train.cpn import latent_datapoints, step_metrics, validation_mask


def scores(checkpoint: str, latent: np.ndarray, arrays: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
    model, _ = load_cpn(checkpoint)
    out = []
    with torch.no_grad():
        for k in range(0, len(rows), 4096):
            r = rows[k : k + 4096]
            logits = model(
                torch.from_numpy(latent[r]),
                torch.from_numpy(arrays["state"][r]),
                torch.from_numpy(arrays["actions"][r]),
            )
            out.append(torch.sigmoid(logits).numpy())
    return np.concatenate(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--store", required=True)
    ap.add_argument("--datapoints", default="default")
    ap.add_argument("--cpn", required=True, help="seVAE-CPN checkpoint")
    ap.add_argument("--vae", required=True, help="the seVAE its latents come from")
    ap.add_argument("--blind", required=True, help="blind CPN checkpoint (train cpn --blind)")
    ap.add_argument("--val", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    blind = latent_datapoints(args.store, args.datapoints, None)
    seen = latent_datapoints(args.store, args.datapoints, args.vae)
    dp, attrs = load_datapoints(open_store(args.store), args.datapoints)
    rows = np.flatnonzero(validation_mask(blind["episode_key"], args.val, args.seed))  # the trainer's validation rows
    padded = dp.padded[rows] > 0
    labels = blind["labels"][rows]
    print(f"datapoints {args.datapoints!r} (padding: {attrs.get('pad', 'random')}), {len(rows)} validation rows")
    for name, ckpt, arrays in (("seVAE-CPN", args.cpn, seen), ("blind CPN", args.blind, blind)):
        p = scores(ckpt, arrays["latent"], blind, rows)
        for part, mask in (("padded", padded), ("unpadded", ~padded)):
            m = step_metrics(p[mask], labels[mask])
            print(
                f"{name:10s} {part:9s} rows {int(mask.sum()):6d}  positives {labels[mask].max(axis=1).mean():.3f}  "
                f"BCE {np.mean(m['bce']):.4f}  mean ROC-AUC {np.nanmean(m['auc']):.3f}"
            )


if __name__ == "__main__":
    main()
