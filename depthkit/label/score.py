"""How good the thin-structure proposals are, measured against the truth a store holds.

`score_store` runs the proposer (`thin_candidates`) on frames whose thin instances are known
(simulated frames: thin by the object's true cross-section) and compares. The proposer sees
depth alone, the valid pixels of the stored frame (or of the frame after `SensorNoise`, with
``sensor_noise=True``); the instances are only read to score it.

What counts as truth: the valid pixels of each thin instance, an instance when it has at least
`min_pixels` of them (the proposer's own floor, the paper's p_min: smaller ones carry no
weight in the loss and cannot be proposed). A proposal finds a true instance when their masks
overlap with IoU >= `iou` (0.5), one to one, best pairs first. Instance precision is the share
of proposals that found an instance, recall the share of instances found; pixel precision and
recall compare the union of proposed pixels with the union of true thin pixels. Every figure
is kept per distance band (an instance's band is its median depth, a pixel's its own depth)
and per group (the preset of a simulated world, otherwise the shard's kind).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from depthkit.label.candidates import DEFAULT_MAX_WIDTH_M, thin_candidates
from depthkit.label.errors import LabelError
from depthkit.label.weights import is_proposal
from depthkit.store.shard import Shard
from depthkit.store.store import Store

__all__ = [
    "DEFAULT_BANDS_M",
    "FrameScore",
    "ScoreConfig",
    "ScoreReport",
    "Tally",
    "match_instances",
    "score_frame",
    "score_store",
    "shard_group",
]

DEFAULT_BANDS_M = (3.0, 6.0, 10.0)  # upper edges: < 3 m, 3-6 m, 6-10 m


@dataclass(frozen=True)
class ScoreConfig:
    """What the proposer is run with, and how it is judged."""

    max_width_m: float = DEFAULT_MAX_WIDTH_M
    min_pixels: int = 40
    iou: float = 0.5
    sensor_noise: bool = False
    seed: int = 0
    frames_per_shard: int | None = None  # evenly spread; None: every frame
    bands_m: tuple[float, ...] = DEFAULT_BANDS_M
    proposer: dict[str, Any] = field(default_factory=dict)  # keyword arguments of `thin_candidates`

    def __post_init__(self) -> None:
        if not np.isfinite(self.max_width_m) or self.max_width_m <= 0:
            raise LabelError(f"--max-width-m must be a positive number of metres, got {self.max_width_m}")
        if self.min_pixels < 1:
            raise LabelError(f"--min-pixels must be at least 1, got {self.min_pixels}")
        if not 0 < self.iou <= 1:
            raise LabelError(f"--iou must be in (0, 1], got {self.iou}")
        if self.frames_per_shard is not None and self.frames_per_shard < 1:
            raise LabelError(f"--frames must be at least 1, got {self.frames_per_shard}")
        edges = np.asarray(self.bands_m, np.float64)
        if not edges.size or not np.all(np.isfinite(edges)) or np.any(np.diff(edges) <= 0) or edges[0] <= 0:
            raise LabelError(f"distance bands must be increasing positive metres, got {self.bands_m}")

    def band_names(self) -> list[str]:
        edges = [0.0, *self.bands_m]
        names = [f"{lo:g}-{hi:g} m" for lo, hi in itertools.pairwise(edges)]
        return [*names, f">= {self.bands_m[-1]:g} m"]


@dataclass
class Tally:
    """Counts from which precision and recall follow; they add over frames, bands and groups."""

    instances: int = 0  # true thin instances
    found: int = 0  # of them, matched by a proposal
    proposals: int = 0
    correct: int = 0  # proposals that matched an instance
    true_pixels: int = 0
    proposed_pixels: int = 0
    overlap_pixels: int = 0  # proposed pixels that are true thin pixels

    def add(self, other: Tally) -> None:
        for name, value in asdict(other).items():
            setattr(self, name, getattr(self, name) + value)

    @staticmethod
    def _ratio(a: int, b: int) -> float:
        return a / b if b else float("nan")

    @property
    def precision(self) -> float:
        return self._ratio(self.correct, self.proposals)

    @property
    def recall(self) -> float:
        return self._ratio(self.found, self.instances)

    @property
    def pixel_precision(self) -> float:
        return self._ratio(self.overlap_pixels, self.proposed_pixels)

    @property
    def pixel_recall(self) -> float:
        return self._ratio(self.overlap_pixels, self.true_pixels)

    def to_dict(self) -> dict[str, float | int | None]:
        out: dict[str, float | int | None] = dict(asdict(self))
        for name in ("precision", "recall", "pixel_precision", "pixel_recall"):
            value = getattr(self, name)
            out[name] = None if np.isnan(value) else round(value, 4)
        return out


@dataclass
class FrameScore:
    """One frame's tallies per band, and its masks for a picture."""

    bands: list[Tally]
    depth_m: np.ndarray  # what the proposer saw (0 where invalid)
    hit: np.ndarray  # true thin pixels of found instances
    miss: np.ndarray  # true thin pixels of instances not found
    false_alarm: np.ndarray  # pixels of proposals that found nothing

    @property
    def total(self) -> Tally:
        t = Tally()
        for b in self.bands:
            t.add(b)
        return t


