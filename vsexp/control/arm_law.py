"""Any law with a serial arm between it and the camera (`robot.arm`): the law commands the
camera's twist as always, and the arm (`control.arm`) turns it into joint rates, integrates
them over the step and moves the camera where its joints take it.

The camera starts at `initial.pose`. With `robot.q0` given, the joints start there, which
places the arm's base in the world: T_w_b = T0 · ᴮT_C(q0)⁻¹. Without it, the base is placed
so that the arm is at its nominal configuration qn where the camera reaches its goal,
T_w_b = T_w_goal · ᴮT_C(qn)⁻¹, and the start's joints are solved by inverse kinematics
(`control.arm.solve`, damped least squares from qn) for ᴮT_C(q0) = T_w_b⁻¹ T0; a start the
iteration does not reach, or reaches only outside the joint limits, ends the episode at step
0 as `unreachable` (a status, not a validation error: a sweep's random starts are known only
per episode; where the desired pose is unknown, `desired.pstar`, the joints start at qn).
Each step, after the speed limit, the joints after the step q_next are integrated (`halted`);
their joint speed limits (`robot.speed_limits` = "on": the model's qd_max, rad/s, at
`loop.period` s per step, one second where unset) scale the whole step Δq = q_next - q down
where a joint would exceed its limit, keeping its direction. The episode ends before moving as

- `arm_singular` where the camera Jacobian's condition number exceeds `controller.cond_limit`
  (the undamped resolution would be unbounded there), or q_next is not finite;
- `joint_limit` where q_next leaves the joint limits and `robot.limits` = "stop"; with
  "clamp" the joints stop at their limits and the camera moves where they then take it.

The camera's motion is ᴮT_C(q)⁻¹ ᴮT_C(q_next) (`motion`), which the inner law learns from.
The arm's metrics (`own_metrics`): the joint path Σ|Δq| (rad, Euclidean over the joints),
the smallest Yoshikawa manipulability sqrt(det(J_c J_cᵀ)) at the configurations of the steps
(the camera Jacobian's equals the flange's J0's: the two differ by a twist transformation of
determinant 1), and the largest joint speed max|Δq_i| / T (rad/s).
Over point IBVS the steps after the first run fused (`control.fused_arm`: the same step
compiled, lanes of episodes side by side); any other inner law runs on the generic step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vsexp.common.metrics import CODES
from vsexp.control import arm as chain
from vsexp.features.depth import Batch
from vsexp.geometry import se3
from vsexp.geometry.arm_models import ARMS, Arm

Array = NDArray[np.float64]
JOINT_LIMIT, ARM_SINGULAR = CODES["joint_limit"], CODES["arm_singular"]
UNREACHABLE = CODES["unreachable"]
LIMITS = ("stop", "clamp")
SPEED_LIMITS = ("on", "off")
METRICS = ("joint_path", "min_manipulability", "max_joint_speed")
"""The arm's own metrics (`common.metrics`), NaN for an episode without an arm."""
NO_ARM = "none"
ARM_CHOICES = (NO_ARM, *ARMS)
_BOUNDED, _MARGIN = 1e8, 1e-6
"""The bounds on cond(J_c)² decide the singularity test up to cond² = 1e8, off the limit by
more than a relative 1e-6 (their rounding there is some eps · cond², far below it)."""


@dataclass
class ArmParams(Batch):
    """Per episode: the start's joints q0 (B, n) (NaN rows: solved at the start), the
    flange-to-camera pose T_f_c (B, 4, 4), the damping λ (B,), whether limits clamp rather
    than stop (B,), the sample period T (B,, s per step) and the largest joint step
    qd_max · T (B, n; inf without speed limits)."""

    q0: Array
    T_f_c: Array
    damping: Array
    clamp: NDArray
    period: Array
    dq_max: Array


@dataclass
class ArmState(Batch):
    """The inner law's state, and per episode the joints q and those after this step q_next
    (B, n), the arm's parameters, whether the start was reached (B,), and the metrics'
    accumulators (B,): the joint path, the smallest manipulability, the largest joint step."""

    inner: Any
    q: Array
    q_next: Array | None = None
    p: ArmParams | None = None
    reached: NDArray | None = None
    D: Array | None = None
    joint_path: Array | None = None
    min_manip: Array | None = None
    max_dq: Array | None = None


