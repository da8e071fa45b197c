"""Points found by image processing: the centroids of dark blobs in rendered images, matched to
the model points they should be.

Extraction (`extract`, one image at a time: image processing is per image): pixels darker than
a threshold (fixed, or Otsu's on the 8-bit image) form the blobs, OpenCV's 8-connected
components (`cv2.connectedComponentsWithStats`); a blob's centroid is weighted by how far below
the threshold each of its pixels is, (t - I), which is zero at the edge, so the centroid moves
continuously with the image (a binary centroid jumps a pixel's worth as pixels flip). A blob
touching the image border is cut: it is reported, not used.

Matching (`match`): the blobs are assigned to the predicted positions (the previous step's
points, or the projections at the start) by `scipy.optimize.linear_sum_assignment` on their
distances; a prediction without a blob within `gate` pixels, matched to a cut blob, or to a
blob of more than `MERGED` times the median area of the matched ones (two discs merged, or a
dark occluder) is lost (NaN). Episode axis first in and out.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

MERGED = 1.8
"""A matched blob of more than this times the median matched area holds more than one disc."""
_FAR = 1e12
FLOOR = 0.01
"""Darkness (intensity) below which a ring pixel weighs nothing: 2.5 grey levels, reached
1.5 px outside the edge of `render.discs` (σ 0.7 px), inside the ring."""
RING = 2
"""Pixels a blob is grown by for its centroid: the edge's spread (`render.discs.EDGE`); a
blur of σ adds ceil(3σ) (`ring_of`)."""


def ring_of(blur: float) -> int:
    """The ring that holds the edge's spread under a defocus blur of σ = blur (px)."""
    return RING + int(np.ceil(3.0 * blur))


def threshold_of(img: Array, threshold: float | None) -> float:
    """The threshold (intensity in [0, 1]): `threshold`, or Otsu's on the 8-bit image if None
    (`discs.threshold = 0`)."""
    if threshold is not None:
        return float(threshold)
    import cv2

    u8 = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    t, _ = cv2.threshold(u8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return (float(t) + 0.5) / 255.0


def blobs(img: Array, threshold: float | None = 0.5, ring: int = RING
          ) -> tuple[Array, Array, NDArray]:
    """The dark blobs of one image (H, W): centroids (M, 2) as (u, v) pixels (centres at
    integer coordinates), areas (M,) in pixels (below the threshold) and whether each touches
    the border (M,). A centroid weighs the pixels of its blob grown by `ring` pixels by their
    darkness below the plane's level (the image's median) less `FLOOR`, (L - FLOOR - I)+: the
    whole of the edge's spread, so the centroid is smooth in the disc's position (weighing the
    blob alone by t - I cuts the edge where it crosses t, and the centroid locks to the
    pixels: its rate was measured 0.75 to 1.35 times the disc's); the floor makes the weight
    zero before the ring ends, so pixels joining the ring as the blob moves add nothing (the
    centroid's central differences jumped by up to 13 % at 1e-3 px without it)."""
    import cv2

    t = threshold_of(img, threshold)
    mask = (img < t).astype(np.uint8)
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return np.empty((0, 2)), np.empty(0), np.empty(0, bool)
    cols = np.flatnonzero(mask.any(axis=0))
    # the components of the box of the dark pixels alone, from an even row and column (the
    # labelling scans 2 x 2 blocks: the whole image's blocks, in its order, so the same labels)
    r0, c0 = rows[0] - rows[0] % 2, cols[0] - cols[0] % 2
    n, box, stats, _ = cv2.connectedComponentsWithStats(
        np.ascontiguousarray(mask[r0:rows[-1] + 1, c0:cols[-1] + 1]), connectivity=8)
    H, W = img.shape
    labels = np.zeros((H, W), box.dtype)
    labels[r0:rows[-1] + 1, c0:cols[-1] + 1] = box
    s = stats[1:].copy()
    s[:, cv2.CC_STAT_LEFT] += c0
    s[:, cv2.CC_STAT_TOP] += r0
    x0, y0 = s[:, cv2.CC_STAT_LEFT], s[:, cv2.CC_STAT_TOP]
    x1, y1 = x0 + s[:, cv2.CC_STAT_WIDTH], y0 + s[:, cv2.CC_STAT_HEIGHT]
    level = _median(img)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring + 1, 2 * ring + 1)) \
        if ring > 0 else None
    sw, cu, cv = np.zeros(n - 1), np.zeros(n - 1), np.zeros(n - 1)
    for i in range(n - 1):
        # blob i grown by the ring lies in its box grown by the ring: its sums there are its
        # sums over the image (np.bincount adds a bin's terms in the pixels' order)
        top, bottom = max(0, y0[i] - ring), min(H, y1[i] + ring)
        left, right = max(0, x0[i] - ring), min(W, x1[i] + ring)
        lab = _grown(labels, k, ring, top, bottom, left, right)
        w = np.clip(level - FLOOR - img[top:bottom, left:right], 0.0, None)
        v, u = np.mgrid[top:bottom, left:right]
        sw[i] = np.bincount(lab.reshape(-1), w.reshape(-1), n)[i + 1]
        cu[i] = np.bincount(lab.reshape(-1), (w * u).reshape(-1), n)[i + 1]
        cv[i] = np.bincount(lab.reshape(-1), (w * v).reshape(-1), n)[i + 1]
    cu, cv = cu / np.where(sw > 0, sw, 1), cv / np.where(sw > 0, sw, 1)
    border = (x0 <= ring) | (y0 <= ring) | (x1 >= W - ring) | (y1 >= H - ring)
    return np.stack([cu, cv], axis=-1), s[:, cv2.CC_STAT_AREA].astype(float), border


