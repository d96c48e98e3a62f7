"""How depth becomes network input: one rule for training and inference alike.

Depth is divided by the store's ``max_depth_m`` into [0, 1]. Invalid pixels get
`INVALID_VALUE` (0.0) both in training and at inference; the loss ignores them through the
valid mask, and a network never sees a different filler value at run time than it was
trained with.
"""

from __future__ import annotations

import numpy as np

__all__ = ["INVALID_VALUE", "normalize_depth"]

INVALID_VALUE = 0.0


def normalize_depth(
    depth_units: np.ndarray,
    valid: np.ndarray,
    depth_unit_m: float,
    max_depth_m: float,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """uint16 store depth (any leading shape) -> float32 in [0, 1], invalid = INVALID_VALUE.

    `out`, a float32 array of the same shape, is filled and returned instead of a new one.
    """
    scale = np.float32(depth_unit_m / max_depth_m)
    out = np.multiply(depth_units, scale, dtype=np.float32, out=out)
    np.minimum(out, np.float32(1.0), out=out)  # uint16 input is never negative
    np.copyto(out, np.float32(INVALID_VALUE), where=~valid)
    return out
