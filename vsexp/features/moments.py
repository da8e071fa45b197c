"""Image-moment features of a planar target's points (Chaumette 2004; Tahri & Chaumette 2005).

On the normalised image coordinates (x_k, y_k) of the N target points (Eq. 15.3), with the
centred moments μ_pq = Σ_k (x_k - x_g)^p (y_k - y_g)^q, the six features are

- the centroid scaled by the normalised spread: x_n = a_n x_g, y_n = a_n y_g;
- the normalised spread a_n = Z* sqrt(a* / a), where a = μ20 + μ02 stands in for the area of a
  region (Tahri & Chaumette 2005, discrete points);
- two invariants to translation, rotation about the optical axis and scale, from third-order
  moments: r1 = I_2 / a³ and r2 = I_3 / a³, with the third-order rotation invariants (Hu's, as
  Chaumette 2004 writes them) I_2 = (μ30 - 3μ12)² + (3μ21 - μ03)² and
  I_3 = (μ30 + μ12)² + (μ21 + μ03)², made scale-invariant for discrete points, whose μ_pq grow
  as the (p + q)-th power of the image scale, by a³ (a: Tahri & Chaumette 2005's stand-in for
  the area). This pair is this module's choice among those ratios; the tests pin its
  invariance;
- the orientation α = ½ atan2(2μ11, μ20 - μ02), defined modulo π: the error wraps it, and a
  goal turned by a half turn about the optical axis is a twin the moments cannot tell apart
  (but for the centroid), which they reach from a start turned past a quarter turn.

They decouple the axes near a fronto-parallel goal: x_n, y_n, a_n behave as the target's
centroid X, Y, Z; r1, r2 change with rotations about x and y; α with rotation about the optical
axis (where point IBVS retreats, Sect. 15.2.4). They need a target without symmetry: a centrally
symmetric one (a square, a regular polygon of an even number of points) has odd centred moments
that vanish to first order, so r1, r2 do not move and L is singular, and μ20 = μ02, μ11 = 0 leave
α undefined for a square or a regular polygon.

a_n's constant Z* sqrt(a*) is sqrt(A), A = Σ_k |P_k - P̄|² the target's own spread (m², the
same in every frame): a_n is then the depth Z of any view facing the target, and exactly
Chaumette's a_n when the goal faces it. For another goal it differs from his by a constant
factor, which scales the rows of x_n, y_n, a_n in both s and L, and so leaves the command
L⁻¹ e of six features unchanged (not the stop threshold's units).

Interaction matrix: exact for discrete points by the chain rule, L = Σ_k ∂s/∂(x_k, y_k) L_k,
with L_k the 2 × 6 interaction matrix of point k (Eq. 15.3) at its own depth: it needs the
points behind s, so the measurement record keeps them. The tests check it against central
differences of `measure`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vsexp.features.base import FeatureType, Measurement, Observation, Stack

if TYPE_CHECKING:
    from vsexp.geometry.camera import CentralCamera

Array = NDArray[np.float64]

NAMES = ("x_n", "y_n", "a_n", "r1", "r2", "alpha")
"""The features in the order of s (B, 6): one for each velocity component they mainly drive."""
ALPHA = 5
"""The index of α in s, the one feature whose error wraps (modulo π)."""


def wrap_half_turn(angle: Array) -> Array:
    """Angles wrapped to [-π/2, π/2): α is defined modulo π."""
    return (angle + np.pi / 2) % np.pi - np.pi / 2


def _centred(xy: Array) -> tuple[Array, Array, list[list[Array]]]:
    """The centroid x_g, y_g (B,) and the centred moments mu[p][q] (B,), p + q <= 3, of points
    (B, N, 2)."""
    x, y = xy[..., 0], xy[..., 1]
    xg, yg = x.mean(axis=-1), y.mean(axis=-1)
    dx, dy = x - xg[:, None], y - yg[:, None]
    mu = [[np.sum(dx ** p * dy ** q, axis=-1) for q in range(4 - p)] for p in range(4)]
    return xg, yg, mu


def spread_scale(P: Array) -> Array:
    """sqrt(A), A = Σ_k |P_k - P̄|², of target points (B, N, 3): a_n's constant Z* sqrt(a*)."""
    d = P - P.mean(axis=-2, keepdims=True)
    return np.sqrt(np.sum(d * d, axis=(-2, -1)))