def _grown(labels: NDArray, k: NDArray | None, ring: int, top: int, bottom: int, left: int,
           right: int) -> NDArray:
    """The labels grown into the ring (each pixel the largest label within the ring's ellipse:
    blobs farther apart than 2 ring px stay apart) in the window [top, bottom) × [left, right),
    as `cv2.dilate` of the whole image gives them there: it dilates the window with the ring
    around it (the image's own edge where the window reaches it)."""
    import cv2

    if k is None:
        return labels[top:bottom, left:right].astype(np.int64)
    H, W = labels.shape
    t, b = max(0, top - ring), min(H, bottom + ring)
    lt, rt = max(0, left - ring), min(W, right + ring)
    grown = cv2.dilate(labels[t:b, lt:rt].astype(np.float32), k)
    return grown[top - t:bottom - t, left - lt:right - lt].astype(np.int64)


def _median(img: Array) -> float:
    """np.median of the image, without sorting it where more than half of it is one value
    (the plane's, away from the discs: then both middle values are that value) and none is
    NaN (numpy's median is NaN then)."""
    v = img.reshape(-1)
    if v.size > 2:
        for c in (v[0], v[-1], v[v.size // 2]):
            if np.count_nonzero(v == c) > v.size // 2 + 1 and not np.isnan(v).any():
                return float(c)
    return float(np.median(img))


def match(pred: Array, centroids: Array, areas: Array, border: NDArray, gate: float) -> Array:
    """The blob matched to each predicted point (N, 2) (NaN predictions stay lost): its centroid
    (N, 2), NaN where lost (see the module docstring)."""
    from scipy.optimize import linear_sum_assignment

    out = np.full(pred.shape, np.nan)
    known = np.isfinite(pred).all(axis=1)
    if not len(centroids) or not known.any():
        return out
    P = pred[known]
    d = np.linalg.norm(P[:, None, :] - centroids[None], axis=-1)
    rows, cols = linear_sum_assignment(np.where(d <= gate, d, _FAR))
    ok = d[rows, cols] <= gate
    rows, cols = rows[ok], cols[ok]
    if len(cols):
        big = areas[cols] > MERGED * np.median(areas[cols])
        ok = ~border[cols] & ~big
        rows, cols = rows[ok], cols[ok]
    got = np.full(P.shape, np.nan)
    got[rows] = centroids[cols]
    out[known] = got
    return out


def extract(images: Array, pred: Array, threshold: float | None, gate: float,
            ring: int = RING) -> Array:
    """The matched blob centroids (B, N, 2) of images (B, H, W) for predictions (B, N, 2), in
    the images' pixels; NaN where lost. ring: as `blobs`' (wider under a blur)."""
    out = np.full(pred.shape, np.nan)
    for b in range(len(images)):
        c, a, edge = blobs(images[b], threshold, ring)
        out[b] = match(pred[b], c, a, edge, gate)
    return out
