"""Levenberg–Marquardt-damped IBVS: v = λ (LᵀL + μ diag(LᵀL))⁻¹ Lᵀ e, with e = s* − s.

The Gauss–Newton step of IBVS (Eq. 15.11, v = λ L⁺ e) with Marquardt's damping (Marquardt
1963): the normal matrix H = LᵀL gains μ times its own diagonal, which shortens the step and
turns it towards the gradient Lᵀ e where H is poorly conditioned. It is the control law of
photometric visual servoing (Collewet and Marchand 2011, "Photometric visual servoing", IEEE
Trans. Robotics 27(4), 828–834: v = −λ (H + μ diag H)⁻¹ L_Iᵀ (I − I*), in their sign of e); here
it serves any registered feature type. μ is each episode's `controller.mu` (≥ 0).

It is IBVS with an augmented Jacobian: with D = diag(√(μ diag H)), J = [L; D] (m + 6, 6) has
JᵀJ = H + μ diag H and Jᵀ [e; 0] = Lᵀ e, so v = λ J⁺ [e; 0], solved by the same normal
equations and LDLᵀ as IBVS (`geometry.linalg.pinv_apply`), and the condition number reported
is that of the matrix it inverts, J (of H + μ diag H, its square). Where μ = 0 the episode takes
IBVS's own solve on L, so it is IBVS to the last bit. The Jacobian policies are IBVS's that
invert one matrix (current, desired, mean: the damping applies to that matrix).

A schedule (Collewet and Marchand 2011; ViSP's photometric example): `controller.mu` up to
step `controller.mu_from` - 1, `controller.mu_late` from that step on (0-based steps; unset:
μ throughout). ViSP's example damps with 0.01, then 1e-4 from its 90th pass (step 89).

No compiled steps are registered for it (`LAW.compiled` is empty): it runs the engine's generic
step, with a history kept or not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vsexp.common.setting import Param
from vsexp.control.ibvs import JACOBIANS, IBVSLaw, IBVSState
from vsexp.control.law import LawType, commanded_axes
from vsexp.features.base import Observation, Setup
from vsexp.features.depth import Batch

Array = NDArray[np.float64]

MU = Param(
    "controller.mu", "float", 1e-2,
    "Levenberg-Marquardt damping mu of controller.law = 'lm': v = gain (H + mu diag H)^-1 "
    "L^T e with H = L^T L; 0 gives IBVS", minimum=0, extra={"unit": ""})


MU_FROM = Param(
    "controller.mu_from", "int", None,
    "controller.law = 'lm': the step (0-based) from which the damping is controller.mu_late; "
    "unset: controller.mu throughout", minimum=0, maximum=10_000_000,
    extra={"unit": "steps"})
MU_LATE = Param(
    "controller.mu_late", "float", 1e-4,
    "controller.law = 'lm': the damping from step controller.mu_from on", minimum=0,
    extra={"unit": ""})


@dataclass
class LMParams(Batch):
    """The law's per-episode parameters (`Episodes.law_params`): the damping μ (B,), and the
    schedule's later damping (B,) from step `mu_from` (B,; inf: never)."""

    mu: Array
    mu_late: Array | None = None
    mu_from: Array | None = None


@dataclass
class LMState(IBVSState):
    """IBVS's state, and each episode's damping μ (B,) at this step, for `condition`; its
    schedule (`LMParams`) and the step."""

    mu: Array | None = None
    mu_early: Array | None = None
    mu_late: Array | None = None
    mu_from: Array | None = None
    k: int = 0
    M: Operators | None = None  # the damped operators of a constant Jacobian (`damped_operator`)
    M_group: NDArray | None = None  # each episode's operator in M (B,)
    M_mu: Array | None = None  # the μ it was formed with (B,)
    M_ratio: Array | None = None  # its conditioning indicator (B,)
    J_code: NDArray | None = None  # equal for episodes of the same constant Jacobian (B,)
    C: Array | None = None  # the condition number of a constant Jacobian's damped matrix (B,)
    C_mu: Array | None = None  # the μ each was computed for (NaN: none yet)


def damped(J: Array, mu: Array) -> Array:
    """[J; diag(√(μ diag JᵀJ))] (B, m + 6, 6) for J (B, m, 6), μ (B,): the matrix whose normal
    equations are LM's. diag JᵀJ is summed in a fixed order (`linalg.rowsum`), so an episode's
    numbers do not depend on its batch."""
    from vsexp.geometry.linalg import rowsum

    d = np.sqrt(mu[:, None] * rowsum(np.moveaxis(J * J, 1, 0)))  # (B, n)
    return np.concatenate([J, d[:, None, :] * np.eye(J.shape[-1])], axis=1)


