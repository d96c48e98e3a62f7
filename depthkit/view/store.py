"""A store's frames in Rerun: one entity tree per shard, on a frame and a sensor-time timeline.

Per shard (``shards/<id>``): the camera's pinhole (so depth becomes a point cloud in 3-D), and
under it ``depth`` (a depth image in the store's units, metres in the viewer), ``color``
when the shard has it, ``valid`` and ``instances`` as segmentation images (class labels and
thin flags in their annotation contexts) and ``weights``, the seVAE loss weights ν as a heat
map on a fixed log scale (black = 1, brightest = the largest ν the weighting can give): levels
in a segmentation image whose annotation context gives each level's colour and ν.
``sensor_time`` counts from each shard's first frame.

Frames are read in whole zarr shards of 64, as the loaders read them.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from depthkit import viz
from depthkit.label.weights import WeightConfig, thin_rows, thin_weights
from depthkit.store import format as fmt
from depthkit.store.shard import Shard
from depthkit.store.store import Store, open_store
from depthkit.view.errors import ViewError
from depthkit.view.rrd import camera, image_format, log_buffer, parse_frames, recording, require_rerun

__all__ = [
    "ViewSummary",
    "heat_scale",
    "instance_classes",
    "level_classes",
    "view_store",
    "weight_heat",
    "weight_levels",
]

VALID_CLASSES = ((0, "invalid", (0, 0, 0)), (1, "valid", (255, 255, 255)))


@dataclass
class ViewSummary:
    """What a view holds: frames per shard (or episode) and the entity paths written."""

    out: str
    frames: dict[str, int] = field(default_factory=dict)
    entities: list[str] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return sum(self.frames.values())


def heat_scale(config: WeightConfig) -> float:
    """The largest ν the weighting can give: the top of the heat map's scale."""
    return max(config.w_const / (config.p_min + 1), config.nu_min)


def weight_levels(nu: np.ndarray, vmax: float) -> np.ndarray:
    """ν as uint8 heat levels on a log scale: 0 where ν = 1, up to 255 at `vmax`.

    Thin-obstacle weights sit between ν_min (15) and `vmax` (146 by default), so on a log
    scale the common ones are clearly coloured. Most pixels weigh exactly 1 and stay 0;
    only the others are computed.
    """
    nu = np.asarray(nu, np.float32)
    out = np.zeros(nu.shape, np.uint8)
    heavy = np.flatnonzero(nu != 1.0)
    if heavy.size:
        scale = np.float32(np.log(max(vmax, 1.0 + 1e-6)))
        level = np.clip(np.log(np.maximum(nu.reshape(-1)[heavy], 1.0)) / scale, 0.0, 1.0)
        out.reshape(-1)[heavy] = (level * 255).astype(np.uint8)
    return out


def weight_heat(nu: np.ndarray, vmax: float) -> np.ndarray:
    """ν as RGB, in the colours the view gives `weight_levels` (`viz.colorize_heat`'s table)."""
    return _heat_lut()[weight_levels(nu, vmax)]


def level_classes(vmax: float) -> list[tuple[int, str, list[int]]]:
    """The annotation classes of the heat levels: colour and the ν each level stands for."""
    lut = _heat_lut()
    out = [(0, "nu = 1", [int(c) for c in lut[0]])]
    for k in range(1, 256):
        lo, hi = (float(np.exp(np.log(vmax) * j / 255)) for j in (k, k + 1))
        out.append((k, f"nu {lo:.1f}-{hi:.1f}", [int(c) for c in lut[k]]))
    return out


@lru_cache(maxsize=1)
def _heat_lut() -> np.ndarray:
    """`viz.colorize_heat`'s 256 colours, level by level."""
    return viz.colorize_heat(np.arange(256, dtype=np.float64)[None] / 255.0, vmax=1.0)[0]


def instance_classes(ids: np.ndarray, labels: Sequence[str], thin: np.ndarray) -> list[tuple[int, str, list[int]]]:
    """(id, label, colour) per instance: thin ones bright yellow and marked, others in depthkit's palette."""
    ids = np.asarray(ids, np.int64)
    if not ids.size:
        return []
    palette = viz.colorize_instances(ids.astype(np.uint16)[None], ())[0]
    out = []
    for i, label, t, col in zip(ids.tolist(), labels, thin.tolist(), palette, strict=True):
        color = [255, 230, 0] if t else [int(c) for c in col]
        out.append((int(i), f"{label} (thin)" if t else str(label), color))
    return out


def _context(rr: Any, classes: Sequence[tuple[int, str, Sequence[int]]], none: str = "none") -> Any:
    return rr.AnnotationContext(
        [rr.AnnotationInfo(id=0, label=none, color=[0, 0, 0])]
        + [rr.AnnotationInfo(id=i, label=label, color=list(color)) for i, label, color in classes]
    )


