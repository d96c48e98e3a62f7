"""The reconstruction comparison of the paper's Table I and Fig. 5.

For each method (the FFT baseline and each checkpoint), each source group (``simulated``:
shards of kind ``sim``; ``real``: every other kind) and each region (``entire image``: valid
pixels; ``semantic pixels``: valid pixels of thin-obstacle instances, whatever their size, at
the model's size: an output pixel is one where a valid thin pixel of the store's frame falls
in its footprint, so a rod pixel the sensor dropped never makes one), with depth normalised
to [0, 1]:

* ``mse``: squared error averaged over all pixels of the region in the group;
* ``sse_per_image``: squared error summed over the region of one image, averaged over all
  images of the group (the scale of the paper's Table I numbers).

Reconstructions come from the latent mean (no sampling). All checkpoints must share one
input size; frames are resized to it as in training (`depthkit.models.input`).
"""

from __future__ import annotations

import csv
import textwrap
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from depthkit.data.dataset import StoreDataset
from depthkit.data.loader import make_loader
from depthkit.data.splits import Side
from depthkit.errors import InputError
from depthkit.figures import FONT_SIZE, add_depth_colorbar, new_figure, save_figure, show_depth
from depthkit.label.weights import WeightConfig
from depthkit.models.fft import fft_baseline
from depthkit.models.input import batch_to_input
from depthkit.models.load import load_model
from depthkit.models.sevae import SeVAE, SeVAEModelConfig, parse_size
from depthkit.store import open_store

__all__ = ["GROUPS", "REGIONS", "ReconResult", "ReconRow", "evaluate_recon", "group_of"]

GROUPS = ("simulated", "real")
REGIONS = ("entire image", "semantic pixels")
FFT = "FFT"


def group_of(kind: str) -> str:
    return "simulated" if kind == "sim" else "real"


@dataclass(frozen=True)
class ReconRow:
    group: str
    images: int
    method: str
    region: str
    pixels: int
    mse: float
    sse_per_image: float


@dataclass(frozen=True)
class ReconResult:
    rows: list[ReconRow]
    methods: list[str]
    markdown: str
    files: list[Path]

    def value(self, group: str, method: str, region: str, metric: str = "mse") -> float:
        for r in self.rows:
            if (r.group, r.method, r.region) == (group, method, region):
                return float(getattr(r, metric))
        raise KeyError((group, method, region))


def _method_names(checkpoints: Sequence[Path], configs: Sequence[SeVAEModelConfig]) -> list[str]:
    names = []
    for path, cfg in zip(checkpoints, configs, strict=True):
        kind = "vanilla-VAE" if cfg.vanilla else "seVAE"
        run = path.parent.name if path.name == "last.pt" else path.stem
        names.append(f"{kind} ({run})")
    if len(set(names)) < len(names):
        names = [f"{n} #{i + 1}" for i, n in enumerate(names)]
    return names


