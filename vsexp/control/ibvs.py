"""Image-based visual servoing as a law object (Eq. 15.11): v = λ J⁺ e for stacked features.

The law holds the features (`features.base.Stack`, from the registry), a Jacobian policy (where
the interaction matrix is evaluated: `JACOBIANS`) and a depth source (`features.depth`, or the
point features' estimator). It never names a feature type. Its declaration (`LAW`) registers
the compiled point-IBVS steps (`control.fused`) for the point feature alone.

The solves are imported where they are used, not at the top: the parameter table reads every
law module's declaration, and the commands that only read a file must not wait for numba.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vsexp.control import trajectory as traj
from vsexp.control.law import LawType, commanded_axes, singularity
from vsexp.features.base import Measurement, Observation, Setup, Stack
from vsexp.features.depth import Batch

Array = NDArray[np.float64]


class Current:
    """J = L(s, Z): the interaction matrix at the current features (the chapter's default).

    A policy says which matrix the law inverts (`used`); `velocity` is pinv(J) e of that matrix,
    except where a policy combines two pseudo-inverses (second order)."""

    name, current, desired = "current", True, False

    def velocity(self, L, L_star, pinv_star, e):
        from vsexp.geometry.linalg import pinv_apply

        return pinv_apply(self.used(L, L_star), e)

    def used(self, L, L_star):
        return L


class Desired(Current):
    """J = L(s*, Z*): fixed at the goal for the whole episode."""

    name, current, desired = "desired", False, True

    def used(self, L, L_star):
        return L_star


class Mean(Current):
    """J = (L + L*) / 2 (Malis 2004)."""

    name, current, desired = "mean", True, True

    def used(self, L, L_star):
        return 0.5 * (L + L_star)


class SecondOrder(Current):
    """v = (L⁺ + L*⁺) e / 2 (Eq. 15.12); the condition number reported is the current one's
    (the desired pseudo-inverse is fixed for the episode)."""

    name, current, desired = "second_order", True, True

    def velocity(self, L, L_star, pinv_star, e):
        from vsexp.geometry import kernels
        from vsexp.geometry.linalg import pinv_apply

        v, ratio = pinv_apply(L, e)
        v_star = kernels.products(pinv_star.transpose(1, 2, 0), e.T[None])[:, 0].T
        return 0.5 * (v + v_star), ratio


JACOBIANS = {p.name: p for p in (Current, Desired, SecondOrder, Mean)}
"""`controller.jacobian` -> its policy."""


@dataclass
class IBVSState(Batch):
    """Per episode: the desired interaction matrix (B, m, 6) and, for second order, its
    pseudo-inverse (B, 6, m) (None where the policy needs neither); the depth source's state;
    this step's measurement (its features s, (B, m)) and error e (B, m), set by `error`, and
    interaction matrix L (B, m, 6; None where the policy needs none), set by `command` (for
    `condition`); on a trajectory of the desired features (`control.trajectory`), its plan and
    this step's feedforward rate ds (B, m), set by `error` (None without one); for the
    estimated feedforward of a moving goal, the last step's features
    goal_s (B, m) and the matrix goal_jac (B, m, 6) its command inverted (`goal_twist`)."""

    L_star: Array | None = None
    pinv_star: Array | None = None
    depth: Batch | None = None
    meas: Measurement | None = None
    e: Array | None = None
    L: Array | None = None
    plan: traj.Trajectory | None = None
    ds: Array | None = None
    goal_s: Array | None = None
    goal_jac: Array | None = None


class IBVSLaw:
    """IBVS on `features` with a Jacobian policy (a `JACOBIANS` name) and a depth source."""

    compiled = None  # set by the assembly from the registration (`control.law`)
    trajectory: str | None = None  # the desired features' trajectory kind, None: a still goal

    def __init__(self, features: Stack, jacobian: str, depth: Any,
                 axes: NDArray | None = None):
        self.features, self.policy, self.depth = features, JACOBIANS[jacobian](), depth
        self.uses_plane, self.uses_image = features.uses_plane, features.uses_image
        self.axes = axes

    def columns(self, L: Array | None) -> Array | None:
        """L (B, m, 6) on the commanded axes alone (B, m, n), or L itself with all six."""
        return L if L is None or self.axes is None else np.ascontiguousarray(L[..., self.axes])

    def widen(self, v: Array) -> Array:
        """The commanded velocity (B, n) as a twist (B, 6), exactly zero off the axes."""
        if self.axes is None:
            return v
        out = np.zeros((len(v), 6))
        out[:, self.axes] = v
        return out

    def start(self, ep, look: Callable[[Array], Observation]) -> IBVSState:
        state = IBVSState(depth=self.depth.start(ep))
        if self.policy.desired:
            def goal_view():
                known = np.all(np.isfinite(ep.T_w_goal), axis=(1, 2))
                return look(np.where(known[:, None, None], ep.T_w_goal, ep.T0))
            depth = self.depth.desired(self.features, ep, goal_view)
            state.L_star = self.columns(self.features.interaction(ep.feature_params.s_star,
                                                                  depth, ep.cam_model))
            if isinstance(self.policy, SecondOrder):
                from vsexp.geometry.linalg import pinv

                state.pinv_star = pinv(state.L_star)[0]
        if self.trajectory is not None:  # from the noise-free initial view to the goal's
            s0 = self.features.measure(look(ep.T0), ep.cam_model).s
            state.plan = traj.plan(s0, ep.feature_params.s_star.s, ep.law_params)
        return state

    def error(self, state: IBVSState, ep, obs: Observation, k: int) -> Array:
        from vsexp.geometry.linalg import norm

        if state.meas is not None and self.uses_image:  # a tracking feature's prediction
            obs = replace(obs, prior=state.meas)
        state.meas = self.features.measure(obs, ep.cam_model)
        state.e = self.features.error(ep.feature_params.s_star.s, state.meas.s)
        if state.plan is None:
            return norm(state.e)
        # on a trajectory: servo on s*(k) with its rate as feedforward; stop at the goal
        enorm = norm(state.e)
        state.e = self.features.error(traj.desired(state.plan, k), state.meas.s)
        state.ds = state.plan.params.feedforward[:, None] * traj.rate(state.plan, k)
        return enorm

    def lost(self, state: IBVSState, ep):
        """The episodes whose measurement, or desired one, lost a feature in the image
        (`features.discs`), None where no feature can lose one."""
        from vsexp.features.discs import lost_of

        now = lost_of(state.meas)
        goal = lost_of(getattr(getattr(ep, "feature_params", None), "s_star", None))
        return now if goal is None else goal if now is None else now | goal

    def command(self, state: IBVSState, ep, obs: Observation, exact: bool):
        L = None
        if self.policy.current:
            depth = self.depth.current(self.features, obs, ep, state.depth)
            L = self.columns(self.features.interaction(state.meas, depth, ep.cam_model))
        v, ratio = self.policy.velocity(L, state.L_star, state.pinv_star, state.e)
        v = self.widen(v)
        v *= ep.gain
        if state.ds is not None:  # the trajectory's feedforward, L⁺ ṡ*, on the axes in gain
            v_ff = self.widen(self.policy.velocity(L, state.L_star, state.pinv_star,
                                                   state.ds)[0])
            v += np.where(ep.gain > 0, v_ff, 0.0)
        state.L = L
        singular, jcond = singularity(ratio, ep.cond_limit, exact,
                                      lambda: self.policy.used(L, state.L_star))
        return v, singular, jcond

    def condition(self, state: IBVSState, rows: NDArray) -> Array:
        from vsexp.geometry.linalg import condition_number

        L, L_star = (None if M is None else M[rows] for M in (state.L, state.L_star))
        return condition_number(self.policy.used(L, L_star))

    def motion(self, state, v, moving, clipped) -> None:
        return None

    def moved(self, state: IBVSState, obs: Observation, v: Array, D, cam) -> None:
        self.depth.update(state.depth, obs, v, cam)

    def depth_error(self, state: IBVSState, Z: Array) -> Array | None:
        return self.depth.error(state.depth, Z)

    def goal_twist(self, state: IBVSState, u_prev: Array, k: int) -> Array:
        """The goal's motion over the last step in the camera frame (B, 6): the feature motion
        the camera's own displacement u_prev does not explain, u_prev − J⁺ Δs (Chaumette and
        Hutchinson 2006: ∂e/∂t ≈ Δe − J u; Δs ≈ J (u − v_goal) to first order), J the
        matrix the last step's command inverted; NaN at the first step."""
        from vsexp.geometry.linalg import pinv_apply

        s, J = state.meas.s, self.policy.used(state.L, state.L_star)
        z = np.full((len(s), 6), np.nan)
        if k > 0 and state.goal_s is not None:
            z = u_prev - pinv_apply(state.goal_jac, self.features.error(s, state.goal_s))[0]
        state.goal_s, state.goal_jac = s, J
        return z

    def trace(self, state: IBVSState, ep, Z: Array, T_next: Array) -> dict[str, Array]:
        z_est = self.depth.estimate(state.depth)
        return {"s": state.meas.s, "z_est": np.full_like(Z, np.nan) if z_est is None else z_est,
                "pose_est": np.full_like(T_next, np.nan)}