def damped_apply(J: Array, e: Array, mu: Array) -> tuple[Array, Array]:
    """(JᵀJ + μ diag JᵀJ)⁻¹ Jᵀ e (B, 6) and the conditioning indicator of the matrix solved (B,)
    (as `linalg.pinv_apply`'s); where μ = 0, `pinv_apply(J, e)` itself (IBVS's solve)."""
    from vsexp.geometry.linalg import pinv_apply

    plain = mu == 0
    if plain.all():
        return pinv_apply(J, e)
    n = J.shape[-1]
    v, ratio = np.empty((len(J), n)), np.empty(len(J))
    if plain.any():
        v[plain], ratio[plain] = pinv_apply(J[plain], e[plain])
    d = ~plain
    zeros = np.zeros((int(d.sum()), n))
    v[d], ratio[d] = pinv_apply(damped(J[d], mu[d]), np.concatenate([e[d], zeros], axis=1))
    return v, ratio


def damped_operator(J: Array, mu: Array) -> tuple[Array, Array]:
    """M = (JᵀJ + μ diag JᵀJ)⁻¹ Jᵀ (B, 6, m) for J (B, m, 6), μ (B,) > 0, and the conditioning
    indicator of the matrix solved (B,): the damped step is then M e, for any e. The same LDLᵀ
    of the normal equations as `damped_apply`, with Jᵀ's m columns as right-hand sides."""
    from vsexp.geometry import kernels

    X, ratio = kernels.normal_solve(damped(J, mu).transpose(2, 1, 0), J.transpose(2, 1, 0))
    return np.ascontiguousarray(X.transpose(2, 0, 1)), ratio


def operator_apply(M: Array, e: Array, group: NDArray | None = None) -> Array:
    """M[group] e (B, 6) for the operators M (U, 6, m), each episode's group (B,) (None: M is
    (B, 6, m), the episodes' own), e (B, m), summed in an order that depends on m alone
    (`linalg.rowsum`'s, by the compiled `lm_kernels.operator_product`), so an episode's step
    does not depend on its batch, nor on which episodes share its operator."""
    from vsexp.control.lm_kernels import operator_product

    if group is None:
        group = np.arange(len(M))
    out = np.empty((len(e), M.shape[1]))
    operator_product(np.ascontiguousarray(M, dtype=np.float64),
                     np.ascontiguousarray(group, dtype=np.int64),
                     np.ascontiguousarray(e, dtype=np.float64), out)
    return out


def same_rows(J: Array) -> NDArray:
    """A code per episode (B,) for J (B, ...), equal where two episodes' J are the same bits
    (episodes with one desired image): a fingerprint of each (a dot product with fixed weights)
    groups candidates, which are then compared bit for bit, so codes never join two different
    matrices (a fingerprint that tells equal ones apart only loses the sharing)."""
    B = len(J)
    flat = np.ascontiguousarray(J).reshape(B, -1)
    if B < 2 or flat.shape[1] == 0:
        return np.arange(B) if flat.shape[1] else np.zeros(B, dtype=np.int64)
    weights = np.random.default_rng(0).random(flat.shape[1])
    with np.errstate(all="ignore"):
        fingerprint = np.ascontiguousarray(flat @ weights)
    _, code = np.unique(fingerprint.view(np.int64), return_inverse=True)
    code = code.reshape(-1).astype(np.int64)
    bits = flat.view(np.int64)
    counts = np.bincount(code)
    fresh = len(counts)
    for c in np.flatnonzero(counts > 1):
        members = np.flatnonzero(code == c)
        for lo in range(1, len(members), 64):  # (a bounded temporary)
            some = members[lo:lo + 64]
            other = some[~(bits[some] == bits[members[0]]).all(axis=1)]
            code[other] = np.arange(fresh, fresh + len(other))  # each apart (unshared)
            fresh += len(other)
    return code


def shared_groups(code: NDArray, mu: Array) -> tuple[NDArray, NDArray]:
    """(first, group): an episode per distinct (code, μ) pair (U,), and each episode's pair
    (B,) in [0, U)."""
    _, mu_code = np.unique(mu, return_inverse=True)
    key = code.astype(np.int64) * (int(mu_code.max(initial=0)) + 1) + mu_code.reshape(-1)
    _, first, group = np.unique(key, return_index=True, return_inverse=True)
    return first, group.reshape(-1).astype(np.int64)


@dataclass(frozen=True)
class Operators:
    """The distinct damped operators M (U, 6, m) of a batch and their conditioning indicators
    (U,): not a per-episode array, so compaction keeps it whole (`LMState.M_group` is each
    episode's)."""

    M: Array
    ratio: Array


def damped_condition(J: Array, mu: Array) -> Array:
    """The condition number (B,) of the matrix LM inverts: of [J; D] (`damped`), or of J where
    μ = 0 (IBVS's)."""
    from vsexp.geometry.linalg import condition_number

    plain = mu == 0
    if plain.all():
        return condition_number(J)
    out = np.empty(len(J))
    if plain.any():
        out[plain] = condition_number(J[plain])
    out[~plain] = condition_number(damped(J[~plain], mu[~plain]))
    return out