def _markdown(rows: list[ReconRow], methods: list[str], metric: str) -> str:
    out = []
    for group in GROUPS:
        grows = [r for r in rows if r.group == group]
        if not grows:
            continue
        out.append(f"**{group.capitalize()} images (count: {grows[0].images})**, {metric}\n")
        out.append("| MSE over | " + " | ".join(methods) + " |")
        out.append("|---" * (len(methods) + 1) + "|")
        for region in REGIONS:
            vals = {r.method: getattr(r, metric) for r in grows if r.region == region}
            finite = [v for v in vals.values() if np.isfinite(v)]
            best = min(finite) if finite else None
            cells = []
            for m in methods:
                v = vals.get(m, float("nan"))
                text = "n/a" if not np.isfinite(v) else f"{v:.4g}"
                cells.append(f"**{text}**" if best is not None and v == best else text)
            out.append(f"| {region.capitalize()} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def evaluate_recon(
    store: str | Path,
    *,
    split: str | None = "default",
    side: Side = "val",
    checkpoints: Sequence[str | Path] = (),
    fft: bool = True,
    out: str | Path | None = None,
    size: str | None = None,
    batch: int = 16,
    figure_rows: int = 3,
    caption: str = "",
    say: Callable[[str], None] | None = None,
    on_batch: Callable[[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, torch.Tensor], list[str]], None]
    | None = None,
    storage_options: dict[str, Any] | None = None,
) -> ReconResult:
    """Table I for `checkpoints` (and the FFT) on one side of a split; files under `out`
    (``recon.png``: `figure_rows` frames, `caption` under them).

    `on_batch(x, valid, thin, reconstructions, groups)` sees every batch as evaluated
    (e.g. `depthkit.view.recon.ReconRecorder`)."""
    say = say or (lambda _m: None)
    paths = [Path(c) for c in checkpoints]
    if not paths and not fft:
        raise InputError("nothing to evaluate: give --checkpoint and/or --fft")
    models: list[SeVAE] = []
    configs: list[SeVAEModelConfig] = []
    for p in paths:
        model, cfg = load_model(p)
        models.append(model)
        configs.append(cfg)
    sizes = {m.size for m in models}
    if len(sizes) > 1:
        raise InputError(f"checkpoints were trained at different sizes {sorted(sizes)}; compare models of one size")
    meta = open_store(store, storage_options=storage_options).meta
    if sizes:
        hw = sizes.pop()
        if size is not None and parse_size(size) != hw:
            raise InputError(f"--size {size} differs from the checkpoints' {hw[0]}x{hw[1]}")
    else:
        hw = parse_size(size) if size else (meta.height, meta.width)
    methods = ([FFT] if fft else []) + _method_names(paths, configs)
    # p_min = 0: every labelled thin pixel has nu > 1, so weight > 1 marks the semantic pixels
    ds = StoreDataset(store, split, side, flip=False, weights=WeightConfig(p_min=0), storage_options=storage_options)
    loader = make_loader(ds, batch_size=batch, workers=0, shuffle=False)
    sse: dict[tuple[str, str, str], float] = defaultdict(float)
    pix: dict[tuple[str, str, str], int] = defaultdict(int)
    images: dict[str, int] = defaultdict(int)
    picks: dict[tuple[str, bool], list[dict[str, np.ndarray]]] = defaultdict(list)
    with torch.no_grad():
        for b in loader:
            x, valid, weight = batch_to_input(b, hw, torch.device("cpu"))
            thin = (weight > 1) & valid  # weights come from valid pixels only (`resize_input`)
            recons = {}
            if fft:
                recons[FFT] = fft_baseline(x[:, 0]).unsqueeze(1)
            for name, model in zip(methods[1 if fft else 0 :], models, strict=True):
                recons[name] = model.reconstruct(x)
            groups = [group_of(ds.kinds[int(i[0])]) for i in b["index"]]
            if on_batch is not None:
                on_batch(x, valid, thin, recons, groups)
            for j, g in enumerate(groups):
                images[g] += 1
                for name, r in recons.items():
                    err = (x[j] - r[j]).pow(2)
                    for region, mask in ((REGIONS[0], valid[j]), (REGIONS[1], thin[j])):
                        sse[(g, name, region)] += float(err[mask].sum())
                        pix[(g, name, region)] += int(mask.sum())
                has_thin = bool(thin[j].any())
                bucket = picks[(g, has_thin)]
                if len(bucket) < figure_rows:
                    bucket.append(
                        {
                            "x": x[j, 0].numpy(),
                            "valid": valid[j, 0].numpy(),
                            "thin": thin[j, 0].numpy(),
                            **{n: r[j, 0].numpy() for n, r in recons.items()},
                        }
                    )
    rows = []
    for g in GROUPS:
        if not images[g]:
            continue
        for name in methods:
            for region in REGIONS:
                key = (g, name, region)
                n = pix[key]
                rows.append(
                    ReconRow(
                        group=g,
                        images=images[g],
                        method=name,
                        region=region,
                        pixels=n,
                        mse=sse[key] / n if n else float("nan"),
                        sse_per_image=sse[key] / images[g],
                    )
                )
    md = (
        f"Reconstruction MSE (depth in [0, 1], {hw[0]}x{hw[1]}), {side} side of split {split!r}\n\n"
        + _markdown(rows, methods, "mse")
        + "\n"
        + _markdown(rows, methods, "sse_per_image")
    )
    say(md)
    files: list[Path] = []
    if out is not None:
        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
        with open(outdir / "recon.csv", "w", newline="") as f:
            wr = csv.writer(f)
            wr.writerow(["group", "images", "method", "region", "pixels", "mse", "sse_per_image"])
            for row in rows:
                wr.writerow(
                    [
                        row.group,
                        row.images,
                        row.method,
                        row.region,
                        row.pixels,
                        f"{row.mse:.8g}",
                        f"{row.sse_per_image:.8g}",
                    ]
                )
        (outdir / "recon.md").write_text(md)
        files += [outdir / "recon.csv", outdir / "recon.md"]
        figure_items = _figure_items(picks, figure_rows)
        if figure_items:
            files.append(_save_figure(outdir / "recon.png", figure_items, methods, meta.max_depth_m, hw, caption))
    return ReconResult(rows=rows, methods=methods, markdown=md, files=files)