def _build(setup: Setup) -> IBVSLaw:
    law = IBVSLaw(setup.features, setup.settings["controller.jacobian"],
                  setup.feature.depth_source(setup.depth_mode), commanded_axes(setup.settings))
    law.trajectory = _trajectory(setup)
    return law


def _trajectory(setup: Setup) -> str | None:
    """The batch's trajectory kind (`control.trajectory`), None without one: with the point
    features alone (the spec refuses desired.trajectory for any other feature type, and a
    setting no episode reads changes nothing: tests/test_settings_used.py)."""
    return traj.kind_of(setup.settings) if setup.feature.name in traj.FEATURE_TYPES else None


def _params(setup: Setup) -> traj.TrajectoryParams | None:
    """The trajectory's per-episode settings (`control.trajectory`), None without one."""
    kind = _trajectory(setup)
    return None if kind is None else traj.params(setup.table, kind)


def _point_steps():
    """The compiled point-IBVS steps (`control.fused`), imported when first asked."""
    from vsexp.control.fused import POINT_STEPS

    return POINT_STEPS


LAW = LawType(
    name="ibvs", rank=0, build=_build, params=_params, jacobians=JACOBIANS,
    # the desired features' trajectory (exercise 4j), on the point features alone
    settings=traj.SETTINGS,
    # the fused steps serve the point feature (every target point, in pixels) alone
    compiled={"ibvs": _point_steps},
    # the same bits without noise and with the exponential motion; rounding otherwise
    # (libm's log and cos against numpy's, numpy's `@`: tests/test_fused.py)
    compiled_tolerance=1e-9,
    feedforward=("known", "estimated"),
    doc="image-based visual servoing, v = λ J⁺ e on the stacked features (Eq. 15.11)")
