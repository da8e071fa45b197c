"""A serial arm between the law and the camera: the commanded camera twist resolved to joint
rates by damped least squares and integrated in joint space.

The camera sits on the arm's flange at the constant pose T_f_c (`robot.flange`): its pose in
the arm's base frame is ᴮT_C(q) = T_base_flange(q) · T_f_c (`geometry.arm_kinematics`). Its
twist (v, ω) in its own frame per joint rate is the camera Jacobian

    J_c(q) = [[Rᵀ, -Rᵀ [p_c - p_f]×], [0, Rᵀ]] J0(q)        (B, 6, n)

(R the camera's rotation in the base frame, p_c and p_f the camera's and the flange's
positions: J0's flange velocity carried to the camera's centre and rotated into the camera
frame). The law's twist ν (constant over a step in the camera frame, as the free-flying camera
applies it: T ← T exp(ν)) becomes the joint rates

    q̇ = J_cᵀ (J_c J_cᵀ + λ² I)⁻¹ ν

with λ = `robot.damping` (λ = 0: the pseudo-inverse, J_c⁻¹ for six joints). Over a step the
joints follow q̇(t) = J_c(q(t))⁺_λ ν (`flow`). With λ = 0 and the arm away from singularities
this flow moves the camera by the free-flying camera's motion exp(ν) exactly, so `integrate`
puts the camera there: for a small twist (|ν| ≤ `arm_kernels.NU_STEP`) by the predictor
q + J_c(q)⁺ ν and Newton corrections onto that pose (`newton`), for a larger one by a
Runge-Kutta step of the flow per `arm_kernels.NU_STEP` of |ν| and one Newton correction (their
errors against the exact flow stated there and in `tests/test_arm_loop.py`); with λ > 0 the
camera lags where the arm is near a singularity, and the flow is integrated by `SUBSTEPS`
classical Runge-Kutta steps. The camera's pose after the step is
ᴮT_C(q_next), its motion ᴮT_C(q)⁻¹ ᴮT_C(q_next).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vsexp.geometry import arm_kinematics as kin
from vsexp.geometry import se3
from vsexp.geometry.arm_models import Arm

Array = NDArray[np.float64]

SUBSTEPS = 4
"""Runge-Kutta steps per control step of the damped arm's joint integration (`integrate`)."""


def camera_pose(arm: Arm, q: Array, T_f_c: Array) -> Array:
    """ᴮT_C(q) (B, 4, 4): the camera in the arm's base frame for q (B, n), T_f_c (B, 4, 4)."""
    return kin.fkine(arm, q) @ T_f_c


def camera_jacobian(arm: Arm, q: Array, T_f_c: Array) -> tuple[Array, Array]:
    """ᴮT_C(q) (B, 4, 4) and J_c(q) (B, 6, n): the camera's twist in its own frame per joint
    rate (the module docstring)."""
    T_b_f, J0 = kin.fkine_jacob0(arm, q)
    T_b_c = T_b_f @ T_f_c
    Rt = np.swapaxes(T_b_c[:, :3, :3], -1, -2)
    r = T_b_c[:, :3, 3] - T_b_f[:, :3, 3]
    v = J0[:, :3] - np.cross(r[:, :, None], J0[:, 3:], axis=1)  # the camera centre's velocity
    return T_b_c, np.concatenate([Rt @ v, Rt @ J0[:, 3:]], axis=1)


def resolve(J: Array, nu: Array, damping: Array) -> Array:
    """Joint rates q̇ (B, n) = Jᵀ (J Jᵀ + λ² I)⁻¹ ν of twists ν (B, 6), damping λ (B,)."""
    A = J @ np.swapaxes(J, -1, -2) + (damping ** 2)[:, None, None] * np.eye(6)
    return (np.swapaxes(J, -1, -2) @ np.linalg.solve(A, nu[:, :, None]))[..., 0]


def joint_rates(arm: Arm, q: Array, T_f_c: Array, nu: Array, damping: Array) -> Array:
    """q̇ (B, n) that gives the camera the twist ν (B, 6) at q (B, n), damped by λ (B,)."""
    return resolve(camera_jacobian(arm, q, T_f_c)[1], nu, damping)


def flow(arm: Arm, q: Array, T_f_c: Array, nu: Array, damping: Array,
         substeps: int = SUBSTEPS) -> Array:
    """The joints (B, n) after one step of the constant camera twist ν (B, 6): q̇ = J_c⁺_λ ν
    from q (B, n) over unit time, by `substeps` classical Runge-Kutta steps."""
    h = 1.0 / substeps

    def f(x: Array) -> Array:
        return joint_rates(arm, x, T_f_c, nu, damping)

    for _ in range(substeps):
        k1 = f(q)
        k2 = f(q + 0.5 * h * k1)
        k3 = f(q + 0.5 * h * k2)
        k4 = f(q + h * k3)
        q = q + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return q