class LMLaw(IBVSLaw):
    """IBVS whose solve is damped by each episode's μ (see the module docstring)."""

    def start(self, ep, look) -> LMState:
        state = super().start(ep, look)
        p = ep.law_params
        return LMState(**vars(state), mu=p.mu, mu_early=p.mu, mu_late=p.mu_late,
                       mu_from=p.mu_from)

    def error(self, state: LMState, ep, obs: Observation, k: int) -> Array:
        state.k = k
        if state.mu_from is not None:
            state.mu = np.where(k >= state.mu_from, state.mu_late, state.mu_early)
        return super().error(state, ep, obs, k)

    def command(self, state: LMState, ep, obs: Observation, exact: bool):
        L = None
        if self.policy.current:
            depth = self.depth.current(self.features, obs, ep, state.depth)
            L = self.columns(self.features.interaction(state.meas, depth, ep.cam_model))
        J = self.policy.used(L, state.L_star)
        if L is None and np.any(state.mu > 0):
            # a constant Jacobian (the desired image's): where μ > 0 its damped operator is
            # formed once for each damping of the schedule, and a step is one product, as
            # ViSP's example forms (μ diag H + H)⁻¹ once (the same solve as `damped_apply`, not
            # its bits); the choice is each episode's own (its μ), never its batch's
            if state.M is None or not np.array_equal(state.M_mu, state.mu):
                mu = np.where(state.mu > 0, state.mu, 1.0)
                first, state.M_group = shared_groups(self._codes(state), mu)
                state.M = Operators(*damped_operator(J[first], mu[first]))
                state.M_ratio = state.M.ratio[state.M_group]
                state.M_mu = state.mu.copy()
            on = state.mu > 0
            ratio = state.M_ratio.copy()
            if on.all():
                v = operator_apply(state.M.M, state.e, state.M_group)
            else:
                v = np.empty((len(J), J.shape[-1]))
                v[on] = operator_apply(state.M.M, state.e[on], state.M_group[on])
                v[~on], ratio[~on] = damped_apply(J[~on], state.e[~on], state.mu[~on])
        else:
            v, ratio = damped_apply(J, state.e, state.mu)
        v = self.widen(v)
        v *= ep.gain
        singular = ~(ratio > ep.cond_limit ** -2)
        state.L = L
        jcond = np.full(len(v), np.nan)
        if exact:
            jcond = self.condition(state, np.ones(len(v), dtype=bool))
            singular |= jcond > ep.cond_limit
        return v, singular, jcond

    def condition(self, state: LMState, rows: NDArray) -> Array:
        if self.policy.current or state.L_star is None:
            L, L_star = (None if M is None else M[rows] for M in (state.L, state.L_star))
            return damped_condition(self.policy.used(L, L_star), state.mu[rows])
        # a constant Jacobian: its damped matrix's condition number changes with μ alone, so
        # it is computed once for each damping of the schedule (the same function of the same
        # matrix: the same bits as at every step)
        if state.C is None:
            state.C, state.C_mu = np.full(len(state.mu), np.nan), np.full(len(state.mu), np.nan)
        need = rows & ~(state.C_mu == state.mu)
        if need.any():  # once for each distinct matrix and damping (`same_rows`)
            rows_needed = np.flatnonzero(need)
            first, group = shared_groups(self._codes(state)[need], state.mu[need])
            state.C[need] = damped_condition(state.L_star[rows_needed[first]],
                                             state.mu[rows_needed[first]])[group]
            state.C_mu[need] = state.mu[need]
        return state.C[rows]

    @staticmethod
    def _codes(state: LMState) -> NDArray:
        """`same_rows` of the constant Jacobian, computed once (compaction keeps its rows)."""
        if state.J_code is None:
            state.J_code = same_rows(state.L_star)
        return state.J_code


def _build(setup: Setup) -> LMLaw:
    return LMLaw(setup.features, setup.settings["controller.jacobian"],
                 setup.feature.depth_source(setup.depth_mode), commanded_axes(setup.settings))


def _params(setup: Setup) -> LMParams:
    table = setup.table
    mu = np.array(table["controller.mu"].to_numpy(), dtype=float)
    start = table["controller.mu_from"]
    if start.isna().all():
        return LMParams(mu)
    return LMParams(mu, np.array(table["controller.mu_late"].to_numpy(), dtype=float),
                    np.array(start.fillna(np.inf).to_numpy(), dtype=float))


LAW = LawType(
    name="lm", rank=2, build=_build, params=_params, settings=(MU, MU_FROM, MU_LATE),
    # the policies that invert one matrix; second order combines two pseudo-inverses
    jacobians={name: p for name, p in JACOBIANS.items() if name != "second_order"},
    doc="Levenberg-Marquardt-damped IBVS, v = λ (LᵀL + μ diag LᵀL)⁻¹ Lᵀ e (Collewet and "
        "Marchand 2011)")
