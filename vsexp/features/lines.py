"""Line features: (θ, ρ) of image lines through pairs of target points (Sect. 15.3.1).

Parameterisation, in normalised image coordinates: the line is x cos θ + y sin θ = ρ, with the
normal (cos θ, sin θ) pointing to the left of the direction from the first point to the second,
so θ is continuous while the points keep their order. The 3-D line lies in a plane
aX + bY + cZ + d = 0 (d ≠ 0), on which 1/Z = αx + βy + γ with (α, β, γ) = -(a, b, c)/d.

Interaction matrix, derived by requiring every point x = ρn + s t of the image line (t the
direction) to move with Eq. 15.3 and stay on the moving line; with
λ_θ = β cos θ - α sin θ and λ_ρ = αρ cos θ + βρ sin θ + γ:

    θ̇ = [ λ_θ cos θ,  λ_θ sin θ, -λ_θ ρ, -ρ cos θ,        -ρ sin θ,        -1 ] v
    ρ̇ = [-λ_ρ cos θ, -λ_ρ sin θ,  λ_ρ ρ, (1 + ρ²) sin θ, -(1 + ρ²) cos θ,  0 ] v

The tests check it against central differences of `measure`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vsexp.features.base import (
    FeatureType,
    Measurement,
    Observation,
    Stack,
    fronto_parallel_plane,
    plane_inverse_depth,
)
from vsexp.geometry import targets

if TYPE_CHECKING:
    from vsexp.geometry.camera import CentralCamera

Array = NDArray[np.float64]


def wrap(angle: Array) -> Array:
    """Wrap angles to [-π, π)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


class LineFeature:
    """s = (θ1, ρ1, θ2, ρ2, ...) for lines through the point pairs `pairs` (n, 2)."""

    uses_plane = True  # its depth information is the plane of the target

    def __init__(self, pairs: Array):
        self.pairs = np.asarray(pairs)
        self.size = 2 * len(self.pairs)

    def measure(self, obs: Observation, cam: CentralCamera) -> Measurement:
        xy = cam.normalized(obs.uv)
        p1, p2 = xy[:, self.pairs[:, 0]], xy[:, self.pairs[:, 1]]
        d = p2 - p1
        theta = np.arctan2(d[..., 0], -d[..., 1])
        rho = p1[..., 0] * np.cos(theta) + p1[..., 1] * np.sin(theta)
        s = np.empty((*theta.shape, 2))
        s[..., 0], s[..., 1] = theta, rho
        return Measurement(s.reshape(len(xy), -1))

    def depth_true(self, obs: Observation) -> Array:
        if obs.plane_c is None:
            raise ValueError("line features need a planar target")
        abg = plane_inverse_depth(obs.plane_c)
        return np.repeat(abg[:, None, :], len(self.pairs), axis=1)

    def depth_constant(self, Z: Array) -> Array:
        return np.repeat(fronto_parallel_plane(Z)[:, None, :], len(self.pairs), axis=1)

    def interaction(self, meas: Measurement, depth: Array, cam: CentralCamera) -> Array:
        s = meas.s
        tr = s.reshape(len(s), -1, 2)
        theta, rho = tr[..., 0], tr[..., 1]
        c, sn = np.cos(theta), np.sin(theta)
        al, be, ga = depth[..., 0], depth[..., 1], depth[..., 2]
        lt = be * c - al * sn
        lr = al * rho * c + be * rho * sn + ga
        L = np.empty((*theta.shape, 2, 6))  # rows (θ, ρ) of each line, written in place
        t, r = L[..., 0, :], L[..., 1, :]
        t[..., 0], t[..., 1], t[..., 2] = lt * c, lt * sn, -lt * rho
        t[..., 3], t[..., 4], t[..., 5] = -rho * c, -rho * sn, -1.0
        r[..., 0], r[..., 1], r[..., 2] = -lr * c, -lr * sn, lr * rho
        r[..., 3], r[..., 4], r[..., 5] = (1 + rho**2) * sn, -(1 + rho**2) * c, 0.0
        return L.reshape(len(s), -1, 6)

    def error(self, s_star: Array, s: Array) -> Array:
        e = s_star - s
        e[:, 0::2] = wrap(e[:, 0::2])
        return e


FEATURE = FeatureType(
    name="ibvs_lines", rank=2,
    build=lambda settings, n: Stack([LineFeature(targets.line_pairs(n))]),
    min_points=(3, "three lines, through consecutive target points, fix the pose"),
    default_gain=0.08, default_eterm=1e-4, needs_plane=True,
    doc="(θ, ρ) of the lines through consecutive target points (Sect. 15.3.1)")