def residual(T: Array, target: Array) -> Array:
    """The first-order twist (B, 6) of T⁻¹ target (B, 4, 4 rigid each): (Rᵀ (p* - p), the
    vee of the skew part of Rᵀ R*), the log's to second order in its size."""
    Rt = np.swapaxes(T[:, :3, :3], -1, -2)
    R = Rt @ target[:, :3, :3]
    w = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0],
                        R[:, 1, 0] - R[:, 0, 1]], axis=1)
    return np.concatenate([(Rt @ (target[:, :3, 3] - T[:, :3, 3])[..., None])[..., 0], w],
                          axis=1)


def integrate(arm: Arm, q: Array, T_f_c: Array, nu: Array, damping: Array,
              substeps: int = SUBSTEPS) -> Array:
    """The joints (B, n) after one step of the constant camera twist ν (B, 6) from q (B, n):
    the step the engine takes (`arm_kernels.arm_step`, the module docstring).

    Damped (λ > 0): `flow` with `substeps` Runge-Kutta steps. Undamped, a small twist
    (|ν| ≤ `arm_kernels.NU_STEP`, a converging episode's): `newton`, the predictor and Newton
    corrections onto ᴮT_C(q_0) exp(ν), where the exact flow takes the camera. A larger one:
    `flow` with one Runge-Kutta step per `arm_kernels.NU_STEP` of |ν| (`free_substeps`), then
    one Newton correction q ← q + J_c(q)⁺ e, e = `residual` of the camera's pose ᴮT_C(q)
    against ᴮT_C(q_0) exp(ν). The camera then ends at exp(ν) to about 1e-13; a six-joint arm's
    joints are the flow's to the camera's error. The redundant Panda's differ from the flow's
    in its self-motion (the joint motion that keeps the camera still), which the corrections
    leave alone: by the predictor's second-order error for a small twist (some 3e-3 rad at
    |ν| = 0.05, falling with |ν|²), by the Runge-Kutta steps' (about 1e-6 rad) for a larger one
    (`tests/test_arm_loop.py`)."""
    from vsexp.control.arm_kernels import MAX_SUBSTEPS, NU_STEP

    out = np.array(q, dtype=float)
    free = damping == 0.0
    if not np.all(free):
        out[~free] = flow(arm, q[~free], T_f_c[~free], nu[~free], damping[~free], substeps)
    norm = np.sqrt(sum(nu[:, i] * nu[:, i] for i in range(6)))  # (the kernel's order)
    # `free_substeps`: the least k >= 1 with k NU_STEP >= |ν| (1 for NaN), at most MAX_SUBSTEPS
    steps = 1 + np.sum(np.arange(1, MAX_SUBSTEPS) * NU_STEP < norm[:, None], axis=1)
    fast = free & (steps == 1)
    if np.any(fast):
        out[fast] = newton(arm, q[fast], T_f_c[fast], nu[fast])
    for s in np.unique(steps[free & ~fast]):  # (the groups of one substep count)
        rows = free & (steps == s)
        zero = np.zeros(int(rows.sum()))
        q1 = flow(arm, q[rows], T_f_c[rows], nu[rows], zero, int(s))
        target = camera_pose(arm, q[rows], T_f_c[rows]) @ se3.exp(nu[rows])
        T, J = camera_jacobian(arm, q1, T_f_c[rows])
        out[rows] = q1 + resolve(J, residual(T, target), zero)
    return out


def newton(arm: Arm, q: Array, T_f_c: Array, nu: Array) -> Array:
    """The undamped step of a small twist ν (B, 6) from q (B, n) (`arm_kernels.lanes_step`'s
    fast step): the predictor q + J_c(q)⁺ ν, then Newton corrections q ← q + J_c(q)⁺ e onto
    ᴮT_C(q_0) exp(ν) (e the `residual`) while e's largest component exceeds
    `arm_kernels.NEWTON_TOL`, at most `arm_kernels.NEWTON_MAX` of them."""
    from vsexp.control.arm_kernels import NEWTON_MAX, NEWTON_TOL

    zero = np.zeros(len(q))
    T0, J = camera_jacobian(arm, q, T_f_c)
    target = T0 @ se3.exp(nu)
    qc = q + resolve(J, nu, zero)
    active = np.ones(len(q), dtype=bool)
    for it in range(NEWTON_MAX + 1):
        T, J = camera_jacobian(arm, qc, T_f_c)
        e = residual(T, target)
        active &= (np.abs(e).max(axis=1) > NEWTON_TOL) & (it < NEWTON_MAX)
        if not np.any(active):
            break
        qc[active] += resolve(J[active], e[active], zero[active])
    return qc


