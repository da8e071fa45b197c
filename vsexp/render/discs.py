"""Rendered images of a disc target: dark discs of radius r (metres) centred on the target's
points on a light plane (the goal's Z = 0), drawn analytically per pixel, batched over episodes,
then formed as every rendered image (`render.formation`: gain and offset, occluder, blur, noise,
saturation, 8-bit).

Analytic, not a texture through the warp: each episode's target points are its own (a sweep over
target.side moves them), and the edge is exact at any distance. A pixel's plane point is
p = H⁻¹ (u, v, 1) (H = K [r1 r2 t], the plane-to-image homography); its intensity ramps from
DARK to LIGHT across the disc's edge as a Gaussian-spread edge of σ `EDGE` pixels,
Φ((d - r) / (σ ρ)), d the plane distance to the nearest disc centre and ρ = sqrt|det ∂p/∂(u, v)|
the pixel's footprint on the plane (metres). The image is a smooth function of the pose (its
centroids' central differences are the feature's proof: `tests/test_discs.py`). Pixels whose ray
misses the plane's front are LIGHT as well (an infinite light plane).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from vsexp.geometry.jit import OPTIONS, kernel
from vsexp.render.formation import Formation

Array = NDArray[np.float64]

LIGHT, DARK = 0.8, 0.2
"""The plane's and the discs' intensities (in [0, 1]): room for noise and a gain either way."""
EDGE = 0.7
"""The σ (px) of the optics' Gaussian spread across a disc's edge: the image of the edge is
Φ((d - r) / (σ ρ)). A sharper edge (a one-pixel linear ramp was tried) aliases at the pixel
grid, and the centroid locks to the pixels (its rate measured 0.75 to 1.35 times the disc's,
for 8 to 16 px radii); at 0.7 px the grid's aliasing is exp(-2π²σ²) ≈ 6e-5 of the edge."""
_SQRT2 = math.sqrt(2.0)
_OP_S = 1e-6


TILE = 16
"""Pixels a side of the squares `disc_image` tests whole: a square whose every pixel lies farther
than `_FAR_Z` edge spreads outside every disc is the plane's value, without a pixel's sums."""
_FAR_Z = 6.5
"""The erf argument beyond which a tile is plain: erf(z) is exactly 1 from z = 6 (the C
library's, which both the compiled and the interpreted kernel call), the half unit covering the
bound's own rounding (a part in 1e15 of a pixel's footprint)."""


@numba.njit(**OPTIONS)
def _pixel(a, C, r, edge, light, dark, u, v):
    """The disc target's intensity at pixel (u, v) (see `disc_image`)."""
    N = C.shape[0]
    xh = a[0, 0] * u + a[0, 1] * v + a[0, 2]
    yh = a[1, 0] * u + a[1, 1] * v + a[1, 2]
    zh = a[2, 0] * u + a[2, 1] * v + a[2, 2]
    if not zh > 0.0:
        return light
    x = xh / zh
    y = yh / zh
    # the footprint: the plane map's Jacobian at the pixel
    xu = (a[0, 0] - x * a[2, 0]) / zh
    yu = (a[1, 0] - y * a[2, 0]) / zh
    xv = (a[0, 1] - x * a[2, 1]) / zh
    yv = (a[1, 1] - y * a[2, 1]) / zh
    rho = math.sqrt(abs(xu * yv - xv * yu))
    dmin = 1e300
    for n in range(N):
        dx = x - C[n, 0]
        dy = y - C[n, 1]
        d = math.sqrt(dx * dx + dy * dy)
        if d < dmin:
            dmin = d
    f = 0.5 * (1.0 + math.erf((dmin - r) / (_SQRT2 * edge * rho))) if rho > 0.0 else 1.0
    return dark + (light - dark) * f