def features(xy: Array, scale: Array) -> Array:
    """s = (x_n, y_n, a_n, r1, r2, α) (B, 6) of normalised points (B, N, 2); scale: sqrt(A)
    (B,), a_n's constant."""
    xg, yg, mu = _centred(xy)
    a = mu[2][0] + mu[0][2]
    an = scale / np.sqrt(a)
    s = np.empty((len(xy), 6))
    s[:, 0], s[:, 1], s[:, 2] = an * xg, an * yg, an
    s[:, 3] = ((mu[3][0] - 3 * mu[1][2]) ** 2 + (3 * mu[2][1] - mu[0][3]) ** 2) / a ** 3
    s[:, 4] = ((mu[3][0] + mu[1][2]) ** 2 + (mu[2][1] + mu[0][3]) ** 2) / a ** 3
    s[:, 5] = 0.5 * np.arctan2(2 * mu[1][1], mu[2][0] - mu[0][2])
    return s


def gradient(xy: Array, scale: Array) -> Array:
    """∂s/∂(x_k, y_k): (B, 6, N, 2), the features' derivatives by each point's coordinates.

    From ∂x_g/∂x_k = 1/N and ∂μ_pq/∂x_k = p (dx_k^(p-1) dy_k^q - μ_(p-1)q / N) (likewise in y),
    with dx_k = x_k - x_g: the centroid moves with every point."""
    xg, yg, mu = _centred(xy)
    N = xy.shape[-2]
    dx, dy = xy[..., 0] - xg[:, None], xy[..., 1] - yg[:, None]

    def dmu(p: int, q: int) -> Array:
        """∂μ_pq/∂(x_k, y_k) (B, N, 2)."""
        g = np.zeros((*dx.shape, 2))
        if p:
            g[..., 0] = p * (dx ** (p - 1) * dy ** q - mu[p - 1][q][:, None] / N)
        if q:
            g[..., 1] = q * (dx ** p * dy ** (q - 1) - mu[p][q - 1][:, None] / N)
        return g

    def col(v: Array) -> Array:  # a per-episode scalar against (B, N, 2)
        return v[:, None, None]

    a = mu[2][0] + mu[0][2]
    an = scale / np.sqrt(a)
    da = dmu(2, 0) + dmu(0, 2)
    dan = -col(an / (2 * a)) * da
    dxg = np.zeros_like(da)
    dxg[..., 0] = 1.0 / N
    dyg = dxg[..., ::-1]
    c1, c2 = mu[3][0] - 3 * mu[1][2], 3 * mu[2][1] - mu[0][3]
    c3, c4 = mu[3][0] + mu[1][2], mu[2][1] + mu[0][3]
    d30, d12, d21, d03 = dmu(3, 0), dmu(1, 2), dmu(2, 1), dmu(0, 3)
    dI2 = 2 * col(c1) * (d30 - 3 * d12) + 2 * col(c2) * (3 * d21 - d03)
    dI3 = 2 * col(c3) * (d30 + d12) + 2 * col(c4) * (d21 + d03)
    r1, r2 = (c1 ** 2 + c2 ** 2) / a ** 3, (c3 ** 2 + c4 ** 2) / a ** 3
    u, w = mu[2][0] - mu[0][2], 2 * mu[1][1]
    G = np.empty((len(xy), 6, N, 2))
    G[:, 0] = col(xg) * dan + col(an) * dxg
    G[:, 1] = col(yg) * dan + col(an) * dyg
    G[:, 2] = dan
    G[:, 3] = dI2 / col(a ** 3) - col(3 * r1 / a) * da
    G[:, 4] = dI3 / col(a ** 3) - col(3 * r2 / a) * da
    G[:, 5] = 0.5 * (col(u) * 2 * dmu(1, 1) - col(w) * (dmu(2, 0) - dmu(0, 2))) / col(u * u + w * w)
    return G


