"""The central-projection camera of the chapter, batched.

Points are rows: world points P (N, 3) or (B, N, 3); a camera pose T_w_c (4, 4) or (B, 4, 4) is
the camera in the world. Pixel coordinates (u, v) have their origin at the top-left corner; the
camera frame is x right, y down, z along the optical axis.

Every intrinsic may be a scalar or an array of shape (B,): a batch of episodes may sweep the focal
length or principal point, and the kernels broadcast one camera per episode.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from importlib import import_module

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
_KERNELS = "vsexp.geometry.kernels"

FLOWFIELD_DEPTH = 2.0
"""m: the depth of the fronto-parallel plane of points whose flow `CentralCamera.flowfield` draws
when none is given (Fig. 15.7; the default `depth` of the flowfield analysis, 2 m)."""


def _col(x: Array) -> Array:
    """Give a per-episode (B,) intrinsic a trailing axis so it broadcasts over points."""
    return x[..., None] if np.ndim(x) else x


@dataclass(frozen=True)
class CentralCamera:
    """Pinhole camera: focal length f (m), square pixels of side rho (m), size, principal point.

    `CentralCamera()` is the chapter's default camera: f = 8 mm, 10 µm pixels, 1024 × 1024,
    principal point at the image centre (512, 512).
    """

    f: ArrayLike = 8e-3
    rho: ArrayLike = 10e-6
    resolution: tuple[ArrayLike, ArrayLike] = (1024, 1024)
    pp: tuple[ArrayLike, ArrayLike] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "f", np.asarray(self.f, dtype=float))
        object.__setattr__(self, "rho", np.asarray(self.rho, dtype=float))
        w, h = (np.asarray(r, dtype=float) for r in self.resolution)
        object.__setattr__(self, "resolution", (w, h))
        if self.pp is None:
            object.__setattr__(self, "pp", (w / 2, h / 2))
        else:
            object.__setattr__(self, "pp", tuple(np.asarray(c, dtype=float) for c in self.pp))

    def batch(self, B: int) -> CentralCamera:
        """The same camera once per episode: every intrinsic an array of shape (B,)."""
        def b(x):
            return np.broadcast_to(np.asarray(x, dtype=float), (B,)).copy()

        return CentralCamera(b(self.f), b(self.rho), (b(self.width), b(self.height)),
                             (b(self.u0), b(self.v0)))

    def take(self, idx: NDArray) -> CentralCamera:
        """The cameras of the episodes `idx` of a batched camera."""
        def t(x):
            return x[idx] if np.ndim(x) else x

        return CentralCamera(t(self.f), t(self.rho), (t(self.width), t(self.height)),
                             (t(self.u0), t(self.v0)))

    # --- intrinsics ------------------------------------------------------------------------
    @property
    def fpix(self) -> Array:
        """Focal length in pixels, f' = f / rho."""
        return self.f / self.rho

    @property
    def u0(self) -> Array:
        return self.pp[0]

    @property
    def v0(self) -> Array:
        return self.pp[1]

    @property
    def width(self) -> Array:
        return self.resolution[0]

    @property
    def height(self) -> Array:
        return self.resolution[1]

    @property
    def K(self) -> Array:
        """Intrinsic matrix (3, 3), or (B, 3, 3) for a batched camera."""
        fp, u0, v0 = np.broadcast_arrays(self.fpix, self.u0, self.v0)
        K = np.zeros((*fp.shape, 3, 3))
        K[..., 0, 0] = fp
        K[..., 1, 1] = fp
        K[..., 0, 2] = u0
        K[..., 1, 2] = v0
        K[..., 2, 2] = 1.0
        return K

    # --- projection ------------------------------------------------------------------------
    def project(self, P: ArrayLike, pose: ArrayLike | None = None) -> tuple[Array, NDArray]:
        """Pixel coordinates (..., N, 2) of world points P and whether each is visible.

        Visible means in front of the camera (Z > 0) and inside the image bounds. `pose` is the
        camera pose in the world, T_w_c; by default the camera is at the world origin.
        """
        P = np.asarray(P, dtype=float)
        return self.project_camera(P if pose is None else to_camera(pose, P))

    def project_camera(self, P_c: Array) -> tuple[Array, NDArray]:
        """Project points already in the camera frame (..., N, 3); see `project`."""
        Z = P_c[..., 2]
        uv = self.normalized_to_pixel(P_c[..., :2] / Z[..., None])
        return uv, (Z > 0) & self.inside(uv)

    def inside(self, uv: Array) -> NDArray:
        """Whether pixel coordinates (..., N, 2) fall inside the image [0, W] × [0, H]."""
        u, v = uv[..., 0], uv[..., 1]
        return (u >= 0) & (u <= _col(self.width)) & (v >= 0) & (v <= _col(self.height))

    def normalized(self, uv: ArrayLike) -> Array:
        """Normalised image-plane coordinates (x, y) = ((u - u0) / f', (v - v0) / f')."""
        uv = np.asarray(uv, dtype=float)
        fp = _col(self.fpix)
        x = (uv[..., 0] - _col(self.u0)) / fp
        y = (uv[..., 1] - _col(self.v0)) / fp
        return np.stack([x, y], axis=-1)

    def normalized_to_pixel(self, xy: Array) -> Array:
        """Inverse of `normalized`."""
        pp = np.stack(np.broadcast_arrays(self.u0, self.v0), axis=-1)
        if pp.ndim > 1:  # one camera per episode: (B, 2) -> (B, 1, 2) against (B, N, 2)
            pp = pp[:, None, :]
        return xy * _col(_col(self.fpix)) + pp

    # --- image motion ----------------------------------------------------------------------
    def visjac_p(self, uv: ArrayLike, Z: ArrayLike) -> Array:
        """Interaction matrix of point features in pixels (Eq. 15.6, see docs/errata.md).

        uv: (N, 2) or (B, N, 2) pixels; Z: a scalar, (N,), or (B, N) depths. Returns (2N, 6) or
        (B, 2N, 6), rows ordered u1, v1, u2, v2, ... to match the flattened feature vector.
        """
        uv = np.asarray(uv, dtype=float)
        if uv.ndim == 1:
            uv = uv[None]
        single = uv.ndim == 2
        if single:
            uv = uv[None]
        inv_z = 1.0 / np.broadcast_to(np.asarray(Z, dtype=float), uv.shape[:-1])
        J = point_jacobian(uv, inv_z, self.fpix, self.u0, self.v0)
        return J[0] if single else J

    def flowfield(self, v: ArrayLike, n: int = 9, Z: float = FLOWFIELD_DEPTH
                  ) -> tuple[Array, Array]:
        """Image velocities for camera velocity v (6,) at an n × n grid of image points (Fig. 15.7).

        The grid spans the image; every point is at depth Z (a fronto-parallel plane). Returns the
        grid points (n², 2) and their image velocities (n², 2), in pixels per unit time.
        """
        u = np.linspace(0, float(self.width), n + 2)[1:-1]
        vv = np.linspace(0, float(self.height), n + 2)[1:-1]
        uu, vg = np.meshgrid(u, vv)
        uv = np.stack([uu.ravel(), vg.ravel()], axis=-1)
        J = self.visjac_p(uv, Z)
        duv = (J @ np.asarray(v, dtype=float)).reshape(-1, 2)
        return uv, duv