def _figure_items(
    picks: dict[tuple[str, bool], list[dict[str, np.ndarray]]], n: int
) -> list[tuple[str, dict[str, np.ndarray]]]:
    """Up to `n` (group, frame), real ones first as in the paper's figure, frames with thin obstacles preferred."""
    per_group = {g: [(g, e) for e in picks[(g, True)] + picks[(g, False)]] for g in ("real", "simulated")}
    out: list[tuple[str, dict[str, np.ndarray]]] = []
    if per_group["real"]:
        out.append(per_group["real"][0])
    out += per_group["simulated"][: n - len(out)]
    out += per_group["real"][1 : 1 + n - len(out)]
    return out[:n]


def _save_figure(
    path: Path,
    items: list[tuple[str, dict[str, np.ndarray]]],
    methods: list[str],
    max_depth_m: float,
    hw: tuple[int, int],
    caption: str,
) -> Path:
    """One row per frame: input (thin obstacles outlined in white), then each method's
    reconstruction, in metres on one colour bar; `caption` under the rows."""
    cols = len(methods) + 1
    panel_w = 250
    panel_h = round(panel_w * hw[0] / hw[1]) + 24
    width = cols * panel_w + 150
    lines = textwrap.wrap(caption, width=max(40, width // 8))
    fig = new_figure(width, len(items) * panel_h + 70 + 20 * len(lines))
    axes = fig.subplots(len(items), cols, squeeze=False)
    image = None
    for r, (group, e) in enumerate(items):
        image = show_depth(axes[r, 0], e["x"] * max_depth_m, max_depth_m, e["valid"])
        if e["thin"].any():
            axes[r, 0].contour(e["thin"].astype(np.float32), levels=[0.5], colors="white", linewidths=0.8)
        axes[r, 0].set_ylabel(group, fontsize=FONT_SIZE)
        for c, m in enumerate(methods, start=1):
            show_depth(axes[r, c], np.clip(e[m], 0.0, 1.0) * max_depth_m, max_depth_m, np.ones_like(e["valid"]))
    for c, name in enumerate(["input (thin obstacles outlined)", *methods]):
        axes[0, c].set_title(name, fontsize=FONT_SIZE)
    assert image is not None
    add_depth_colorbar(fig, image, axes, label="depth [m] (black: no depth)")
    title = "Reconstructions from the latent mean: input, then each method"
    fig.suptitle(title, fontsize=FONT_SIZE + 2)
    if caption:
        fig.supxlabel("\n".join(lines), fontsize=FONT_SIZE, color="#8a3b00")
    description = f"{len(items)} frames; columns: input, {', '.join(methods)}; depth in metres"
    return save_figure(path, fig, title=title, description=description + (f". {caption}" if caption else ""))
