"""Pictures: colour-mapped depth, masks and instance maps, and contact sheets of them.

Every picture depthkit writes colours depth through these few functions, so depth looks the
same in previews, training montages and evaluation figures (`depthkit.figures` gives
matplotlib the same colours, and writes every picture with its title in the PNG).
`save_png` writes plain data images (the COCO export's frames).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

__all__ = ["colorize_depth", "colorize_heat", "colorize_instances", "colorize_mask", "grid", "label_tile", "save_png"]


def colorize_depth(depth_m: np.ndarray, max_depth_m: float, valid: np.ndarray | None = None) -> np.ndarray:
    """Turbo colour map (near = red, far = blue), invalid pixels black; returns RGB uint8."""
    valid = (depth_m > 0) if valid is None else valid
    scaled = np.clip(1.0 - depth_m / max_depth_m, 0.0, 1.0)
    rgb = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    rgb = np.ascontiguousarray(rgb)
    rgb[~valid] = 0
    return rgb


def colorize_mask(mask: np.ndarray) -> np.ndarray:
    out = np.zeros((*mask.shape, 3), np.uint8)
    out[mask.astype(bool)] = 255
    return out


def _palette(ids: np.ndarray) -> np.ndarray:
    """A stable muted colour per id (golden-ratio hues)."""
    hue = ((ids.astype(np.float64) * 0.618033988749895) % 1.0 * 179).astype(np.uint8)
    hsv = np.stack([hue, np.full_like(hue, 120), np.full_like(hue, 170)], axis=-1)[None]
    return np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0])


def colorize_instances(instances: np.ndarray, thin_ids: Sequence[int] = ()) -> np.ndarray:
    """Instances in muted colours; thin ones bright yellow with a red outline."""
    ids = np.unique(instances)
    ids = ids[ids > 0]
    lut = np.zeros((int(instances.max(initial=0)) + 1, 3), np.uint8)
    if ids.size:
        lut[ids] = _palette(ids)
    out = lut[instances]
    thin = np.isin(instances, np.asarray(list(thin_ids), dtype=instances.dtype)) & (instances > 0)
    if thin.any():
        out[thin] = (255, 230, 0)
        outline(out, thin)
    return out


def outline(rgb: np.ndarray, mask: np.ndarray, color: tuple[int, int, int] = (255, 0, 0)) -> np.ndarray:
    """Draw the outline of `mask` onto `rgb` in place."""
    m = mask.astype(np.uint8)
    edge = cv2.dilate(m, np.ones((3, 3), np.uint8)) - m
    rgb[edge.astype(bool)] = color
    return rgb


def colorize_heat(values: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """Inferno heat map of non-negative values (e.g. loss weights)."""
    vmax = float(values.max(initial=0.0)) if vmax is None else vmax
    scaled = np.clip(values / vmax, 0, 1) if vmax > 0 else np.zeros_like(values, dtype=np.float64)
    return np.ascontiguousarray(cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1])


def label_tile(rgb: np.ndarray, text: str) -> np.ndarray:
    """`rgb` with `text` on a band above it (`depthkit.figures.draw_label`): the label never hides pixels."""
    from depthkit.figures import draw_label

    return draw_label(rgb, text)


def grid(tiles: Sequence[np.ndarray], columns: int, pad: int = 2) -> np.ndarray:
    """Arrange equally sized RGB tiles into a grid with a dark gap between them."""
    if not tiles:
        raise ValueError("no tiles to arrange")
    h, w = tiles[0].shape[:2]
    rows = (len(tiles) + columns - 1) // columns
    sheet = np.full((rows * (h + pad) + pad, columns * (w + pad) + pad, 3), 32, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, columns)
        y, x = pad + r * (h + pad), pad + c * (w + pad)
        sheet[y : y + h, x : x + w] = tile
    return sheet


def resize(rgb: np.ndarray, height: int) -> np.ndarray:
    if rgb.shape[0] == height:
        return rgb
    width = max(1, round(rgb.shape[1] * height / rgb.shape[0]))
    return np.asarray(cv2.resize(rgb, (width, height), interpolation=cv2.INTER_NEAREST))


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"{path}: could not write PNG")
    return path