class _Objects:
    """A shard's objects table, looked up per frame: thin ids and annotation classes."""

    def __init__(self, shard: Shard, include_proposals: bool) -> None:
        obj = shard.objects()
        self.frame = obj["frame"].astype(np.int64)
        self.instance = obj["instance"].astype(np.int64)
        self.label = np.asarray([str(v) for v in obj["label"].tolist()], dtype=object)
        self.thin = thin_rows(obj, include_proposals=include_proposals)
        order = np.argsort(self.frame, kind="stable")
        self.frame, self.instance, self.label, self.thin = (
            self.frame[order],
            self.instance[order],
            self.label[order],
            self.thin[order],
        )
        self.bounds = np.searchsorted(self.frame, np.arange(shard.n_frames + 1))
        # one context for the whole shard when each id means the same object throughout
        rows = {(i, str(lab), bool(t)) for i, lab, t in zip(self.instance, self.label, self.thin, strict=True)}
        self.consistent = len({r[0] for r in rows}) == len(rows)

    def rows(self, frame: int) -> slice:
        return slice(int(self.bounds[frame]), int(self.bounds[frame + 1]))

    def thin_ids(self, frame: int) -> np.ndarray:
        s = self.rows(frame)
        return np.unique(self.instance[s][self.thin[s]])

    def classes(self, frame: int | None = None) -> list[tuple[int, str, list[int]]]:
        s = slice(None) if frame is None else self.rows(frame)
        ids, first = np.unique(self.instance[s], return_index=True)
        return instance_classes(ids, list(self.label[s][first]), self.thin[s][first])