class ArmLaw:
    """`inner` (any law without its own motion) with the arm `arm` carrying its camera."""

    def __init__(self, inner: Any, arm: Arm, params: ArmParams) -> None:
        self.inner, self.arm, self.params = inner, arm, params
        self.compiled = None
        self.uses_plane, self.uses_image = inner.uses_plane, inner.uses_image

    def __getattr__(self, name: str) -> Any:  # what the engine or a report asks the law
        if name == "inner":  # (not yet set: a copy being built)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def start(self, ep, look) -> ArmState:
        q, reached = start_joints(self.arm, self.params, ep.T0, ep.T_w_goal)
        B = len(q)
        return ArmState(self.inner.start(ep, look), q, p=self.params, reached=reached,
                        joint_path=np.zeros(B), min_manip=np.full(B, np.inf),
                        max_dq=np.zeros(B))

    def error(self, state: ArmState, ep, obs, k):
        return self.inner.error(state.inner, ep, obs, k)

    def lost(self, state: ArmState, ep):
        """The inner law's lost features (`features.discs`), from its own state."""
        own = getattr(self.inner, "lost", None)
        return None if own is None else own(state.inner, ep)

    def command(self, state: ArmState, ep, obs, exact: bool):
        v, singular, jcond = self.inner.command(state.inner, ep, obs, exact)
        self._cond_limit = ep.cond_limit  # this step's running episodes', for `halted`
        return v, singular, jcond

    def halted(self, state: ArmState, v: Array) -> NDArray:
        """The joints after the step (`state.q_next`) and the camera's motion (`state.D`),
        compiled (`control.arm_kernels`), and each episode's own end (0: none)."""
        from vsexp.control import arm_kernels as kernels  # (numba: not when a file is read)
        from vsexp.geometry.linalg import condition_number

        p, arm = state.p, self.arm
        own = getattr(self.inner, "halted", None)
        code = np.zeros(len(v), dtype=np.int64) if own is None else own(state.inner, v)
        B = len(v)
        state.q_next, over = np.empty((B, arm.n)), np.empty(B, dtype=bool)
        J, manip, state.D = np.empty((B, 6, arm.n)), np.empty(B), np.empty((B, 4, 4))
        cond2 = np.empty((B, 2))
        c = np.ascontiguousarray
        kernels.arm_step(c(arm.links), c(arm.offset), c(state.q, dtype=float), c(p.T_f_c),
                         c(v, dtype=float), c(p.damping, dtype=float), c(p.dq_max),
                         c(arm.qlim[0]), c(arm.qlim[1]), c(p.clamp, dtype=bool),
                         chain.SUBSTEPS, state.q_next, over, J, manip, cond2, state.D)
        np.fmin(state.min_manip, manip, out=state.min_manip)
        # cond(J_c) > cond_limit: decided by the bounds on cond² (`arm_kernels.cond_bounds`)
        # where they lie on one side of the limit by more than their rounding (cond² at most
        # `_BOUNDED`: J Jᵀ's eigenvalues are then good to far better than `_MARGIN`), by the
        # exact condition number (singular values of J_c) elsewhere, or where they are NaN
        limit2 = self._cond_limit * self._cond_limit
        lo, hi = cond2[:, 0], cond2[:, 1]
        bad = (lo <= _BOUNDED) & (lo * (1.0 - _MARGIN) > limit2)
        unsure = ~bad & ~((hi <= _BOUNDED) & (hi * (1.0 + _MARGIN) <= limit2))
        if np.any(unsure):
            bad[unsure] = ~(condition_number(J[unsure]) <= self._cond_limit[unsure])
        bad |= ~np.all(np.isfinite(state.q_next), axis=1)
        code = np.where((code == 0) & ~state.reached, UNREACHABLE, code)
        code = np.where((code == 0) & bad, ARM_SINGULAR, code)  # (its joint step meaningless)
        return np.where((code == 0) & over & ~p.clamp, JOINT_LIMIT, code)

    def motion(self, state: ArmState, v, moving, clipped) -> Array:
        return np.where(moving[:, None, None], state.D, np.eye(4))

    def compose(self, T: Array, D: Array) -> Array:
        """T D (B, 4, 4), each entry Σ_k T_ik D_kj summed left to right (`control.law`: the
        product `control.fused_arm` writes out, to the bit)."""
        return (T[:, :, 0, None] * D[:, None, 0, :] + T[:, :, 1, None] * D[:, None, 1, :]
                + T[:, :, 2, None] * D[:, None, 2, :] + T[:, :, 3, None] * D[:, None, 3, :])

    def moved(self, state: ArmState, obs, v, D, cam) -> None:
        moving = np.any(v != 0, axis=1)
        dq = np.where(moving[:, None], state.q_next - state.q, 0.0)
        state.joint_path += np.sqrt(np.sum(dq * dq, axis=1))
        np.maximum(state.max_dq, np.abs(dq).max(axis=1), out=state.max_dq)
        state.q = state.q + dq
        self.inner.moved(state.inner, obs, v, D, cam)

    def own_metrics(self, state: ArmState) -> dict[str, Array]:
        """The arm's metrics (`METRICS`) of the running episodes (B,), as they stand."""
        manip = np.where(np.isinf(state.min_manip), np.nan, state.min_manip)
        return {"joint_path": state.joint_path, "min_manipulability": manip,
                "max_joint_speed": state.max_dq / state.p.period}

    def condition(self, state: ArmState, rows):
        return self.inner.condition(state.inner, rows)

    def depth_error(self, state: ArmState, Z):
        return self.inner.depth_error(state.inner, Z)

    def trace(self, state: ArmState, ep, Z, T_next):
        return self.inner.trace(state.inner, ep, Z, T_next)

    def goal_twist(self, state: ArmState, u_prev, k):
        return self.inner.goal_twist(state.inner, u_prev, k)


