"""Rendered images of a planar polygon: the binary region a camera sees of a polygon drawn on the
goal's plane Z = 0, batched over episodes, optionally antialiased.

Each pixel's centre (u, v) (integer coordinates, as the camera's) maps to the plane point
p = H⁻¹ (u, v, 1) (H = K [r1 r2 t], the plane-to-image homography); it is inside when p is
inside the polygon (the even-odd rule: a ray from p crosses its edges an odd number of times).
With `samples` = S > 1 the pixel is the fraction of an S × S grid of points spread evenly over
it ((u + (i + ½)/S - ½, ...)) that fall inside: its coverage, the antialiased region. Inside is
1, outside 0 (and a pixel whose ray misses the plane's front is outside), so the image's
intensity moments are the region's moments in pixels (`cv2.moments`; `geometry.polygon` gives
them analytically from the projected vertices, the two agreeing to quantisation).

Image formation (`render.formation`, the textured renderer's, in its order): the region is the
lit target (1, 255 grey levels) on a dark plane (0): illumination gain and offset, an occluding
patch, defocus blur, the sensor's noise, saturation and 8-bit quantisation, each image formed
as its tile is drawn. The default formation changes no pixel, so the region is as it was.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from vsexp.geometry.jit import kernel
from vsexp.render.formation import Formation

Array = NDArray[np.float64]

_OP_S = 1e-6


@kernel(numba.void(numba.float64[:, :, ::1], numba.float64[:, :, ::1], numba.int64,
                   numba.float64[:, :, ::1]),
        compile_s=2,
        interpreted_s=lambda Hinv, V, S, out: _OP_S * 20 * out.size * V.shape[1] * S * S)
def polygon_image(Hinv, V, S, out):
    """out[b, v, u]: the coverage of pixel (u, v) of episode b by the polygon V[b] (N, 2) on the
    plane (vertices (X, Y), m, in order), sampled at S × S points. Hinv (B, 3, 3): pixel ->
    plane point (X, Y, 1), homogeneous; out (B, H, W)."""
    B, H, W = out.shape
    N = V.shape[1]
    for b in range(B):
        a = Hinv[b]
        for v in range(H):
            for u in range(W):
                hits = 0
                for i in range(S):
                    for j in range(S):
                        uu = u + (j + 0.5) / S - 0.5
                        vv = v + (i + 0.5) / S - 0.5
                        zh = a[2, 0] * uu + a[2, 1] * vv + a[2, 2]
                        if not zh > 0.0:
                            continue
                        x = (a[0, 0] * uu + a[0, 1] * vv + a[0, 2]) / zh
                        y = (a[1, 0] * uu + a[1, 1] * vv + a[1, 2]) / zh
                        inside = False
                        k0 = N - 1
                        for k in range(N):
                            xk, yk = V[b, k, 0], V[b, k, 1]
                            x0, y0 = V[b, k0, 0], V[b, k0, 1]
                            if (yk > y) != (y0 > y):
                                xc = xk + (y - yk) * (x0 - xk) / (y0 - yk)
                                if x < xc:
                                    inside = not inside
                            k0 = k
                        if inside:
                            hits += 1
                out[b, v, u] = hits / (S * S)


def render_polygon(K: Array, T_c_g: Array, vertices: Array, width: int, height: int,
                   samples: int = 1, tile: int = 16, formation: Formation | None = None,
                   noise: Array | None = None) -> Array:
    """Images (B, height, width) of the polygons `vertices` (B, N, 2) (goal-frame (X, Y) on
    its plane Z = 0, in order) seen by cameras K (B, 3, 3) at poses T_c_g (B, 4, 4): 1 inside,
    0 outside, the coverage of S × S = samples² points a pixel at the edge; then formed by
    `formation` (None: none) with `noise` (B, height, width) in intensity units (1 / 255 a grey
    level; None: none) added before saturation; `tile` episodes at a time."""
    from vsexp.render.renderer import _inverse3, homographies

    Hinv = _inverse3(homographies(np.asarray(K, float), np.asarray(T_c_g, float), np.eye(3)))
    Hinv = np.where(np.isfinite(Hinv), Hinv, 0.0)  # an episode seeing no plane: all outside
    V = np.array(np.broadcast_to(vertices, (len(Hinv), *np.shape(vertices)[-2:])),
                 dtype=float, order="C")
    B = len(Hinv)
    out = np.empty((B, int(height), int(width)))
    step = max(1, int(tile))
    for b0 in range(0, B, step):
        rows = slice(b0, min(B, b0 + step))
        polygon_image(Hinv[rows], V[rows], max(1, int(samples)), out[rows])
        if formation is not None or noise is not None:
            (formation or Formation()).apply(out[rows], None if noise is None else noise[rows])
    return out


def image_moments(images: Array, order: int, fpix: Array, u0: Array, v0: Array) -> Array:
    """The raw moments (B, K) (`geometry.polygon.moment_index(order)`) of images (B, H, W) as
    intensity-weighted regions in normalised coordinates x = (u - u0) / f, y = (v - v0) / f
    (each pixel of area 1 / f², at its centre); fpix, u0, v0 (B,) or scalars."""
    from vsexp.geometry.polygon import moment_index

    B, H, W = images.shape

    def col(x):
        return np.broadcast_to(np.asarray(x, float).reshape(-1), (B,))[:, None]

    f = col(fpix)
    x = (np.arange(W)[None, :] - col(u0)) / f  # (B, W)
    y = (np.arange(H)[None, :] - col(v0)) / f  # (B, H)
    xp = [np.ones_like(x)]
    yp = [np.ones_like(y)]
    for _ in range(order):
        xp.append(xp[-1] * x)
        yp.append(yp[-1] * y)
    out = np.empty((B, len(moment_index(order))))
    for k, (p, q) in enumerate(moment_index(order)):
        rows = np.sum(images * xp[p][:, None, :], axis=2)  # (B, H)
        out[:, k] = np.sum(rows * yp[q], axis=1) / (f[:, 0] * f[:, 0])
    return out
