"""The arm's step compiled (`control.arm_law`): one pass per episode over the camera chain, the
damped least-squares resolution and the Runge-Kutta integration of `control.arm`, the joint
speed scaling, the joint limits and the camera's motion.

The arithmetic is that of `control.arm` and `geometry.arm_kinematics` written out per episode
(scalar loops over the joints; the 6 × 6 system J Jᵀ + λ² I solved by Cholesky), so the numpy
functions stay the reference the tests hold it to (to rounding: the order of the sums is the
loops'); each episode's numbers are the same whatever shares its batch. The numpy path calls a
dozen small batched products per Jacobian, and the integration needs 4 per substep: compiled,
one episode's whole step stays in registers and the L1 cache.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vsexp.geometry.jit import OPTIONS as _OPTS
from vsexp.geometry.jit import kernel as _compile
from vsexp.geometry.kernels import exp_into

_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]
_B1 = numba.boolean[::1]
_OP_S = 1e-6  # the interpreter's time per scalar operation (`geometry.kernels._OP_S`)


@numba.njit(**_OPTS)
def chain(links, offset, q, T_f_c, F, M, zp, T_b_c, J):
    """ᴮT_C(q) into T_b_c (4, 4) and the camera Jacobian J_c(q) into J (6, n) for one q (n,),
    T_f_c (4, 4); F, M (4, 4) and zp (n, 6) scratch (`control.arm.camera_jacobian`)."""
    n = q.shape[0]
    for r in range(4):
        for c in range(4):
            F[r, c] = links[0, r, c]
    for i in range(n):
        for r in range(3):  # joint i's axis and a point on it
            zp[i, r] = F[r, 2]
            zp[i, 3 + r] = F[r, 3]
        th = q[i] + offset[i]
        c_, s_ = math.cos(th), math.sin(th)
        P = links[i + 1]
        for c in range(4):  # M = Rz(θ) P, then F ← F M
            M[0, c] = c_ * P[0, c] - s_ * P[1, c]
            M[1, c] = s_ * P[0, c] + c_ * P[1, c]
            M[2, c] = P[2, c]
            M[3, c] = P[3, c]
        for r in range(3):
            f0, f1, f2, f3 = F[r, 0], F[r, 1], F[r, 2], F[r, 3]
            for c in range(4):
                F[r, c] = f0 * M[0, c] + f1 * M[1, c] + f2 * M[2, c] + f3 * M[3, c]
    for r in range(3):  # the camera: F T_f_c
        for c in range(4):
            T_b_c[r, c] = F[r, 0] * T_f_c[0, c] + F[r, 1] * T_f_c[1, c] \
                + F[r, 2] * T_f_c[2, c] + F[r, 3] * T_f_c[3, c]
    T_b_c[3, 0] = T_b_c[3, 1] = T_b_c[3, 2] = 0.0
    T_b_c[3, 3] = 1.0
    rx, ry, rz = T_b_c[0, 3] - F[0, 3], T_b_c[1, 3] - F[1, 3], T_b_c[2, 3] - F[2, 3]
    for i in range(n):
        zx, zy, zz = zp[i, 0], zp[i, 1], zp[i, 2]
        dx, dy, dz = F[0, 3] - zp[i, 3], F[1, 3] - zp[i, 4], F[2, 3] - zp[i, 5]
        # the flange's velocity z × (p_n - p_i), carried to the camera: v - r × z
        vx = zy * dz - zz * dy - (ry * zz - rz * zy)
        vy = zz * dx - zx * dz - (rz * zx - rx * zz)
        vz = zx * dy - zy * dx - (rx * zy - ry * zx)
        for r in range(3):  # into the camera frame: Rᵀ
            J[r, i] = T_b_c[0, r] * vx + T_b_c[1, r] * vy + T_b_c[2, r] * vz
            J[3 + r, i] = T_b_c[0, r] * zx + T_b_c[1, r] * zy + T_b_c[2, r] * zz


@numba.njit(**_OPTS)
def cholesky(J, lam, A):
    """The Cholesky factor L of J Jᵀ + λ² I (J (6, n)) into A's lower triangle (6, 6); the
    product of L's diagonal returned (sqrt det: the manipulability where λ = 0), 0 where a
    pivot is not positive (and that factor NaN)."""
    n = J.shape[1]
    for r in range(6):
        for c in range(r + 1):
            s = 0.0
            for k in range(n):
                s += J[r, k] * J[c, k]
            A[r, c] = s
        A[r, r] += lam * lam
    prod = 1.0
    for j in range(6):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        if not d > 0.0:
            prod = 0.0
            d = math.nan
        d = math.sqrt(d)
        A[j, j] = d
        prod *= d
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    return prod


@numba.njit(**_OPTS)
def apply(J, A, nu, x, out):
    """q̇ = Jᵀ (L Lᵀ)⁻¹ ν into out (n,) for the Cholesky factor L of J Jᵀ + λ² I in A's lower
    triangle (`cholesky`); x (6,) scratch (`control.arm.resolve`)."""
    for i in range(6):  # L y = ν, then Lᵀ x = y
        s = nu[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(5, -1, -1):
        s = x[i]
        for k in range(i + 1, 6):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]
    for j in range(J.shape[1]):
        s = 0.0
        for i in range(6):
            s += J[i, j] * x[i]
        out[j] = s


@numba.njit(**_OPTS)
def rates(links, offset, q, T_f_c, nu, lam, F, M, zp, T, J, A, x, out):
    """q̇ = J_cᵀ (J_c J_cᵀ + λ² I)⁻¹ ν into out (n,) at q (n,) (`control.arm.resolve`)."""
    chain(links, offset, q, T_f_c, F, M, zp, T, J)
    cholesky(J, lam, A)
    apply(J, A, nu, x, out)


@numba.njit(**_OPTS)
def cond_bounds(A, Li):
    """Bounds (lo, hi) on cond(J)² = λ_max / λ_min of J Jᵀ from its Cholesky factor L (A's
    lower triangle, λ = 0): max diag(J Jᵀ) · max diag((J Jᵀ)⁻¹) ≤ cond² ≤ tr(J Jᵀ) tr((J Jᵀ)⁻¹)
    (`control.arm_law.halted`: the exact condition number only where they straddle the limit);
    Li (6, 6) scratch for L⁻¹. NaN where a pivot was not positive."""
    for j in range(6):  # L⁻¹, column by column
        for i in range(6):
            Li[i, j] = 0.0
        Li[j, j] = 1.0 / A[j, j]
        for i in range(j + 1, 6):
            s = 0.0
            for k in range(j, i):
                s -= A[i, k] * Li[k, j]
            Li[i, j] = s / A[i, i]
    tr, tri, dmax, dimax = 0.0, 0.0, 0.0, 0.0
    for i in range(6):
        d = 0.0  # (L Lᵀ)_ii
        for k in range(i + 1):
            d += A[i, k] * A[i, k]
        di = 0.0  # ((L Lᵀ)⁻¹)_ii = Σ_k (L⁻¹)_ki²
        for k in range(i, 6):
            di += Li[k, i] * Li[k, i]
        tr += d
        tri += di
        dmax = d if d > dmax else dmax
        dimax = di if di > dimax else dimax
    return dmax * dimax, tr * tri


def _arm_step_s(links, offset, q, T_f_c, nu, damping, dq_max, lo, hi, clamp, substeps,
                q_next, over, J, manip, cond2, D) -> float:
    n = q.shape[1]  # the camera chain (at most 2 + 4 substeps of it) and a solve each
    return _OP_S * q.shape[0] * (4 * substeps + 2) * (300 * n + 600)


@_compile(numba.void(_A3, _A1, _A2, _A3, _A2, _A1, _A2, _A1, _A1, _B1, numba.int64, _A2, _B1,
                     _A3, _A1, _A2, _A3), compile_s=6, interpreted_s=_arm_step_s)
def arm_step(links, offset, q, T_f_c, nu, damping, dq_max, lo, hi, clamp, substeps,
             q_next, over, J, manip, cond2, D):
    """One control step of every episode's arm (B episodes, n joints): the camera Jacobian J
    (B, 6, n) at q (B, n), its manipulability (B,) and bounds on its squared condition number
    cond2 (B, 2: `cond_bounds`); the joints q_next (B, n) after the camera twist ν (B, 6) over
    unit time (`control.arm.integrate`: undamped, one classical Runge-Kutta step of q̇ = J_c⁺ ν
    and one Newton correction onto the camera pose ᴮT_C(q) exp(ν); damped, λ = damping (B,),
    `substeps` Runge-Kutta steps), the whole step scaled to the joint step limits dq_max
    (B, n), then held within [lo, hi] (n,) where `clamp` (B,); whether it left them (B,); the
    camera's motion D = ᴮT_C(q)⁻¹ ᴮT_C(q_next) (B, 4, 4)."""
    B, n = q.shape
    F, M, T0, T1 = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
    zp, Jk, A, x = np.empty((n, 6)), np.empty((6, n)), np.empty((6, 6)), np.empty(6)
    k1, k2, k3, k4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    qc, qs, e, Tt, Li = np.empty(n), np.empty(n), np.empty(6), np.empty((4, 4)), np.empty((6, 6))
    for b in range(B):
        chain(links, offset, q[b], T_f_c[b], F, M, zp, T0, J[b])
        manip[b] = cholesky(J[b], 0.0, A)
        cond2[b, 0], cond2[b, 1] = cond_bounds(A, Li)
        lam = damping[b]
        for i in range(n):
            qc[i] = q[b, i]
        if lam == 0.0:  # one Runge-Kutta step (k1 from the factor at q), a Newton correction
            apply(J[b], A, nu[b], x, k1)
            _rk4(links, offset, qc, T_f_c[b], nu[b], 0.0, 1.0, F, M, zp, T1, Jk, A, x,
                 k1, k2, k3, k4, qs)
            chain(links, offset, qc, T_f_c[b], F, M, zp, T1, Jk)
            exp_into(nu[b, 0], nu[b, 1], nu[b, 2], nu[b, 3], nu[b, 4], nu[b, 5], M)
            for r in range(3):  # the target T0 exp(ν)
                for c in range(4):
                    Tt[r, c] = T0[r, 0] * M[0, c] + T0[r, 1] * M[1, c] + T0[r, 2] * M[2, c]
                Tt[r, 3] += T0[r, 3]
            _residual(T1, Tt, M, e)
            cholesky(Jk, 0.0, A)
            apply(Jk, A, e, x, k2)
            for i in range(n):
                qc[i] += k2[i]
        else:
            h = 1.0 / substeps
            for j in range(substeps):
                if j == 0:
                    cholesky(J[b], lam, A)
                    apply(J[b], A, nu[b], x, k1)
                else:
                    rates(links, offset, qc, T_f_c[b], nu[b], lam, F, M, zp, T1, Jk, A, x, k1)
                _rk4(links, offset, qc, T_f_c[b], nu[b], lam, h, F, M, zp, T1, Jk, A, x,
                     k1, k2, k3, k4, qs)
        worst = 0.0  # the largest |Δq_i| / dq_max_i (NaN-propagating)
        for i in range(n):
            r = abs(qc[i] - q[b, i]) / dq_max[b, i]
            if not worst >= r:
                worst = r
        scale = 1.0 / worst if worst > 1.0 else (1.0 if worst == worst else math.nan)
        out = False
        for i in range(n):
            v = q[b, i] + scale * (qc[i] - q[b, i])
            if v < lo[i] or v > hi[i]:
                out = True
                if clamp[b]:
                    v = lo[i] if v < lo[i] else hi[i]
            q_next[b, i] = v
        over[b] = out
        chain(links, offset, q_next[b], T_f_c[b], F, M, zp, T1, Jk)
        for r in range(3):  # D = T0⁻¹ T1, T0 rigid: [R0ᵀ R1, R0ᵀ (p1 - p0)]
            for c in range(3):
                D[b, r, c] = T0[0, r] * T1[0, c] + T0[1, r] * T1[1, c] + T0[2, r] * T1[2, c]
            D[b, r, 3] = T0[0, r] * (T1[0, 3] - T0[0, 3]) + T0[1, r] * (T1[1, 3] - T0[1, 3]) \
                + T0[2, r] * (T1[2, 3] - T0[2, 3])
        D[b, 3, 0] = D[b, 3, 1] = D[b, 3, 2] = 0.0
        D[b, 3, 3] = 1.0