def speed_scale(dq: Array, dq_max: Array) -> Array:
    """The factor (B,) in (0, 1] that brings every joint's step |Δq_i| (B, n) within its
    limit dq_max (B, n): the whole step is scaled, its direction kept."""
    over = np.max(np.abs(dq) / dq_max, axis=1)
    return 1.0 / np.maximum(over, 1.0)


def start_joints(arm: Arm, p: ArmParams, T0: Array, T_w_goal: Array) -> tuple[Array, NDArray]:
    """The start's joints (B, n) and whether each start is reached (B,): robot.q0 where given,
    else solved for the base that has the arm at qn at the goal (the module docstring)."""
    q = p.q0.copy()
    solve = np.isnan(q).any(axis=1)
    reached = np.ones(len(q), dtype=bool)
    known = solve & np.isfinite(T_w_goal).all(axis=(1, 2))
    q[solve & ~known] = arm.qn
    if np.any(known):
        T_f_c, qn = p.T_f_c[known], np.broadcast_to(arm.qn, (int(known.sum()), arm.n))
        T_w_b = T_w_goal[known] @ se3.inv(chain.camera_pose(arm, qn, T_f_c))
        q[known], reached[known] = chain.solve(arm, se3.inv(T_w_b) @ T0[known], T_f_c, qn)
    return q, reached


def arm_problem(settings: dict[str, Any]) -> tuple[str, str] | None:
    """(key, why) for arm settings that do not fit the arm, or None."""
    name = settings.get("robot.arm") or NO_ARM
    if name == NO_ARM:
        return None
    # the engine's own motion replaces a law's there (`control.engine._step`)
    if settings.get("controller.motion") == "delta":
        return "robot.arm", ("an arm moves the camera where its joints take it; "
                             "controller.motion = 'delta' (the first-order motion) has no arm: "
                             "remove one of them")
    if settings.get("loop.latency") or any(settings.get(k) not in (None, 0.0) for k in
                                           ("robot.tau", "robot.wn")) \
            or settings.get("controller.feedforward") not in (None, "none"):
        return "robot.arm", ("the arm runs in the ideal loop alone (no loop.latency, robot.tau, "
                             "robot.wn or controller.feedforward yet)")
    q0 = settings.get("robot.q0")
    if q0 is None:
        return None
    arm = ARMS[name]
    if len(q0) != arm.n:
        return "robot.q0", (f"{len(q0)} joint angles given; the {name} has {arm.n} joints, "
                            "expected one angle (rad) each")
    lo, hi = arm.qlim
    q = np.asarray(q0, dtype=float)
    if not np.all((lo <= q) & (q <= hi)):
        i = int(np.argmax(~((lo <= q) & (q <= hi))))
        return "robot.q0", (f"joint {i + 1} at {q[i]:.4g} rad is outside the {name}'s limits "
                            f"[{lo[i]:.4g}, {hi[i]:.4g}] rad")
    return None


def arm_params(arm: Arm, q0: list, T_f_c: Array, damping: Array, limits: list,
               speed_limits: list | None = None, period: Array | None = None) -> ArmParams:
    """ArmParams of the batch's cells: q0 a list of joint vectors or None (solved at the
    start), speed_limits "on"/"off" (default on), period s per step (NaN or default: 1)."""
    B = len(damping)
    q = np.array([np.full(arm.n, np.nan) if c is None or (isinstance(c, float) and np.isnan(c))
                  else np.asarray(c, dtype=float) for c in q0]).reshape(B, arm.n)
    T = np.ones(B) if period is None else np.where(np.isnan(period), 1.0, period)
    on = np.ones(B, dtype=bool) if speed_limits is None else \
        np.array([m != "off" for m in speed_limits])
    dq_max = np.where(on[:, None], arm.qd_max * T[:, None], np.inf)
    return ArmParams(q, T_f_c, damping, np.array([m == "clamp" for m in limits]), T, dq_max)


def with_arm(law: Any, arm: Arm, p: ArmParams) -> ArmLaw:
    """`law` with `arm` between it and the camera; where `law` has compiled steps, the arm's
    fused steps are bound to it (`control.fused_arm.ARM_STEPS`: a stepper where they serve
    the inner law, point IBVS, the generic step otherwise)."""
    out = ArmLaw(law, arm, p)
    if getattr(law, "compiled", None) is not None:  # (numba is loaded for those already)
        from vsexp.control.fused_arm import ARM_STEPS

        out.compiled = ARM_STEPS
    return out

