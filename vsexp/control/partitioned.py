"""Partitioned IBVS (Corke and Hutchinson 2001, "A new partitioned approach to image-based
visual servo control", IEEE Trans. Robotics and Automation 17(4), 507–515).

The motion along and about the optical axis, which point IBVS couples into the camera retreat
of Sect. 15.2.4, is taken from two features of its own; the other four axes by IBVS on the
points with the z columns' contribution removed. With the point interaction matrix (Eq. 15.6,
pixels) split by columns, L = [L_xy | L_z], L_xy (B, 2N, 4) for (vx, vy, ωx, ωy) and L_z
(B, 2N, 2) for (vz, ωz), and e = s* − s the pixel error of the N points:

    vz = γ_Tz ln(σ*/σ),   ωz = γ_ωz wrap(θ − θ*),
    v_xy = λ_xy ∘ L_xy⁺ e − L_xy⁺ L_z (vz, ωz)

(the paper's ṙ_xy = L_xy⁺(ṡ − L_z ṙ_z) with the feature motion ṡ = λ e asked of IBVS: the
same for a scalar gain, and each axis its own component of a six-valued `controller.gain`).

- θ is the image orientation, atan2(Δy, Δx), of the segment joining two target points: as the
  paper, the longest segment, here the pair farthest apart in the desired image, fixed for the
  episode (so θ* never switches). A camera turning by ωz about its axis turns the image by −ωz,
  hence the sign; wrap takes θ − θ* into (−π, π], so the camera turns the shorter way.
- σ = √A, A the area of the image polygon whose vertices are the target points taken in the
  order of their angle about their centroid in the desired image (fixed for the episode: for
  the chapter's square, its corners in turn); σ ∝ 1/Z for a target facing the camera, so
  ln(σ*/σ) is a log-depth error, and vz > 0 (forward) while the image is smaller than wanted.
- γ_Tz, γ_ωz: `controller.gain_tz`, `controller.gain_wz`; unset, the vz and ωz components of
  `controller.gain` (so one number gives every axis the rate λ for a target about 1 m away).

The features' own interaction rows (`z_interaction`, proven against central differences in
tests/test_partitioned.py) are the paper's argument: near a view facing the target,
d ln σ/dt ≈ vz/Z and dθ/dt ≈ −ωz, each nearly blind to the other axes.

It servoes on the point features alone (`controller.type = "ibvs"`), with their depth sources.
No compiled steps are registered for it (`LAW.compiled` is empty): point IBVS's, registered for
the pair (ibvs, ibvs), never run it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vsexp.common.setting import Param
from vsexp.control.ibvs import Current, IBVSLaw, IBVSState
from vsexp.control.law import LawType, singularity
from vsexp.features.base import Observation, Setup
from vsexp.features.depth import Batch

Array = NDArray[np.float64]

XY, Z_AXES = [0, 1, 3, 4], [2, 5]
"""The columns of (vx, vy, ωx, ωy), servoed by IBVS, and of (vz, ωz), by the two features."""

GAIN_TZ = Param(
    "controller.gain_tz", "float", None,
    "partitioned IBVS: gain gamma_Tz of vz = gamma_Tz ln(sigma*/sigma), sigma the square root "
    "of the image polygon's area (Corke and Hutchinson 2001); default controller.gain's vz "
    "component", minimum=0, extra={"unit": "m/step"})
GAIN_WZ = Param(
    "controller.gain_wz", "float", None,
    "partitioned IBVS: gain gamma_wz of wz = gamma_wz (theta - theta*), theta the image angle "
    "of the longest segment between two target points (wrapped: the shorter turn); default "
    "controller.gain's wz component", minimum=0, extra={"unit": "1/step"})


def wrap(angle: Array) -> Array:
    """Angles taken into (−π, π]."""
    return np.pi - np.mod(np.pi - angle, 2 * np.pi)


def segment_angle(xy: Array, pair: NDArray) -> Array:
    """θ (B,): the image angle atan2(Δy, Δx) from point pair[:, 0] to point pair[:, 1], of
    image points xy (B, N, 2)."""
    rows = np.arange(len(xy))
    d = xy[rows, pair[:, 1]] - xy[rows, pair[:, 0]]
    return np.arctan2(d[:, 1], d[:, 0])


def polygon_area(xy: Array, order: NDArray) -> Array:
    """The signed area (B,) of the polygon with vertices xy (B, N, 2) taken in `order` (B, N)
    (shoelace formula, summed in a fixed order)."""
    from vsexp.geometry.linalg import rowsum

    p = np.take_along_axis(xy, order[..., None], axis=1)
    q = np.roll(p, -1, axis=1)
    return 0.5 * rowsum(np.moveaxis(p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1], 1, 0))


def z_features(xy: Array, pair: NDArray, order: NDArray) -> tuple[Array, Array]:
    """(ln σ, θ), each (B,), of image points xy (B, N, 2): ln σ = ½ ln |A| (`polygon_area`)."""
    return 0.5 * np.log(np.abs(polygon_area(xy, order))), segment_angle(xy, pair)


def z_interaction(xy: Array, inv_z: Array, pair: NDArray, order: NDArray) -> Array:
    """The interaction rows (B, 2, 6) of (ln σ, θ) (`z_features`) of normalised image points
    xy (B, N, 2) with inverse depths (B, N): the chain rule through each point's rows of
    Eq. 15.6 (normalised). Not used by the law; the paper's reason for it."""
    from vsexp.geometry.camera import point_jacobian

    B, N = xy.shape[:2]
    L = point_jacobian(xy, inv_z, 1.0, 0.0, 0.0).reshape(B, N, 2, 6)
    rows = np.arange(B)
    p = np.take_along_axis(xy, order[..., None], axis=1)
    nxt, prv = np.roll(p, -1, axis=1), np.roll(p, 1, axis=1)
    # dA/dx_k = (y_{k+1} − y_{k−1}) / 2, dA/dy_k = (x_{k−1} − x_{k+1}) / 2, at vertex k
    grad = np.empty((B, N, 2))
    np.put_along_axis(grad, order[..., None], 0.5 * np.stack(
        [nxt[..., 1] - prv[..., 1], prv[..., 0] - nxt[..., 0]], axis=-1), axis=1)
    area = polygon_area(xy, order)
    log_sigma = np.einsum("bnk,bnkj->bj", grad, L) / (2 * area[:, None])
    d = xy[rows, pair[:, 1]] - xy[rows, pair[:, 0]]
    dL = L[rows, pair[:, 1]] - L[rows, pair[:, 0]]  # (B, 2, 6)
    theta = (d[:, :1] * dL[:, 1] - d[:, 1:] * dL[:, 0]) / (d * d).sum(axis=1)[:, None]
    return np.stack([log_sigma, theta], axis=1)