@numba.njit(**_OPTS)
def _rk4(links, offset, qc, T_f_c, nu, lam, h, F, M, zp, T, J, A, x, k1, k2, k3, k4, qs):
    """One classical Runge-Kutta step of length h of q̇ = J_c⁺_λ ν, in place on qc (n,), k1
    the rates at qc (`control.arm.flow`)."""
    n = qc.shape[0]
    for i in range(n):
        qs[i] = qc[i] + 0.5 * h * k1[i]
    rates(links, offset, qs, T_f_c, nu, lam, F, M, zp, T, J, A, x, k2)
    for i in range(n):
        qs[i] = qc[i] + 0.5 * h * k2[i]
    rates(links, offset, qs, T_f_c, nu, lam, F, M, zp, T, J, A, x, k3)
    for i in range(n):
        qs[i] = qc[i] + h * k3[i]
    rates(links, offset, qs, T_f_c, nu, lam, F, M, zp, T, J, A, x, k4)
    for i in range(n):
        qc[i] = qc[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit(**_OPTS)
def _residual(T1, Tt, M, e):
    """The first-order twist e (6,) of T1⁻¹ Tt (both rigid (4, 4)): (R1ᵀ (p_t - p1),
    vee of the skew part of R1ᵀ R_t) (`control.arm.residual`); M (4, 4) scratch."""
    for r in range(3):
        for c in range(3):
            M[r, c] = T1[0, r] * Tt[0, c] + T1[1, r] * Tt[1, c] + T1[2, r] * Tt[2, c]
        e[r] = T1[0, r] * (Tt[0, 3] - T1[0, 3]) + T1[1, r] * (Tt[1, 3] - T1[1, 3]) \
            + T1[2, r] * (Tt[2, 3] - T1[2, 3])
    e[3] = 0.5 * (M[2, 1] - M[1, 2])
    e[4] = 0.5 * (M[0, 2] - M[2, 0])
    e[5] = 0.5 * (M[1, 0] - M[0, 1])