def interaction_matrix(xy: Array, inv_z: Array, scale: Array) -> Array:
    """L (B, 6, 6) of the features of normalised points xy (B, N, 2) with inverse depths inv_z
    (B, N): Σ_k ∂s/∂(x_k, y_k) L_k, exact for discrete points."""
    from vsexp.geometry.camera import point_jacobian  # (see `features.points`: where used)

    B, N = xy.shape[:2]
    Lp = point_jacobian(xy, inv_z, 1.0, 0.0, 0.0)  # (B, 2N, 6): rows x1, y1, x2, y2, ...
    G = gradient(xy, scale).reshape(B, 6, 2 * N)
    # summed coordinate by coordinate, in one order whatever the batch: a contraction over
    # point_jacobian's transposed layout rounds differently with the batch size
    L = np.zeros((B, 6, 6))
    for k in range(2 * N):
        L += G[:, :, k, None] * Lp[:, None, k, :]
    return L


@dataclass
class MomentMeasurement(Measurement):
    """What `MomentFeature.measure` keeps: s (B, 6), the normalised points behind it xy
    (B, N, 2), and a_n's constant sqrt(A) (B,), for the interaction matrix; it compacts with
    the episodes (`Batch.take`), so no state hides on the feature."""

    xy: Array
    scale: Array


class MomentFeature:
    """s = (x_n, y_n, a_n, r1, r2, α) of all the target points (see the module docstring).

    Its depth information is one inverse depth per point (B, N), as for point features: the
    chain rule runs through each point's own interaction matrix.
    """

    size = 6

    def __init__(self, n_points: int):
        self.n = n_points

    def measure(self, obs: Observation, cam: CentralCamera) -> MomentMeasurement:
        """The features of the measured points, in the controller's normalised coordinates;
        A from the target's own geometry (obs.P_c: the same in every frame)."""
        xy = cam.normalized(obs.uv)
        scale = spread_scale(obs.P_c)
        return MomentMeasurement(features(xy, scale), xy, scale)

    def depth_true(self, obs: Observation) -> Array:
        return 1.0 / obs.P_c[..., 2]

    def depth_constant(self, Z: Array) -> Array:
        Z = np.asarray(Z, dtype=float)
        Z = Z[:, None] if Z.ndim == 1 else Z
        return np.broadcast_to(1.0 / Z, (len(Z), self.n)).copy()

    def interaction(self, meas: MomentMeasurement, depth: Array, cam: CentralCamera) -> Array:
        return interaction_matrix(meas.xy, depth, meas.scale)

    def error(self, s_star: Array, s: Array) -> Array:
        e = s_star - s
        e[:, ALPHA] = wrap_half_turn(e[:, ALPHA])
        return e


FEATURE = FeatureType(
    name="moments", rank=6,
    build=lambda settings, n: Stack([MomentFeature(n)]),
    min_points=(3, "three points in general position give six independent moments; a "
                   "symmetric target does not"),
    # the chapter's IBVS gain; the threshold in the features' own units (x_n, y_n, a_n in
    # metres at a facing view, r1, r2 ratios, alpha in radians)
    default_gain=0.08, default_eterm=1e-4,
    target="asymmetric",  # a symmetric target leaves alpha undefined and the invariants flat
    doc="image moments of the target points: centroid, spread, two third-order invariants and "
        "orientation (Chaumette 2004; Tahri & Chaumette 2005)")
