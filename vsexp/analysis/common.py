"""What the analyses share: the camera from settings, random points seen by it, the stacked
point Jacobian (Eq. 15.6, `vsexp.geometry.camera.point_jacobian`) and a rounding-safe angle."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from vsexp.geometry.camera import CentralCamera, point_jacobian

Array = NDArray[np.float64]

# Singular values of a Jacobian below this fraction of the largest are rounding, not rank:
# rounding leaves about 1e-16, and the rank-defining ones of the configurations drawn here are
# above 1e-5 of the largest (the tables record each condition number): 1e-10 is far from both.
RANK_TOL = 1e-10


def camera(settings: dict[str, Any], f: float | None = None) -> CentralCamera:
    """The analysis camera: focal length `f` (default settings["f"]), pitch and image size."""
    return CentralCamera(settings["f"] if f is None else f, settings["rho"],
                         (settings["width"], settings["height"]))


def random_points(rng: np.random.Generator, count: int, n: int, cam: CentralCamera,
                  zmin: float, zmax: float) -> tuple[Array, Array, Array]:
    """`count` configurations of `n` points: pixels uniform over the image, depths uniform in
    [zmin, zmax]. Returns pixels (count, n, 2), depths (count, n), camera-frame points
    (count, n, 3)."""
    u = rng.uniform(0, float(cam.width), (count, n))
    v = rng.uniform(0, float(cam.height), (count, n))
    Z = rng.uniform(zmin, zmax, (count, n))
    uv = np.stack([u, v], axis=-1)
    xy = cam.normalized(uv)
    P = np.concatenate([xy * Z[..., None], Z[..., None]], axis=-1)
    return uv, Z, P


def jacobian(cam: CentralCamera, uv: Array, Z: Array) -> Array:
    """The stacked point Jacobian (B, 2N, 6) of pixels (B, N, 2) at depths (B, N)."""
    return np.ascontiguousarray(point_jacobian(uv, 1.0 / Z, cam.fpix, cam.u0, cam.v0))


def angle(a: Array, b: Array, lines: bool = False) -> Array:
    """Angle (rad) between vectors a and b along the last axis, accurate near 0 and π:
    2·atan2(|â − b̂|, |â + b̂|). `lines`: between the lines they span (b flipped where a·b < 0),
    in [0, π/2]."""
    an = a / np.linalg.norm(a, axis=-1, keepdims=True)
    bn = b / np.linalg.norm(b, axis=-1, keepdims=True)
    if lines:
        bn = np.where(np.sum(an * bn, axis=-1, keepdims=True) < 0, -bn, bn)
    return 2 * np.arctan2(np.linalg.norm(an - bn, axis=-1), np.linalg.norm(an + bn, axis=-1))


def grid(settings: dict[str, Any]) -> np.ndarray:
    """The image points (n², 2) of `CentralCamera.flowfield`: n per side, inside the image."""
    n = settings["grid"]
    u = np.linspace(0, float(settings["width"]), n + 2)[1:-1]
    v = np.linspace(0, float(settings["height"]), n + 2)[1:-1]
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel()], axis=-1)