def match_instances(truth: np.ndarray, proposed: np.ndarray, iou: float) -> dict[int, int]:
    """True instance -> proposal, one to one, for pairs with mask IoU >= `iou`, best first.

    `truth` and `proposed` are (H, W) label images with 0 for none."""
    t, p = truth.ravel().astype(np.int64), proposed.ravel().astype(np.int64)
    both = (t > 0) & (p > 0)
    if not both.any():
        return {}
    t_area = np.bincount(t)
    p_area = np.bincount(p)
    pairs, inter = np.unique(np.stack([t[both], p[both]]), axis=1, return_counts=True)
    scores = inter / (t_area[pairs[0]] + p_area[pairs[1]] - inter)
    matched: dict[int, int] = {}
    used: set[int] = set()
    for k in np.argsort(-scores, kind="stable"):
        if scores[k] < iou:
            break
        a, b = int(pairs[0, k]), int(pairs[1, k])
        if a in matched or b in used:
            continue
        matched[a] = b
        used.add(b)
    return matched


def _band_of(depth: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.searchsorted(edges, depth, side="right")


def score_frame(
    depth_m: np.ndarray, truth: np.ndarray, fx: float, cfg: ScoreConfig, max_depth_m: float | None = None
) -> FrameScore:
    """Proposals on `depth_m` (0 where invalid) against `truth` ((H, W), 1..n per true thin instance)."""
    proposed, _ = thin_candidates(
        depth_m, fx, max_width_m=cfg.max_width_m, min_pixels=cfg.min_pixels, max_depth_m=max_depth_m, **cfg.proposer
    )
    valid = depth_m > 0 if max_depth_m is None else (depth_m > 0) & (depth_m <= max_depth_m)
    truth = np.where(valid, truth, 0)
    sizes = np.bincount(truth.ravel(), minlength=1)
    small = np.flatnonzero(sizes < cfg.min_pixels)
    truth = np.where(np.isin(truth, small[small > 0]), 0, truth)
    matched = match_instances(truth, proposed, cfg.iou)
    edges = np.asarray(cfg.bands_m, np.float64)
    n_bands = len(edges) + 1
    bands = [Tally() for _ in range(n_bands)]

    t_ids = np.unique(truth[truth > 0])
    for k in t_ids:
        b = int(_band_of(np.median(depth_m[truth == k]), edges))
        bands[b].instances += 1
        bands[b].found += int(int(k) in matched)
    good = set(matched.values())
    p_ids = np.unique(proposed[proposed > 0])
    for k in p_ids:
        b = int(_band_of(np.median(depth_m[proposed == k]), edges))
        bands[b].proposals += 1
        bands[b].correct += int(int(k) in good)
    pixel_band = _band_of(depth_m, edges)
    is_true, is_prop = truth > 0, proposed > 0
    for name, mask in (("true_pixels", is_true), ("proposed_pixels", is_prop), ("overlap_pixels", is_true & is_prop)):
        counts = np.bincount(pixel_band[mask], minlength=n_bands)
        for b in range(n_bands):
            setattr(bands[b], name, int(counts[b]))

    found_ids = np.fromiter(matched.keys(), np.int64, len(matched))
    hit = np.isin(truth, found_ids) & is_true
    return FrameScore(
        bands=bands,
        depth_m=depth_m,
        hit=hit,
        miss=is_true & ~hit,
        false_alarm=is_prop & ~np.isin(proposed, np.fromiter(good, np.int64, len(good))),
    )


def shard_group(shard: Shard) -> str:
    """The preset of a simulated world, otherwise the shard's kind."""
    world = shard.extra.get("config", {}).get("world", {}) if isinstance(shard.extra.get("config"), dict) else {}
    preset = world.get("preset") if isinstance(world, dict) else None
    return str(preset) if preset else shard.kind


@dataclass
class ScoreReport:
    """Tallies per group and band, the frames scored, and the frames kept for pictures."""

    config: ScoreConfig
    groups: dict[str, list[Tally]] = field(default_factory=dict)
    frames: int = 0
    pictures: list[tuple[str, int, FrameScore]] = field(default_factory=list)

    def band_total(self, bands: Sequence[int] | None = None, group: str | None = None) -> Tally:
        """The sum over `bands` (all when None) of `group` (all when None)."""
        t = Tally()
        for name, tallies in self.groups.items():
            if group is not None and name != group:
                continue
            for b, tally in enumerate(tallies):
                if bands is None or b in bands:
                    t.add(tally)
        return t

    def to_dict(self) -> dict[str, Any]:
        names = self.config.band_names()
        return {
            "config": asdict(self.config),
            "frames": self.frames,
            "groups": {
                g: {"all": self.band_total(group=g).to_dict()}
                | {names[b]: t.to_dict() for b, t in enumerate(ts) if t.instances or t.proposals}
                for g, ts in self.groups.items()
            },
            "all": {"all": self.band_total().to_dict()}
            | {names[b]: self.band_total([b]).to_dict() for b in range(len(names))},
        }


def _frames_of(n: int, per_shard: int | None) -> np.ndarray:
    if per_shard is None or per_shard >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, per_shard).round().astype(np.int64))