@numba.njit(**OPTIONS)
def _plain(a, C, r, edge, u0, u1, v0, v1):
    """Whether every pixel of the square [u0, u1] × [v0, v1] is the plane's value: the plane
    is in front at its corners (so at all of it: 1/Z is affine in the pixel), and every disc's
    centre lies farther from the corners' bounding box on the plane than r + `_FAR_Z` edge
    spreads of the largest footprint there (ρ² = |det Hinv| / zh³ is largest at the corner of
    the least zh)."""
    zmin, xmin, xmax, ymin, ymax = 1e300, 1e300, -1e300, 1e300, -1e300
    for k in range(4):
        u = u0 if k % 2 == 0 else u1
        v = v0 if k < 2 else v1
        zh = a[2, 0] * u + a[2, 1] * v + a[2, 2]
        if not zh > 0.0:
            return False
        x = (a[0, 0] * u + a[0, 1] * v + a[0, 2]) / zh
        y = (a[1, 0] * u + a[1, 1] * v + a[1, 2]) / zh
        zmin, xmin, xmax = min(zmin, zh), min(xmin, x), max(xmax, x)
        ymin, ymax = min(ymin, y), max(ymax, y)
    det = a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]) \
        - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0]) \
        + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
    reach = r + _FAR_Z * _SQRT2 * edge * math.sqrt(abs(det) / (zmin * zmin * zmin))
    if not reach < 1e300:  # (NaN or overflow)
        return False
    for n in range(C.shape[0]):
        dx = max(xmin - C[n, 0], 0.0, C[n, 0] - xmax)
        dy = max(ymin - C[n, 1], 0.0, C[n, 1] - ymax)
        if not dx * dx + dy * dy > reach * reach:
            return False
    return True


@kernel(numba.void(numba.float64[:, :, ::1], numba.float64[:, :, ::1], numba.float64,
                   numba.float64, numba.float64, numba.float64, numba.float64[:, :, ::1]),
        compile_s=2,
        interpreted_s=lambda Hinv, C, r, edge, light, dark, out: _OP_S * 30 * out.size * C.shape[1])
def disc_image(Hinv, C, r, edge, light, dark, out):
    """out[b, v, u]: the disc target's intensity at pixel (u, v) of episode b. Hinv (B, 3, 3):
    pixel -> plane point (X, Y, 1), homogeneous; C (B, N, 2): the disc centres (X, Y) on the
    plane (m); r: their radius (m); edge: the edge's Gaussian σ (px); out (B, H, W). Square by
    square (`TILE`): one far from every disc (`_plain`) is filled with the plane's value, the
    value its every pixel has (erf exactly 1), the others pixel by pixel (`_pixel`)."""
    B, H, W = out.shape
    fill = dark + (light - dark) * 1.0  # (`_pixel`'s arithmetic at f = 1)
    for b in range(B):
        a = Hinv[b]
        c = C[b]
        for v0 in range(0, H, TILE):
            v1 = min(H, v0 + TILE) - 1
            for u0 in range(0, W, TILE):
                u1 = min(W, u0 + TILE) - 1
                if _plain(a, c, r, edge, float(u0), float(u1), float(v0), float(v1)):
                    out[b, v0:v1 + 1, u0:u1 + 1] = fill
                    continue
                for v in range(v0, v1 + 1):
                    for u in range(u0, u1 + 1):
                        out[b, v, u] = _pixel(a, c, r, edge, light, dark, u, v)


def render_discs(K: Array, T_c_g: Array, centres: Array, radius: float, width: int,
                 height: int, formation: Formation | None = None, noise=None,
                 tile: int = 16) -> Array:
    """Images (B, height, width) of discs of `radius` (m) at `centres` (B, N, 2), goal-frame
    (X, Y) on its plane Z = 0, seen by cameras K (B, 3, 3) (of the rendered image) at poses
    T_c_g (B, 4, 4); noise as `Renderer.render`'s, formed `tile` episodes at a time."""
    from vsexp.render.renderer import _inverse3, homographies

    Hinv = _inverse3(homographies(np.asarray(K, float), np.asarray(T_c_g, float), np.eye(3)))
    formation = Formation() if formation is None else formation
    C = np.array(centres, dtype=float, order="C")  # (a broadcast view is read-only)
    B = len(Hinv)
    out = np.empty((B, int(height), int(width)))
    step = max(1, int(tile))
    for b0 in range(0, B, step):
        rows = slice(b0, min(B, b0 + step))
        disc_image(Hinv[rows], C[rows], float(radius), EDGE, LIGHT, DARK, out[rows])
        n = noise(rows) if callable(noise) else None if noise is None else noise[rows]
        formation.apply(out[rows], n)
    return out
