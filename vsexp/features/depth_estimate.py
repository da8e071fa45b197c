"""Online depth estimation for point features (Eq. 15.13).

From consecutive measurements: the observed flow p(k) - p(k-1) minus the flow that the commanded
rotation explains (derotation) is the translational flow (1/Z) J_t v, with J_t the first three
columns of Eq. 15.6 times Z. Each point's 1/Z follows by least squares over its two rows.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vsexp.geometry.camera import point_jacobian

Array = NDArray[np.float64]

MIN_FLOW_SQ = 1e-12
"""The least |a|² (px² m², a = the translational flow of a point per unit inverse depth) from
which an estimate is taken: below it the step's translation moves the point by less than 1e-6
px at 1 m, round-off against any commanded motion, and carries no depth information."""


def estimate_inverse_depth(uv_prev: Array, uv: Array, v_prev: Array, fpix: Array, u0: Array,
                           v0: Array, inv_z_prev: Array) -> Array:
    """New per-point inverse depths (B, N); where an estimate is unusable, the previous value.

    uv_prev, uv: (B, N, 2) pixels at steps k-1 and k; v_prev: (B, 6) velocity applied between
    them. An estimate is rejected when it is not finite or not positive (a point behind the
    camera), or when the translation gives no depth information (zero translational flow).
    """
    J1 = point_jacobian(uv_prev, np.ones(uv.shape[:-1]), fpix, u0, v0).reshape(*uv.shape, 6)
    v = v_prev[:, None, None, :]  # against J1 (B, N, 2, 6)
    # written out term by term (not matmul, whose summation path changes with the batch shape),
    # so an episode's estimate is the same bits in any batch
    a = J1[..., 0] * v[..., 0] + J1[..., 1] * v[..., 1] + J1[..., 2] * v[..., 2]
    b = (uv - uv_prev) - (J1[..., 3] * v[..., 3] + J1[..., 4] * v[..., 4]
                          + J1[..., 5] * v[..., 5])
    num = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    den = a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = num / den
    ok = np.isfinite(theta) & (theta > 0) & (den > MIN_FLOW_SQ)
    return np.where(ok, theta, inv_z_prev)
