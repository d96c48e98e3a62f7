"""Thin-structure candidates from one depth image, depth alone.

A thin obstacle in a depth image is a narrow band of pixels nearer than what lies beside it.
`thin_candidates` finds them in four steps, each a few whole-image passes:

1. Depth-continuous regions: the pixels with depth within range that are not on the far side
   of a depth jump larger than ``jump_abs + jump_rel * depth`` (the jump cuts a rod off the
   wall behind it). Pixels at the sensor's range limit are background: in simulation they are
   the sky, on a real sensor no reading.
2. Narrow parts: a morphological opening with a disc as wide as the threshold (in pixels at a
   pixel's depth) removes exactly the parts too narrow to hold the disc. Disc sizes are
   rounded up to a short ladder, each opening is computed only around the pixels of its size.
3. Components: 8-connected groups of narrow pixels of at least `min_pixels`.
4. Cross-section: twice the largest inscribed radius of each component (the rule of
   `depthkit.label.width`), measured on its own bounding box, at its median depth; kept when
   below `max_width_m`.
"""

from __future__ import annotations

import cv2
import numpy as np

from depthkit.label.width import in_range

__all__ = ["DEFAULT_MAX_WIDTH_M", "DISC_LADDER", "thin_candidates"]

DEFAULT_MAX_WIDTH_M = 0.05
MAX_DISC = 63  # pixels; wider thresholds (objects nearer than ~20 cm at 270x480) are clipped
# disc sizes an opening is computed with: a pixel's size is rounded up to the next rung
# (at most 20 % wider than asked; the cross-section of step 4 is exact)
DISC_LADDER = np.array([2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 17, 20, 24, 29, 35, 42, 50, 63], np.int32)


def _far_side_of_jumps(depth: np.ndarray, ok: np.ndarray, jump_rel: float, jump_abs: float) -> np.ndarray:
    """Pixels on the far side of a depth discontinuity with one of their 8 neighbours.

    p is on the far side of q when d(p) - d(q) > jump_abs + jump_rel * d(q), that is when
    its nearest neighbour is nearer than (d(p) - jump_abs) / (1 + jump_rel): one 3x3 minimum.
    Diagonal neighbours count too: otherwise a diagonal step joins a rod to what is behind it."""
    far = np.float32(1e30)  # no depth: never the nearer one (cv2's own border is FLT_MAX)
    nearest = np.minimum(cv2.erode(np.where(ok, depth, far), np.ones((3, 3), np.uint8)), far)
    return ok & (nearest * np.float32(1.0 + jump_rel) + np.float32(jump_abs) < depth)


