"""Point features: the pixel coordinates of target points (Eq. 15.6)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vsexp.camera import CentralCamera, point_jacobian
from vsexp.features.base import Observation

Array = NDArray[np.float64]


class PointFeature:
    """s = (u1, v1, u2, v2, ...) in pixels for the target points `index` (all by default).

    With `normalized=True` the coordinates are normalised image-plane ones (Eq. 15.3), the units
    to stack with ellipse parameters. Its depth information is one inverse depth per point
    (B, n): inverse, so that "no idea yet" (1/Z = 0) is representable.
    """

    def __init__(self, n_points: int, index: list[int] | None = None, normalized: bool = False):
        # a slice when every point is used: a view, not a copy, on the hot path
        self.index = slice(None) if index is None else np.asarray(index)
        n = n_points if index is None else len(self.index)
        self.size = 2 * n
        self.n = n
        self.normalized = normalized

    def measure(self, obs: Observation, cam: CentralCamera) -> Array:
        uv = obs.uv[:, self.index]
        if self.normalized:
            uv = cam.normalized(uv)
        return uv.reshape(len(uv), -1)

    def depth_true(self, obs: Observation) -> Array:
        return 1.0 / obs.P_c[:, self.index, 2]

    def depth_constant(self, Z: Array) -> Array:
        Z = np.asarray(Z, dtype=float)
        Z = Z[:, None] if Z.ndim == 1 else Z[:, self.index]
        return np.broadcast_to(1.0 / Z, (len(Z), self.n)).copy()

    def interaction(self, s: Array, depth: Array, cam: CentralCamera) -> Array:
        uv = s.reshape(len(s), -1, 2)
        if self.normalized:
            return point_jacobian(uv, depth, 1.0, 0.0, 0.0)
        return point_jacobian(uv, depth, cam.fpix, cam.u0, cam.v0)

    def error(self, s_star: Array, s: Array) -> Array:
        return s_star - s
