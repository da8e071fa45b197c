"""The compiled homography warp of the renderer (`render.renderer`): every episode's image in one
call, exact bilinear (or nearest) interpolation of the texture at each pixel's plane point.

Not `cv2.warpPerspective`: OpenCV rounds each source position to 1/32 of a texel before it
interpolates (`INTER_BITS`), so its image is a staircase in the camera's pose below that scale,
and central differences of the rendered intensities (the photometric interaction matrix's
proof, `tests/test_render.py`) would see steps, not the texture's slope. Measured on one core at
320 × 240 (a 512 × 512 float64 texture): this kernel about 1.9 ms an image at B = 1 and B = 64,
OpenCV 3.0 ms in float64 (0.6 ms in float32, quantised as said). A row whose every pixel is
inside the texture (`_interior_row`) takes a two-pass loop of the same arithmetic: about twice
as fast again (0.44 -> 0.22 ms for ViSP's 300 × 220 region, best of 15 on a shared core);
unsigned texel indices (`_bilinear`) a sixth faster again (0.25 -> 0.21 ms, best of 150).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vsexp.geometry.jit import OPTIONS, kernel

_OP_S = 1e-6  # interpreted seconds per scalar operation (as `geometry.kernels`)
_U = numba.uint64  # unsigned texel indices (`_bilinear`)
_MARGIN = 1e-6
"""Texels a row's two end pixels must lie inside the texture's interior by for the whole row to
take the interior loop (`_interior_row`): along a row the texel position is a projective
function of u with no pole between the ends (the third coordinate is affine in u and positive at
both), so it lies between the ends' positions; the margin covers the rounding of the pixels
between (relative 1e-16), so every pixel of such a row is one the per-pixel loop would also
have found inside, with the same arithmetic."""


@numba.njit(**OPTIONS)
def _inside(a, X, Y, Z, u, tw, th):
    """Whether pixel u of the row (X, Y, Z) is in front and _MARGIN inside the texels whose
    bilinear neighbours all exist."""
    z_h = a[2, 0] * u + Z
    if not z_h > 0.0:
        return False
    rz = 1.0 / z_h
    x = (a[0, 0] * u + X) * rz
    y = (a[1, 0] * u + Y) * rz
    return x >= _MARGIN and y >= _MARGIN and x < tw - 1 - _MARGIN and y < th - 1 - _MARGIN


@numba.njit(inline="always", **OPTIONS)
def _blend(t00, t01, t10, t11, fx, fy):
    """The bilinear value at fractions (fx, fy) between the four texels t_rc (the one home of
    the interpolation's arithmetic: every path of the warp blends here)."""
    top = t00 + fx * (t01 - t00)
    bottom = t10 + fx * (t11 - t10)
    return top + fy * (bottom - top)


@numba.njit(inline="always", **OPTIONS)
def _bilinear(tex, x, y):
    """The texture at texel (x, y) whose four neighbours all exist (0 <= x < w - 1, and y so):
    no tests. The indices are unsigned (`_U`; x, y >= 0): numba then
    reads the texels without the test of a negative index."""
    j = int(x)
    i = int(y)
    fx = x - j
    fy = y - i
    r, c = _U(i), _U(j)  # (from the signed: a float's conversion to unsigned is slow)
    return _blend(tex[r, c], tex[r, c + _U(1)], tex[r + _U(1), c], tex[r + _U(1), c + _U(1)],
                  fx, fy)


@numba.njit(**OPTIONS)
def _interior_row(tex, a00, a10, a20, X, Y, Z, col0, row, xs, ys):
    """One row every pixel of which is inside (`_MARGIN`): the per-pixel loop's interior
    arithmetic, operation for operation, in two passes (the texel positions, whose divisions
    the compiler vectorises, then the bilinear reads), about twice as fast."""
    W = row.shape[0]
    for c in range(W):
        u = c + col0
        z_h = a20 * u + Z
        rz = 1.0 / z_h
        xs[c] = (a00 * u + X) * rz
        ys[c] = (a10 * u + Y) * rz
    for c in range(W):
        row[c] = _bilinear(tex, xs[c], ys[c])


@kernel(numba.void(numba.float64[:, ::1], numba.float64[:, :, ::1], numba.boolean,
                   numba.float64, numba.int64, numba.int64, numba.float64[:, :, ::1]),
        compile_s=2,
        interpreted_s=lambda tex, Hinv, nearest, background, row0, col0, out:
        _OP_S * 40 * out.size)
def warp(tex, Hinv, nearest, background, row0, col0, out):
    """out[b, v - row0, u - col0] = the texture at texel Hinv[b] (u, v, 1) (homogeneous; texel
    centres at integer (column, row)), bilinear or `nearest`; `background` where the position
    falls off the texture (blended over the outer half texel, as a constant border) or the
    plane point is behind the camera (the third coordinate, 1/Z up to scale, not positive).
    tex (h, w); Hinv (B, 3, 3), the pixel-to-texel homographies; out (B, H, W), the window of
    the image whose left-top pixel is (u, v) = (col0, row0) (a pixel's value does not depend on
    it)."""
    B, H, W = out.shape
    th, tw = tex.shape
    xs = np.empty(W)
    ys = np.empty(W)
    for b in range(B):
        a = Hinv[b]
        for r in range(H):
            v = r + row0
            X = a[0, 1] * v + a[0, 2]
            Y = a[1, 1] * v + a[1, 2]
            Z = a[2, 1] * v + a[2, 2]
            if not nearest and W > 0 and _inside(a, X, Y, Z, col0, tw, th) and \
                    _inside(a, X, Y, Z, col0 + W - 1, tw, th):
                _interior_row(tex, a[0, 0], a[1, 0], a[2, 0], X, Y, Z, col0, out[b, r], xs, ys)
                continue
            for c in range(W):
                u = c + col0
                x_h = a[0, 0] * u + X
                y_h = a[1, 0] * u + Y
                z_h = a[2, 0] * u + Z
                if not z_h > 0.0:
                    out[b, r, c] = background
                    continue
                rz = 1.0 / z_h
                x = x_h * rz
                y = y_h * rz
                if not (x > -1.0 and x < tw and y > -1.0 and y < th):
                    out[b, r, c] = background
                    continue
                if nearest:
                    j = math.floor(x + 0.5)
                    i = math.floor(y + 0.5)
                    if 0 <= i < th and 0 <= j < tw:
                        out[b, r, c] = tex[i, j]
                    else:
                        out[b, r, c] = background
                    continue
                if x >= 0.0 and y >= 0.0 and x < tw - 1 and y < th - 1:  # inside: no tests
                    out[b, r, c] = _bilinear(tex, x, y)
                    continue
                x0 = math.floor(x)
                y0 = math.floor(y)
                j = int(x0)
                i = int(y0)
                out[b, r, c] = _blend(
                    tex[i, j] if i >= 0 and j >= 0 else background,
                    tex[i, j + 1] if i >= 0 and j + 1 < tw else background,
                    tex[i + 1, j] if i + 1 < th and j >= 0 else background,
                    tex[i + 1, j + 1] if i + 1 < th and j + 1 < tw else background,
                    x - x0, y - y0)