def _beside_counts(
    comp: np.ndarray,
    narrow: np.ndarray,
    depth: np.ndarray,
    ok: np.ndarray,
    beyond: np.ndarray,
    mean_z: np.ndarray,
    jump_rel: float,
    jump_abs: float,
    max_depth_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Per piece: (pixels around it, outside every piece, that tell; those of them not behind it).

    A thin obstacle has background beside it along its length; a sliver cut from the edge of
    a large surface has that surface beside it. A neighbour without depth tells nothing; one
    beyond the range limit is behind, unless the piece itself is too near the limit for the
    background to be told from it. A pixel beside two pieces counts for the higher-numbered."""
    n = mean_z.size
    grown = cv2.dilate(comp.astype(np.float32), np.ones((3, 3), np.uint8))
    ring = np.flatnonzero((grown > 0) & ~narrow)
    owner = grown.ravel()[ring].astype(np.int64)
    z_own = mean_z[owner]
    limit = z_own + jump_abs + jump_rel * z_own
    ok_r, beyond_r = ok.ravel()[ring], beyond.ravel()[ring]
    known = ok_r | (beyond_r & (limit < max_depth_m))
    near = ok_r & (depth.ravel()[ring] <= limit)
    total = np.bincount(owner, weights=known.astype(np.float64), minlength=n)
    return total, np.bincount(owner, weights=near.astype(np.float64), minlength=n)


# rung of every whole-pixel disc size 0..MAX_DISC (-1: no opening needed, sizes 0 and 1)
_RUNG_OF_SIZE = np.where(np.arange(MAX_DISC + 1) > 1, np.searchsorted(DISC_LADDER, np.arange(MAX_DISC + 1)), -1)


def _narrow_parts(
    region: np.ndarray, depth: np.ndarray, fx: float, max_width_m: float, slack_px: int = 1
) -> np.ndarray:
    """Pixels of `region` in a part narrower than `max_width_m` at their own depth."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        size = np.minimum(np.ceil(np.float32(max_width_m * fx) / depth) + slack_px, MAX_DISC)
    size[~region] = 0
    rung = _RUNG_OF_SIZE[size.astype(np.intp)]
    present = np.flatnonzero(np.bincount(rung.ravel() + 1, minlength=len(DISC_LADDER) + 1)[1:])
    narrow = np.zeros(region.shape, dtype=bool)
    mask = region.view(np.uint8)
    h, w = region.shape
    for r in present:
        k = int(DISC_LADDER[r])
        here = rung == r
        rows, cols = np.flatnonzero(here.any(axis=1)), np.flatnonzero(here.any(axis=0))
        # the opening at a pixel depends on the mask within k of it: crop with that margin
        y0, y1 = max(int(rows[0]) - 2 * k, 0), min(int(rows[-1]) + 2 * k + 1, h)
        x0, x1 = max(int(cols[0]) - 2 * k, 0), min(int(cols[-1]) + 2 * k + 1, w)
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        # outside the crop counts as the mask goes on (cv2's default border), as at the image's edge
        opened = cv2.morphologyEx(mask[y0:y1, x0:x1], cv2.MORPH_OPEN, disc).view(bool)
        narrow[y0:y1, x0:x1] |= here[y0:y1, x0:x1] & ~opened
    return narrow


def _merge_pieces(
    ys: np.ndarray,
    xs: np.ndarray,
    piece: np.ndarray,
    keep: np.ndarray,
    mean_z: np.ndarray,
    cell_px: int,
    depth_tol: float,
) -> tuple[np.ndarray, int]:
    """One number per thin structure from its pieces: (structure of each component, count).

    Sensors drop pixels of thin objects in blotches, so one rod arrives as pieces. Two kept
    pieces are one structure when they have pixels in the same or in neighbouring cells of a
    `cell_px` grid (so pieces under `cell_px` apart always meet) and their mean depths agree
    within `depth_tol` (relative); structures are what these links connect.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = keep.size
    sel = keep[piece]
    gy, gx, p = ys[sel] // cell_px, xs[sel] // cell_px, piece[sel]
    if not p.size:
        return np.zeros(n, np.int64), 0
    n_gx = int(gx.max()) + 3
    cell = (gy + 1) * n_gx + (gx + 1)  # one cell of margin all round: neighbours never wrap
    table = np.unique(cell.astype(np.int64) * n + p)
    t_cell, t_piece = table // n, table % n
    a_list, b_list = [], []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if (dy, dx) < (0, 0):
                continue  # each pair of cells once
            want = t_cell + dy * n_gx + dx
            lo, hi = np.searchsorted(t_cell, want, "left"), np.searchsorted(t_cell, want, "right")
            count = hi - lo
            src = np.repeat(np.arange(t_cell.size), count)
            dst = np.repeat(lo - np.cumsum(count) + count, count) + np.arange(int(count.sum()))
            a_list.append(t_piece[src])
            b_list.append(t_piece[dst])
    a, b = np.concatenate(a_list), np.concatenate(b_list)
    za, zb = mean_z[a], mean_z[b]
    link = (a != b) & (np.abs(za - zb) <= depth_tol * np.minimum(za, zb))
    graph = coo_matrix((np.ones(int(link.sum()), np.int8), (a[link], b[link])), shape=(n, n))
    _, root = connected_components(graph, directed=False)
    pieces = np.flatnonzero(keep)
    structure = np.zeros(n, np.int64)
    if pieces.size:
        _, structure[pieces] = np.unique(root[pieces], return_inverse=True)
        structure[pieces] += 1
    return structure, int(structure.max(initial=0))


def thin_candidates(
    depth_m: np.ndarray,
    fx: float,
    *,
    max_width_m: float = DEFAULT_MAX_WIDTH_M,
    min_pixels: int = 40,
    max_depth_m: float | None = None,
    jump_rel: float = 0.08,
    jump_abs: float = 0.05,
    cell_px: int = 14,
    depth_tol: float = 0.3,
    min_fragment: int = 1,
    max_beside: float = 0.35,
    slack_px: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Thin-structure candidates of one depth image: (labels (H, W) uint16 1..n, widths_m (n,))."""
    depth_m = np.ascontiguousarray(depth_m, dtype=np.float32)
    ok = in_range(depth_m, max_depth_m)
    beyond = np.zeros(depth_m.shape, bool) if max_depth_m is None else depth_m >= np.float32(max_depth_m)
    ok &= ~beyond
    region = ok & ~_far_side_of_jumps(depth_m, ok, jump_rel, jump_abs)
    narrow = _narrow_parts(region, depth_m, fx, max_width_m, slack_px)
    labels = np.zeros(depth_m.shape, np.uint16)
    none = (labels, np.zeros(0, np.float32))
    n, comp = cv2.connectedComponents(narrow.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return none
    pix = np.flatnonzero(narrow)
    ys, xs = np.divmod(pix, depth_m.shape[1])
    piece = comp.ravel()[pix].astype(np.int64)
    area = np.bincount(piece, minlength=n)
    zsum = np.bincount(piece, weights=depth_m.ravel()[pix].astype(np.float64), minlength=n)
    mean_z = zsum / np.maximum(area, 1)
    ring, beside = _beside_counts(
        comp, narrow, depth_m, ok, beyond, mean_z, jump_rel, jump_abs, np.inf if max_depth_m is None else max_depth_m
    )
    keep = (area >= min_fragment) & (beside <= max_beside * ring)
    keep[0] = False
    piece_label, n_structures = _merge_pieces(ys, xs, piece, keep, mean_z, cell_px, depth_tol)
    if not n_structures:
        return none
    sizes = np.bincount(piece_label, weights=area, minlength=n_structures + 1)
    s_ring = np.bincount(piece_label, weights=ring, minlength=n_structures + 1)
    s_beside = np.bincount(piece_label, weights=beside, minlength=n_structures + 1)
    big = np.flatnonzero((sizes[1:] >= min_pixels) & (s_beside[1:] <= max_beside * s_ring[1:])) + 1
    if not big.size:
        return none
    # cross-sections: one distance transform of the narrow pixels (their pieces do not touch)
    dist = cv2.distanceTransform(narrow.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)
    inscribed = np.zeros(n_structures + 1, np.float64)
    np.maximum.at(inscribed, piece_label[piece], dist.ravel()[pix])
    s_zsum = np.bincount(piece_label, weights=zsum, minlength=n_structures + 1)
    z = s_zsum[big] / sizes[big]
    # a band of w whole pixels has its largest distance ceil(w / 2): 2 d - 1 is w, or w - 1 when even
    width_px = 2.0 * inscribed[big] - 1.0
    ok_width = np.maximum(width_px - slack_px, 1.0) * z / float(fx) < max_width_m
    chosen = big[ok_width]
    widths = (width_px * z / float(fx))[ok_width]
    if not chosen.size:
        return none
    lut = np.zeros(n_structures + 1, np.uint16)
    lut[chosen] = np.arange(1, chosen.size + 1, dtype=np.uint16)
    return lut[piece_label][comp], widths.astype(np.float32)