def _log_shard(
    rec: Any,
    store: Store,
    shard: Shard,
    frames: range,
    entity: str,
    *,
    config: WeightConfig,
    include_proposals: bool,
    progress: Callable[[int], None] | None = None,
) -> int:
    """Log frames `frames` of `shard` under `entity`; returns how many."""
    rr = require_rerun()
    meta = store.meta
    cam = f"{entity}/camera"
    rec.log(cam, camera(shard.intrinsics, meta.width, meta.height), static=True)
    rec.log(f"{cam}/valid", _context(rr, [(1, "valid", (255, 255, 255))]), static=True)
    objects = _Objects(shard, include_proposals)
    if objects.consistent:
        rec.log(f"{cam}/instances", _context(rr, objects.classes()), static=True)
    # the format guarantees depth == 0 exactly where a pixel is invalid, so the valid mask
    # comes from the depth (as the loaders make it) instead of a second decode
    names = ["depth", "instances"] + (["color"] if shard.has("color") else [])
    meter = 1.0 / meta.depth_unit_m
    h, w = meta.height, meta.width
    image_format(
        rec, f"{cam}/depth", "DepthImage", h, w, "L", "U16", meter=meter, depth_range=(0.0, meta.max_depth_m * meter)
    )
    if "color" in names:
        image_format(rec, f"{cam}/color", "Image", h, w, "RGB", "U8")
    image_format(rec, f"{cam}/valid", "SegmentationImage", h, w, "L", "U8")
    image_format(rec, f"{cam}/instances", "SegmentationImage", h, w, "L", "U16")
    # the weights as heat levels with their colours and values in an annotation context:
    # a third of the bytes of an RGB heat map, and the viewer names ν under the cursor
    image_format(rec, f"{cam}/weights", "SegmentationImage", h, w, "L", "U8", opacity=1.0)
    vmax = heat_scale(config)
    rec.log(f"{cam}/weights", _context(rr, level_classes(vmax)[1:], none="nu = 1"), static=True)
    stamps = shard.read(["timestamp_ns"])["timestamp_ns"].astype(np.int64)
    t0 = int(stamps[0]) if stamps.size else 0
    per = fmt.FRAMES_PER_SHARD
    # a block is read when any frame of it is wanted (frame 0 counts: a list, not its truth value)
    blocks = (
        [b for b in range(frames.start // per, -(-frames.stop // per)) if len(_wanted(frames, b, per)) > 0]
        if frames
        else []
    )

    def prepare(block: int) -> tuple[list[int], dict[str, np.ndarray], list[np.ndarray]]:
        """One zarr shard read whole (depthkit's fast block reader, as the loaders read) and its heat maps."""
        arrays = shard.read_block(names, block)
        wanted = _wanted(frames, block, per)
        rows = [i - block * per for i in wanted]
        nu = thin_weights(
            arrays["instances"][rows],
            [objects.thin_ids(i) for i in wanted],
            w_const=config.w_const,
            nu_min=config.nu_min,
            p_min=config.p_min,
        )
        picked = {k: v[rows] for k, v in arrays.items()}
        picked["valid"] = np.greater(picked["depth"], 0).view(np.uint8)
        return wanted, picked, [weight_levels(x, vmax) for x in nu]

    n = 0
    # the next block is read and weighted in a thread while this one is logged
    with ThreadPoolExecutor(1) as pool:
        pending = pool.submit(prepare, blocks[0]) if blocks else None
        for b in range(len(blocks)):
            assert pending is not None
            wanted, arrays, heat = pending.result()
            pending = pool.submit(prepare, blocks[b + 1]) if b + 1 < len(blocks) else None
            for j, i in enumerate(wanted):
                rec.set_time("frame", sequence=i)
                rec.set_time("sensor_time", duration=np.timedelta64(int(stamps[i]) - t0, "ns"))
                log_buffer(rec, f"{cam}/depth", "DepthImage", arrays["depth"][j])
                if "color" in arrays:
                    log_buffer(rec, f"{cam}/color", "Image", arrays["color"][j])
                log_buffer(rec, f"{cam}/valid", "SegmentationImage", arrays["valid"][j])
                if not objects.consistent:
                    rec.log(f"{cam}/instances", _context(rr, objects.classes(i)))
                log_buffer(rec, f"{cam}/instances", "SegmentationImage", arrays["instances"][j])
                log_buffer(rec, f"{cam}/weights", "SegmentationImage", heat[j])
            n += len(wanted)
            if progress is not None:
                progress(len(wanted))
    return n


def _layout(shards: Sequence[tuple[str, bool]]) -> Any:
    """A tab per shard: the 3-D view (the depth as a point cloud) beside each image in its own view.

    Without it the viewer would stack images of one camera in one view.
    """
    rrb = require_rerun().blueprint
    tabs = []
    for sid, color in shards:
        cam = f"{fmt.SHARDS}/{sid}/camera"
        kinds = ["depth", *(["color"] if color else []), "valid", "instances", "weights"]
        images = [rrb.Spatial2DView(origin=f"{cam}/{k}", contents="$origin", name=k) for k in kinds]
        tabs.append(
            rrb.Horizontal(rrb.Spatial3DView(origin=f"{fmt.SHARDS}/{sid}", name="3-D"), rrb.Grid(*images), name=sid)
        )
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=False)


def _wanted(frames: range, block: int, per: int) -> list[int]:
    """The frames of `frames` that lie in zarr shard `block`."""
    lo, hi = max(block * per, frames.start), min((block + 1) * per, frames.stop)
    return [i for i in range(lo, hi) if (i - frames.start) % frames.step == 0]


def _select(store: Store, ids: Sequence[str] | None, root: str) -> list[str]:
    have = store.shard_ids(root)
    if not ids:
        return have
    missing = [i for i in ids if i not in have]
    if missing:
        what = "shard" if root == fmt.SHARDS else "episode shard"
        raise ViewError(f"{store.path}: no {what} {missing[0]!r} (have: {', '.join(have) or 'none'})")
    return list(ids)


def view_store(
    store: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    shards: Sequence[str] | None = None,
    frames: str | None = None,
    episodes: str | None = None,
    weights: WeightConfig | None = None,
    include_proposals: bool = False,
    progress: Callable[[int], None] | None = None,
    on_total: Callable[[int], None] | None = None,
    storage_options: dict[str, Any] | None = None,
) -> ViewSummary:
    """Write the `.rrd` view of a store's frame shards, or with `episodes` of its collision episodes.

    `frames` (``START:STOP``) picks frames within each shard, `episodes` (``START:STOP``,
    ``all``) episodes within each episode shard; `shards` restricts either to those ids.
    `progress` is called with the frames just logged, `on_total` once before the first with
    how many will be (a progress bar's total).
    """
    s = open_store(store, storage_options=storage_options)
    summary = ViewSummary(str(out))
    if episodes is not None:
        from depthkit.view.episodes import episode_frame_count, log_episodes

        ids = _select(s, shards, fmt.EPISODES)
        if not ids:
            raise ViewError(f"{s.path}: has no collision episodes (collect them with 'depthkit episodes collect')")
        if on_total is not None:
            on_total(sum(episode_frame_count(s.shard(sid, fmt.EPISODES), episodes, frames) for sid in ids))
        with recording(out, f"{os.path.basename(str(store).rstrip('/'))} episodes") as rec:
            for sid in ids:
                for name, n in log_episodes(rec, s, s.shard(sid, fmt.EPISODES), episodes, frames).items():
                    summary.frames[name] = n
                    summary.entities.append(name)
                    if progress is not None:
                        progress(n)
        return summary
    ids = _select(s, shards, fmt.SHARDS)
    if not ids:
        hint = " (it has episodes: add --episodes all)" if s.shard_ids(fmt.EPISODES) else ""
        raise ViewError(f"{s.path}: has no frame shards to view{hint}")
    picks = {sid: parse_frames(frames, s.shard(sid).n_frames) for sid in ids}
    if on_total is not None:
        on_total(sum(len(r) for r in picks.values()))
    cfg = weights or WeightConfig()
    with recording(out, os.path.basename(str(store).rstrip("/"))) as rec:
        rec.send_blueprint(_layout([(sid, s.shard(sid).has("color")) for sid in picks]))
        for sid, rng in picks.items():
            entity = f"{fmt.SHARDS}/{sid}"
            summary.frames[sid] = _log_shard(
                rec, s, s.shard(sid), rng, entity, config=cfg, include_proposals=include_proposals, progress=progress
            )
            summary.entities.append(entity)
    return summary