@dataclass
class PartitionedParams(Batch):
    """Per episode: the segment's point pair (B, 2) and the polygon's vertex order (B, N),
    fixed from the desired image; the desired ln σ* and θ* (B,); the gains γ_Tz, γ_ωz (B,)."""

    pair: NDArray
    order: NDArray
    log_sigma_star: Array
    theta_star: Array
    gain_tz: Array
    gain_wz: Array


def partition_of(xy_star: Array) -> tuple[NDArray, NDArray]:
    """The pair (B, 2) of points farthest apart and the vertex order (B, N) by angle about the
    centroid, of desired image points xy_star (B, N, 2)."""
    B, N = xy_star.shape[:2]
    d = xy_star[:, :, None] - xy_star[:, None]
    far = np.argmax(np.nan_to_num((d * d).sum(axis=-1), nan=-1.0).reshape(B, -1), axis=1)
    pair = np.stack(divmod(far, N), axis=-1)
    c = xy_star - xy_star.mean(axis=1, keepdims=True)
    order = np.argsort(np.arctan2(c[..., 1], c[..., 0]), axis=1, kind="stable")
    return pair, order


def _params(setup: Setup) -> PartitionedParams:
    ep, table = setup.episodes, setup.table
    xy_star = ep.cam_model.normalized(ep.uv_star)
    pair, order = partition_of(xy_star)
    log_sigma, theta = z_features(xy_star, pair, order)

    def gain(key: str, axis: int) -> Array:
        g = np.array(table[key].to_numpy(), dtype=float)
        return np.where(np.isnan(g), ep.gain[:, axis], g)

    return PartitionedParams(pair, order, log_sigma, theta, gain("controller.gain_tz", 2),
                             gain("controller.gain_wz", 5))


class PartitionedLaw(IBVSLaw):
    """Point IBVS on four axes, the optical axis's two from ln σ and θ (module docstring). Its
    state is IBVS's, whose `L` holds the matrix it inverts, L_xy (B, 2N, 4)."""

    def __init__(self, features, depth):
        super().__init__(features, Current.name, depth)

    def command(self, state: IBVSState, ep, obs: Observation, exact: bool):
        from vsexp.geometry.linalg import pinv_apply

        p, cam = ep.law_params, ep.cam_model
        log_sigma, theta = z_features(cam.normalized(obs.uv), p.pair, p.order)
        vz = p.gain_tz * (p.log_sigma_star - log_sigma)
        wz = p.gain_wz * wrap(theta - p.theta_star)
        depth = self.depth.current(self.features, obs, ep, state.depth)
        L = self.features.interaction(state.meas, depth, cam)
        L_xy, L_z = L[..., XY], L[..., Z_AXES]
        v_xy, ratio = pinv_apply(L_xy, state.e)
        coupling, _ = pinv_apply(L_xy, L_z[..., 0] * vz[:, None] + L_z[..., 1] * wz[:, None])
        v = np.empty((len(L), 6))
        v[:, XY] = ep.gain[:, XY] * v_xy - coupling
        v[:, 2], v[:, 5] = vz, wz
        state.L = L_xy
        singular, jcond = singularity(ratio, ep.cond_limit, exact, L_xy)
        return v, singular, jcond

    def condition(self, state: IBVSState, rows: NDArray) -> Array:
        from vsexp.geometry.linalg import condition_number

        return condition_number(state.L[rows])


def _build(setup: Setup) -> PartitionedLaw:
    return PartitionedLaw(setup.features, setup.feature.depth_source(setup.depth_mode))


LAW = LawType(
    name="partitioned", rank=3, build=_build, params=_params, feature_types=("ibvs",),
    settings=(GAIN_TZ, GAIN_WZ), jacobians={Current.name: Current},
    min_points=(3, "the image polygon's area needs three points"),
    doc="partitioned IBVS: vz and ωz from the image polygon's area and a segment's angle, the "
        "other four axes by point IBVS (Corke and Hutchinson 2001)")