def camera_motion(arm: Arm, q: Array, q_next: Array, T_f_c: Array) -> Array:
    """ᴮT_C(q)⁻¹ ᴮT_C(q_next) (B, 4, 4): the camera's motion in its own frame."""
    return se3.inv(camera_pose(arm, q, T_f_c)) @ camera_pose(arm, q_next, T_f_c)


IK_ITERATIONS = 200
"""Largest number of damped least-squares iterations of `solve`."""
IK_TOL = 1e-10
"""`solve`'s tolerance on the remaining camera-pose error |log(ᴮT_C(q)⁻¹ T*)| (m and rad)."""


def solve(arm: Arm, T_b_c: Array, T_f_c: Array, q: Array,
          iterations: int = IK_ITERATIONS, tol: float = IK_TOL) -> tuple[Array, NDArray]:
    """Inverse kinematics: joints (B, n) that put the camera at T_b_c (B, 4, 4) in the base
    frame, by damped least squares from q (B, n), and whether each is reached (B,) within tol
    and inside the joint limits.

    Each iteration moves the joints by J_c⁺_λ e with e = log(ᴮT_C(q)⁻¹ T*) the remaining motion
    in the camera frame and λ = min(0.1, |e|) (large far away, vanishing at the solution, so
    the last iterations are Newton's); a step is halved while it does not reduce |e|
    (at most 8 times). A joint that ends outside its limits is turned by a full turn where
    that brings it inside (the same pose: a half turn of the camera about its axis may come
    out either way round). The redundant Panda's solution is the one the iteration reaches
    from q (the minimum-norm step of each iteration): not necessarily the nearest."""
    q = np.array(q, dtype=float)
    e = error_at(arm, q, T_f_c, T_b_c, compiled_chain)
    r = np.linalg.norm(e, axis=1)
    for _ in range(iterations):
        rows = np.flatnonzero(r > tol)
        if not len(rows):
            break
        J = compiled_chain(arm, q[rows], T_f_c[rows], True)[1]
        dq = resolve(J, e[rows], np.minimum(0.1, r[rows]))
        s = np.ones(len(rows))
        for _ in range(9):  # halve each step while it does not reduce the error
            x = q[rows] + s[:, None] * dq
            e_new = error_at(arm, x, T_f_c[rows], T_b_c[rows], compiled_chain)
            r_new = np.linalg.norm(e_new, axis=1)
            worse = ~(r_new < r[rows])
            if not np.any(worse):
                break
            s[worse] *= 0.5
        better = r_new < r[rows]
        if not np.any(better):
            break
        took = rows[better]
        q[took], e[took], r[took] = x[better], e_new[better], r_new[better]
    lo, hi = arm.qlim
    for turn in (-2 * np.pi, 2 * np.pi):  # a revolute joint a turn away: the same pose
        q = np.where(((q < lo) | (q > hi)) & (lo <= q + turn) & (q + turn <= hi), q + turn, q)
    return q, (r <= tol) & np.all((lo <= q) & (q <= hi), axis=1)


def error_at(arm: Arm, q: Array, T_f_c: Array, T_b_c: Array, chain=None) -> Array:
    """The remaining camera motion log(ᴮT_C(q)⁻¹ T_b_c) (B, 6) (the camera frame); ᴮT_C by
    `chain` (`compiled_chain`) where given, else by numpy (`camera_pose`)."""
    T = camera_pose(arm, q, T_f_c) if chain is None else chain(arm, q, T_f_c, False)[0]
    return se3.log(se3.inv(T) @ T_b_c)


def compiled_chain(arm: Arm, q: Array, T_f_c: Array, jacobian: bool) -> tuple[Array, Array]:
    """ᴮT_C(q) (B, 4, 4) and, where `jacobian`, J_c(q) (B, 6, n) by the compiled chain
    (`arm_kernels.camera_chain`: `camera_jacobian`'s numbers to rounding, each episode's its
    own whatever shares the batch), for the inverse kinematics."""
    from vsexp.control.arm_kernels import camera_chain

    B = len(q)
    T, J = np.empty((4, 4, B)), np.empty((6, arm.n, B) if jacobian else (6, arm.n, 1))
    camera_chain(arm.links, arm.offset, np.ascontiguousarray(q.T, dtype=float),
                 np.ascontiguousarray(T_f_c.transpose(1, 2, 0), dtype=float), T, J, jacobian)
    # (C-contiguous, as numpy's own chain gives them: numpy's `@` sums a strided batch in
    # another order than a contiguous one, which would make an episode's bits its batch's)
    return np.ascontiguousarray(T.transpose(2, 0, 1)), np.ascontiguousarray(J.transpose(2, 0, 1))
