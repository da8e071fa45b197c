"""IBVS of a camera on a pan/tilt head (exercise 5): two joint rates from point features.

The head: a pan joint about the base's y axis (the camera's downward axis at zero tilt), then,
`pantilt.tilt_offset` = a in front of it along the pan frame's z, a tilt joint about the pan
frame's x axis; the camera's optical centre sits `pantilt.camera_down` = h below and
`pantilt.camera_forward` = d in front of the tilt axis, its axes those of the tilt frame:

    ᴮT_C(q) = Ry(pan) · Tz(a) · Rx(tilt) · T(0, h, d)

With every offset zero the head turns the camera about its optical centre. The camera twist
(v, ω), in the camera frame, of the joint rates q̇ = (pan rate, tilt rate) is ν = G(q) q̇ with

    G(q) = [[a + h sin(tilt) + d cos(tilt), 0],
            [0,                             -d],
            [0,                              h],
            [0,                              1],
            [cos(tilt),                      0],
            [-sin(tilt),                     0]]

(each column (o × u, u) for the joint's axis u through the point o, both in the camera frame;
the pan column does not depend on the pan). The image Jacobian of the pan and tilt rates is
J = L_p G (2N × 2), with L_p the points' interaction matrix (Eq. 15.6, pixels); the law is
q̇ = λ J⁺ (p* − p), λ the first value of `controller.gain`. `tests/test_pan_tilt.py` proves G
and J by central differences of the real projection through the head's kinematics.

The motion is the head's own (`motion`): the joints advance by q̇ (slowed as the speed limit
slows the twist ν) and the camera moves by ᴮT_C(q)⁻¹ ᴮT_C(q + q̇), exactly. A step that would
take a joint past its limit (|pan| > `pantilt.pan_limit`, |tilt| > `pantilt.tilt_limit`) ends
the episode before moving, as `joint_limit` (`halted`). `initial.pose` is the camera's pose at
the start's joint angles (`pantilt.pan0`, `pantilt.tilt0`), which place the base. No compiled
steps: the generic step, with a history kept or not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vsexp.common.metrics import CODES
from vsexp.common.setting import Param
from vsexp.control.ibvs import Current, IBVSLaw, IBVSState
from vsexp.control.law import LawType, singularity
from vsexp.features.base import Observation, Setup
from vsexp.features.depth import Batch

Array = NDArray[np.float64]
JOINT_LIMIT = CODES["joint_limit"]

_M = {"extra": {"unit": "m"}}
_RAD = {"extra": {"unit": "rad"}}
SETTINGS = (
    Param("pantilt.tilt_offset", "float", 0.0,
          "pan/tilt head (controller.law = 'pan_tilt'): the tilt axis's distance in front of "
          "the pan axis, along the pan frame's z (m)", **_M),
    Param("pantilt.camera_forward", "float", 0.0,
          "pan/tilt head: the optical centre's distance in front of the tilt axis, along the "
          "optical axis (m)", **_M),
    Param("pantilt.camera_down", "float", 0.0,
          "pan/tilt head: the optical centre's distance below the tilt axis, along the "
          "camera's y (m)", **_M),
    Param("pantilt.pan0", "float", 0.0,
          "pan/tilt head: the pan angle at the start (rad); initial.pose is the camera's pose "
          "there", minimum=-np.pi, maximum=np.pi, **_RAD),
    Param("pantilt.tilt0", "float", 0.0,
          "pan/tilt head: the tilt angle at the start (rad)", minimum=-np.pi, maximum=np.pi,
          **_RAD),
    Param("pantilt.pan_limit", "float", float("inf"),
          "pan/tilt head: the largest |pan| (rad); a step beyond it ends the episode as "
          "joint_limit", minimum=0, exclusive_minimum=True,
          extra={"unit": "rad", "allow_inf": True}),
    Param("pantilt.tilt_limit", "float", float("inf"),
          "pan/tilt head: the largest |tilt| (rad); a step beyond it ends the episode as "
          "joint_limit", minimum=0, exclusive_minimum=True,
          extra={"unit": "rad", "allow_inf": True}),
)


def head_pose(q: Array, a: Array, d: Array, h: Array) -> Array:
    """ᴮT_C(q) (B, 4, 4) for joint angles q (B, 2) and offsets a, d, h (B,) (the module
    docstring), elementwise (no batched products, whose rounding may follow the batch)."""
    cp, sp, ct, st = np.cos(q[:, 0]), np.sin(q[:, 0]), np.cos(q[:, 1]), np.sin(q[:, 1])
    T = np.zeros((len(q), 4, 4))
    T[:, 0, 0], T[:, 0, 1], T[:, 0, 2] = cp, sp * st, sp * ct
    T[:, 1, 1], T[:, 1, 2] = ct, -st
    T[:, 2, 0], T[:, 2, 1], T[:, 2, 2] = -sp, cp * st, cp * ct
    T[:, 0, 3] = a * sp + sp * st * h + sp * ct * d
    T[:, 1, 3] = ct * h - st * d
    T[:, 2, 3] = a * cp + cp * st * h + cp * ct * d
    T[:, 3, 3] = 1.0
    return T


def joint_twists(q: Array, a: Array, d: Array, h: Array) -> Array:
    """G(q) (B, 6, 2): the camera twist (v, ω) in the camera frame per unit pan and tilt rate."""
    ct, st = np.cos(q[:, 1]), np.sin(q[:, 1])
    G = np.zeros((len(q), 6, 2))
    G[:, 0, 0], G[:, 4, 0], G[:, 5, 0] = a + h * st + d * ct, ct, -st
    G[:, 1, 1], G[:, 2, 1], G[:, 3, 1] = -d, h, 1.0
    return G


def image_jacobian(L: Array, G: Array) -> Array:
    """J = L G (B, m, 2) for L (B, m, 6), summed over the six twist components in order (an
    episode's numbers never depend on its batch)."""
    from vsexp.geometry.linalg import rowsum

    return rowsum(np.moveaxis(L[..., :, None] * G[:, None, :, :], 2, 0))


def twist_of(G: Array, qdot: Array) -> Array:
    """ν = G q̇ (B, 6) for G (B, 6, 2), q̇ (B, 2)."""
    return G[:, :, 0] * qdot[:, 0, None] + G[:, :, 1] * qdot[:, 1, None]


@dataclass
class PanTiltParams(Batch):
    """Per episode (`Episodes.law_params`): the offsets a, d, h (B,), the start's joint angles
    q0 (B, 2) and the joint limits (B, 2)."""

    a: Array
    d: Array
    h: Array
    q0: Array
    limit: Array


@dataclass
class PanTiltState(IBVSState):
    """IBVS's state, and per episode: the joint angles q (B, 2), the base's pose in the world
    T_w_b (B, 4, 4), this step's joint rates qdot and the twist nu they give (B, 6) before the
    speed limit, and the joint angles the step leads to, q_next (B, 2)."""

    q: Array | None = None
    T_w_b: Array | None = None
    qdot: Array | None = None
    nu: Array | None = None
    q_next: Array | None = None
    p: PanTiltParams | None = None


class PanTiltLaw(IBVSLaw):
    """IBVS of the pan and tilt rates (see the module docstring); its `L` is J (B, 2N, 2)."""

    def start(self, ep, look) -> PanTiltState:
        state = super().start(ep, look)
        p = ep.law_params
        T_b_c = head_pose(p.q0, p.a, p.d, p.h)
        from vsexp.geometry import se3

        return PanTiltState(**vars(state), q=p.q0.copy(), T_w_b=ep.T0 @ se3.inv(T_b_c), p=p)

    def command(self, state: PanTiltState, ep, obs: Observation, exact: bool):
        from vsexp.geometry.linalg import pinv_apply

        depth = self.depth.current(self.features, obs, ep, state.depth)
        L = self.features.interaction(state.meas, depth, ep.cam_model)
        G = joint_twists(state.q, state.p.a, state.p.d, state.p.h)
        J = image_jacobian(L, G)
        qdot, ratio = pinv_apply(J, state.e)
        qdot *= ep.gain[:, :1]
        v = twist_of(G, qdot)
        state.L, state.qdot, state.nu = J, qdot, v.copy()
        singular, jcond = singularity(ratio, ep.cond_limit, exact, J)
        return v, singular, jcond

    def halted(self, state: PanTiltState, v: Array) -> NDArray:
        """Each episode's own end after the speed limit (0: none): `joint_limit` where this
        step, as slowed, would take a joint past its limit."""
        from vsexp.geometry.linalg import norm

        raw = norm(state.nu)
        scale = np.where(raw > 0, norm(v) / np.where(raw > 0, raw, 1.0), 0.0)
        state.q_next = state.q + scale[:, None] * state.qdot
        over = np.any(~(np.abs(state.q_next) <= state.p.limit), axis=1)
        return np.where(over & np.all(np.isfinite(state.q_next), axis=1), JOINT_LIMIT, 0)

    def motion(self, state: PanTiltState, v, moving, clipped) -> Array:
        """ᴮT_C(q)⁻¹ ᴮT_C(q_next) where the camera moves, the identity elsewhere."""
        from vsexp.geometry import se3

        p = state.p
        q_next = np.where(moving[:, None], state.q_next, state.q)
        return se3.inv(head_pose(state.q, p.a, p.d, p.h)) @ head_pose(q_next, p.a, p.d, p.h)

    def moved(self, state: PanTiltState, obs: Observation, v: Array, D, cam) -> None:
        moving = np.any(v != 0, axis=1)
        state.q = np.where(moving[:, None], state.q_next, state.q)
        super().moved(state, obs, v, D, cam)


def _build(setup: Setup) -> PanTiltLaw:
    return PanTiltLaw(setup.features, setup.settings["controller.jacobian"],
                      setup.feature.depth_source(setup.depth_mode))


def _params(setup: Setup) -> PanTiltParams:
    t = setup.table

    def col(key: str) -> Array:
        return np.array(t[key].to_numpy(), dtype=float)

    return PanTiltParams(
        col("pantilt.tilt_offset"), col("pantilt.camera_forward"), col("pantilt.camera_down"),
        np.stack([col("pantilt.pan0"), col("pantilt.tilt0")], axis=1),
        np.stack([col("pantilt.pan_limit"), col("pantilt.tilt_limit")], axis=1))


LAW = LawType(
    name="pan_tilt", rank=8, build=_build, params=_params, settings=SETTINGS,
    feature_types=("ibvs",), jacobians={"current": Current},
    min_points=(1, "one point fixes the pan and tilt rates"),
    depth_modes=("true", "constant"),
    # the contract moves its starts along these from the goal: the pan's axis at the start
    # (a move along wx and wy together is not a pan followed by a tilt: the two compose to a
    # turn about the optical axis too, which no head reaches); the tilt: tests/test_pan_tilt.py
    axes=("wy",),
    doc="IBVS of a pan/tilt head's two joint rates from point features (exercise 5)")