def _truth_ids(shard: Shard) -> dict[int, np.ndarray]:
    """frame -> instance ids of its true thin instances (proposal rows never count)."""
    obj = shard.objects()
    keep = obj["thin"].astype(bool) & ~is_proposal(obj["label"])
    out: dict[int, list[int]] = {}
    for f, k in zip(obj["frame"][keep].astype(np.int64), obj["instance"][keep].astype(np.int64), strict=True):
        out.setdefault(int(f), []).append(int(k))
    return {f: np.asarray(ks, np.int64) for f, ks in out.items()}


def scorable_shards(store: Store, shard_ids: Sequence[str] | None = None) -> list[str]:
    """Shards with true thin instances: what `score_store` can score."""
    ids = list(shard_ids) if shard_ids else store.shard_ids()
    return [sid for sid in ids if store.shard(sid).labeled_frames() > 0]


def score_store(
    store: Store,
    cfg: ScoreConfig | None = None,
    shard_ids: Sequence[str] | None = None,
    *,
    pictures: int = 0,
    on_frame: Callable[[], None] | None = None,
) -> ScoreReport:
    """Score the proposer on the labelled shards of `store` (or `shard_ids`), keeping `pictures` frames."""
    from depthkit.sim.noise import apply_sensor_noise

    cfg = cfg or ScoreConfig()
    ids = scorable_shards(store, shard_ids)
    if not ids:
        raise LabelError(f"{store.path}: no shard holds true thin instances to score proposals against")
    report = ScoreReport(cfg)
    max_depth = store.meta.max_depth_m
    wanted = {sid: _frames_of(store.shard(sid).n_frames, cfg.frames_per_shard) for sid in ids}
    n_total = sum(len(f) for f in wanted.values())
    keep_at = set(_frames_of(n_total, pictures).tolist()) if pictures > 0 else set()
    seen = 0
    for sid in ids:
        shard = store.shard(sid)
        truth_of = _truth_ids(shard)
        tallies = report.groups.setdefault(shard_group(shard), [Tally() for _ in range(len(cfg.bands_m) + 1)])
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, *sid.encode()]))
        frames = wanted[sid]
        for block in np.unique(frames // 64):
            data = shard.read_block(["depth", "valid", "instances"], int(block))
            depth = data["depth"].astype(np.float32) * np.float32(store.meta.depth_unit_m)
            for f in frames[frames // 64 == block]:
                j = int(f - block * 64)
                inst = data["instances"][j].astype(np.int64)
                thin = truth_of.get(int(f), np.zeros(0, np.int64))
                d, valid = depth[j], data["valid"][j].astype(bool) & (depth[j] > 0)
                if cfg.sensor_noise:
                    d, noisy_valid = apply_sensor_noise(d, inst, shard.intrinsics.fx, thin.tolist(), rng, max_depth)
                    valid &= noisy_valid
                d = np.where(valid, d, 0.0).astype(np.float32)
                truth = np.where(np.isin(inst, thin), inst, 0)
                fs = score_frame(d, truth, shard.intrinsics.fx, cfg, max_depth)
                for b, t in enumerate(fs.bands):
                    tallies[b].add(t)
                if seen in keep_at:
                    report.pictures.append((sid, int(f), fs))
                seen += 1
                report.frames += 1
                if on_frame is not None:
                    on_frame()
    return report