def to_camera(T_w_c: ArrayLike, P_w: ArrayLike) -> Array:
    """World points (..., N, 3) in the frame of the camera at pose T_w_c (..., 4, 4)."""
    T_w_c = np.asarray(T_w_c, dtype=float)
    return (np.asarray(P_w, dtype=float) - T_w_c[..., None, :3, 3]) @ T_w_c[..., :3, :3]


def point_jacobian(uv: Array, inv_z: Array, fpix: ArrayLike, u0: ArrayLike,
                   v0: ArrayLike) -> Array:
    """Batched Eq. 15.6 from pixels (B, N, 2), inverse depths (B, N) and intrinsics.

    Intrinsics are scalars or (B,) arrays. Written with inverse depth so that a depth estimator
    can start from "no information" (1/Z = 0) without dividing by zero. Returns (B, 2N, 6)
    (rows u1, v1, u2, v2, ...). The values are stored column-major over the episode axis (a
    transposed view of a (6, 2N, B) buffer) because the solver reduces over rows per column pair:
    the layout is an implementation detail, the shape and values are the contract.
    """
    # imported on first use (`vsexp run`'s parent and `plan` load no numba); a dict look-up after
    kernels = sys.modules.get(_KERNELS) or import_module(_KERNELS)
    uv = kernels.c_array(uv)
    B, N = uv.shape[0], uv.shape[1]

    def per_episode(x: ArrayLike, shape: tuple[int, ...]) -> Array:
        return kernels.c_array(np.broadcast_to(np.asarray(x, dtype=float), shape))

    buf = np.empty((6, N, 2, B))
    kernels.point_jacobian(uv, per_episode(inv_z, (B, N)), per_episode(fpix, (B,)),
                           per_episode(u0, (B,)), per_episode(v0, (B,)), buf)
    return buf.reshape(6, 2 * N, B).transpose(2, 1, 0)
