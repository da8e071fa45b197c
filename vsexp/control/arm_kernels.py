"""The arm's step compiled (`control.arm_law`): the camera chain, the damped least-squares
resolution and the integration of `control.arm`, the joint speed scaling, the joint limits and
the camera's motion, on lanes of episodes.

The arithmetic is that of `control.arm` and `geometry.arm_kinematics` written out per episode,
so the numpy functions stay the reference the tests hold it to (to rounding: the order of the
sums is the loops'); each episode's numbers are the same whatever shares its batch. `arm_step`
(the generic step's) and the fused steps (`control.fused_arm`) both run `lanes_step`: `LANES`
episodes side by side, the lane axis last, every statement a loop over the lanes on rows (1-d
views) that LLVM compiles to SIMD instructions, so the two agree to the bit.

A step's cost is its camera-chain evaluations and Cholesky solves. The undamped step of a
small twist (|ν| ≤ `NU_STEP`, a converging episode's) takes the predictor q + J_c(q)⁺ ν from
the Jacobian the singularity test needs anyway and Newton corrections onto ᴮT_C(q) exp(ν):
4 chains (3 with the Jacobian) and 3 solves for twists of 1e-3 to 5e-2, with the joints'
sines and cosines within the step by angle addition from the C library's at q
(`sin_cos_from`), against 6 chains and 5 solves of one Runge-Kutta step and a Newton
correction, which a damped step or a large twist still takes (`step_one`, one episode at a
time). Measured per lane (B = 8192, one core of the loaded machine, 2026-12-25): the sines
and cosines at q 0.08 us, a chain 0.03-0.04 us, its Jacobian 0.03 us (`jacobian_lanes`,
vectorised; none on the Newton loop's last evaluation), a factor 0.045 us, a solve 0.02 us,
the condition bounds 0.02 us: some 0.6 us a step, against 6 us one episode at a time before.
The singularity test reads bounds on cond² from the factor at q (`cond_bounds`) instead of
singular values.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vsexp.geometry.jit import OPTIONS as _OPTS
from vsexp.geometry.jit import kernel as _compile
from vsexp.geometry.kernels import exp_into, exp_rows, rotation_angle, sin_cos

_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]
_B1 = numba.boolean[::1]
_OP_S = 1e-6  # the interpreter's time per scalar operation (`geometry.kernels._OP_S`)


@numba.njit(**_OPTS)
def chain(links, offset, q, T_f_c, zp, T_b_c, J, jacobian=True):
    """ᴮT_C(q) into T_b_c (4, 4) and, where `jacobian`, the camera Jacobian J_c(q) into J (6, n)
    for one q (n,), T_f_c (4, 4); zp (n, 6) scratch (`control.arm.camera_jacobian`). The
    flange's frame F is kept in scalars (its rows 0-2: LLVM keeps them in registers), and the
    products skip the constant last rows [0, 0, 0, 1] of F and Rz(θ) P (exact: a product by 0
    or 1 adds nothing or itself)."""
    n = q.shape[0]
    P = links[0]
    f00, f01, f02, f03 = P[0, 0], P[0, 1], P[0, 2], P[0, 3]
    f10, f11, f12, f13 = P[1, 0], P[1, 1], P[1, 2], P[1, 3]
    f20, f21, f22, f23 = P[2, 0], P[2, 1], P[2, 2], P[2, 3]
    for i in range(n):
        if jacobian:  # joint i's axis and a point on it
            zp[i, 0], zp[i, 1], zp[i, 2] = f02, f12, f22
            zp[i, 3], zp[i, 4], zp[i, 5] = f03, f13, f23
        th = q[i] + offset[i]
        c_, s_ = math.cos(th), math.sin(th)
        P = links[i + 1]
        # M = Rz(θ) P: rows 0 and 1 turned, row 2 P's own
        m00, m01 = c_ * P[0, 0] - s_ * P[1, 0], c_ * P[0, 1] - s_ * P[1, 1]
        m02, m03 = c_ * P[0, 2] - s_ * P[1, 2], c_ * P[0, 3] - s_ * P[1, 3]
        m10, m11 = s_ * P[0, 0] + c_ * P[1, 0], s_ * P[0, 1] + c_ * P[1, 1]
        m12, m13 = s_ * P[0, 2] + c_ * P[1, 2], s_ * P[0, 3] + c_ * P[1, 3]
        m20, m21, m22, m23 = P[2, 0], P[2, 1], P[2, 2], P[2, 3]
        # F ← F M
        f00, f01, f02, f03 = (f00 * m00 + f01 * m10 + f02 * m20,
                              f00 * m01 + f01 * m11 + f02 * m21,
                              f00 * m02 + f01 * m12 + f02 * m22,
                              f00 * m03 + f01 * m13 + f02 * m23 + f03)
        f10, f11, f12, f13 = (f10 * m00 + f11 * m10 + f12 * m20,
                              f10 * m01 + f11 * m11 + f12 * m21,
                              f10 * m02 + f11 * m12 + f12 * m22,
                              f10 * m03 + f11 * m13 + f12 * m23 + f13)
        f20, f21, f22, f23 = (f20 * m00 + f21 * m10 + f22 * m20,
                              f20 * m01 + f21 * m11 + f22 * m21,
                              f20 * m02 + f21 * m12 + f22 * m22,
                              f20 * m03 + f21 * m13 + f22 * m23 + f23)
    for c in range(4):  # the camera: F T_f_c
        t0, t1, t2, t3 = T_f_c[0, c], T_f_c[1, c], T_f_c[2, c], T_f_c[3, c]
        T_b_c[0, c] = f00 * t0 + f01 * t1 + f02 * t2 + f03 * t3
        T_b_c[1, c] = f10 * t0 + f11 * t1 + f12 * t2 + f13 * t3
        T_b_c[2, c] = f20 * t0 + f21 * t1 + f22 * t2 + f23 * t3
    T_b_c[3, 0] = T_b_c[3, 1] = T_b_c[3, 2] = 0.0
    T_b_c[3, 3] = 1.0
    if not jacobian:
        return
    rx, ry, rz = T_b_c[0, 3] - f03, T_b_c[1, 3] - f13, T_b_c[2, 3] - f23
    r00, r01, r02 = T_b_c[0, 0], T_b_c[0, 1], T_b_c[0, 2]
    r10, r11, r12 = T_b_c[1, 0], T_b_c[1, 1], T_b_c[1, 2]
    r20, r21, r22 = T_b_c[2, 0], T_b_c[2, 1], T_b_c[2, 2]
    for i in range(n):
        zx, zy, zz = zp[i, 0], zp[i, 1], zp[i, 2]
        dx, dy, dz = f03 - zp[i, 3], f13 - zp[i, 4], f23 - zp[i, 5]
        # the flange's velocity z × (p_n - p_i), carried to the camera: v - r × z
        vx = zy * dz - zz * dy - (ry * zz - rz * zy)
        vy = zz * dx - zx * dz - (rz * zx - rx * zz)
        vz = zx * dy - zy * dx - (rx * zy - ry * zx)
        # into the camera frame: Rᵀ
        J[0, i] = r00 * vx + r10 * vy + r20 * vz
        J[1, i] = r01 * vx + r11 * vy + r21 * vz
        J[2, i] = r02 * vx + r12 * vy + r22 * vz
        J[3, i] = r00 * zx + r10 * zy + r20 * zz
        J[4, i] = r01 * zx + r11 * zy + r21 * zz
        J[5, i] = r02 * zx + r12 * zy + r22 * zz


@numba.njit(**_OPTS)
def cholesky(J, lam, A, rd):
    """The Cholesky factor L of J Jᵀ + λ² I (J (6, n)) into A's lower triangle (6, 6) and the
    reciprocals of its diagonal into rd (6,); the product of L's diagonal returned (sqrt det:
    the manipulability where λ = 0), 0 where a pivot is not positive (and that factor NaN)."""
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
        rd[j] = 1.0 / d
        prod *= d
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s * rd[j]
    return prod


@numba.njit(**_OPTS)
def apply(J, A, rd, nu, x, out):
    """q̇ = Jᵀ (L Lᵀ)⁻¹ ν into out (n,) for the Cholesky factor L of J Jᵀ + λ² I in A's lower
    triangle and its diagonal's reciprocals rd (`cholesky`); x (6,) scratch
    (`control.arm.resolve`)."""
    for i in range(6):  # L y = ν, then Lᵀ x = y
        s = nu[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s * rd[i]
    for i in range(5, -1, -1):
        s = x[i]
        for k in range(i + 1, 6):
            s -= A[k, i] * x[k]
        x[i] = s * rd[i]
    for j in range(J.shape[1]):
        s = 0.0
        for i in range(6):
            s += J[i, j] * x[i]
        out[j] = s


@numba.njit(**_OPTS)
def rates(links, offset, q, T_f_c, nu, lam, zp, T, J, A, rd, x, out):
    """q̇ = J_cᵀ (J_c J_cᵀ + λ² I)⁻¹ ν into out (n,) at q (n,) (`control.arm.resolve`)."""
    chain(links, offset, q, T_f_c, zp, T, J)
    cholesky(J, lam, A, rd)
    apply(J, A, rd, nu, x, out)


@numba.njit(**_OPTS)
def cond_bounds(A, rd, Li):
    """Bounds (lo, hi) on cond(J)² = λ_max / λ_min of J Jᵀ from its Cholesky factor L (A's
    lower triangle and rd its diagonal's reciprocals, λ = 0): max diag(J Jᵀ) max diag((J Jᵀ)⁻¹)
    ≤ cond² ≤ tr(J Jᵀ) tr((J Jᵀ)⁻¹) (`control.arm_law.halted`: the exact condition number only
    where they straddle the limit); Li (6, 6) scratch for L⁻¹. NaN where a pivot was not
    positive."""
    for j in range(6):  # L⁻¹, column by column
        Li[j, j] = rd[j]
        for i in range(j + 1, 6):
            s = 0.0
            for k in range(j, i):
                s -= A[i, k] * Li[k, j]
            Li[i, j] = s * rd[i]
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
    unit time (`control.arm.integrate`: undamped, `free_substeps` classical Runge-Kutta steps of
    q̇ = J_c⁺ ν and one Newton correction onto the camera pose ᴮT_C(q) exp(ν); damped,
    λ = damping (B,), `substeps` Runge-Kutta steps), the whole step scaled to the joint step
    limits dq_max (B, n), then held within [lo, hi] (n,) where `clamp` (B,); whether it left
    them (B,); the camera's motion D = ᴮT_C(q)⁻¹ ᴮT_C(q_next) (B, 4, 4). The batch runs in
    groups of `LANES` on the lanes of `lanes_step` (the undamped step of a small twist there
    by a predictor and Newton corrections: see it)."""
    B, n = q.shape
    W = min(B, LANES)
    L = lane_scratch(n, W)
    ql, dql, qnl, Tl, Dl = np.empty((n, W)), np.empty((n, W)), np.empty((n, W)), \
        np.empty((4, 4, W)), np.empty((4, 4, W))
    nul, laml, cll, ml, lol, hil = np.empty((6, W)), np.empty(W), np.empty(W), np.empty(W), \
        np.empty(W), np.empty(W)
    Jl, ovl = np.empty((6, n, W)), np.zeros(W, np.bool_)
    for b0 in range(0, B, W):  # groups of W episodes on the lanes (the last padded by its first)
        w = min(W, B - b0)
        for c in range(W):
            b = b0 + c if c < w else b0
            for i in range(n):
                ql[i, c], dql[i, c] = q[b, i], dq_max[b, i]
            for j in range(6):
                nul[j, c] = nu[b, j]
            for r in range(4):
                for col in range(4):
                    Tl[r, col, c] = T_f_c[b, r, col]
            laml[c], cll[c] = damping[b], 1.0 if clamp[b] else 0.0
        lanes_step(links, offset, lo, hi, substeps, ql, Tl, nul, laml, dql, cll, qnl, Jl, ml,
                   lol, hil, Dl, ovl, L)
        for c in range(w):
            b = b0 + c
            for i in range(n):
                q_next[b, i] = qnl[i, c]
                for j in range(6):
                    J[b, j, i] = Jl[j, i, c]
            for r in range(4):
                for col in range(4):
                    D[b, r, col] = Dl[r, col, c]
            manip[b], cond2[b, 0], cond2[b, 1], over[b] = ml[c], lol[c], hil[c], ovl[c]


@numba.njit(**_OPTS)
def scratch(n):
    """`step_one`'s scratch arrays for an arm of n joints: T0, T1, Tt, E (4, 4), zp (n, 6),
    Jk (6, n), A, Li (6, 6), x, rd, e (6,), k1 .. k4, qc, qs (n,)."""
    return (np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)),
            np.empty((n, 6)), np.empty((6, n)), np.empty((6, 6)), np.empty((6, 6)),
            np.empty(6), np.empty(6), np.empty(6), np.empty(n), np.empty(n), np.empty(n),
            np.empty(n), np.empty(n), np.empty(n))


@numba.njit(**_OPTS)
def step_one(links, offset, qb, T_f_c, nu, lam, dq_max, lo, hi, clamp, substeps, q_next, Jb,
             Db, S):
    """`arm_step` for one episode: q_next (n,), J_c (6, n) and D (4, 4) written, returns
    (whether it left the limits, its manipulability, the bounds on cond²); S its scratch
    (`scratch`)."""
    T0, T1, Tt, E, zp, Jk, A, Li, x, rd, e, k1, k2, k3, k4, qc, qs = S
    n = qb.shape[0]
    chain(links, offset, qb, T_f_c, zp, T0, Jb)
    manip = cholesky(Jb, 0.0, A, rd)
    c_lo, c_hi = cond_bounds(A, rd, Li)
    for i in range(n):
        qc[i] = qb[i]
    undamped = lam == 0.0
    steps = free_substeps(nu) if undamped else substeps
    h = 1.0 / steps
    for j in range(steps):  # Runge-Kutta steps, k1 of the first from the factor at q
        if j == 0:
            if not undamped:
                cholesky(Jb, lam, A, rd)
            apply(Jb, A, rd, nu, x, k1)
        else:
            rates(links, offset, qc, T_f_c, nu, lam, zp, T1, Jk, A, rd, x, k1)
        _rk4(links, offset, qc, T_f_c, nu, lam, h, zp, T1, Jk, A, rd, x, k1, k2, k3, k4, qs)
    if undamped:  # a Newton correction onto the camera pose T0 exp(ν)
        chain(links, offset, qc, T_f_c, zp, T1, Jk)
        exp_into(nu[0], nu[1], nu[2], nu[3], nu[4], nu[5], E)
        for r in range(3):
            for c in range(4):
                Tt[r, c] = T0[r, 0] * E[0, c] + T0[r, 1] * E[1, c] + T0[r, 2] * E[2, c]
            Tt[r, 3] += T0[r, 3]
        _residual(T1, Tt, E, e)
        cholesky(Jk, 0.0, A, rd)
        apply(Jk, A, rd, e, x, k2)
        for i in range(n):
            qc[i] += k2[i]
    worst = 0.0  # the largest |Δq_i| / dq_max_i (NaN-propagating)
    for i in range(n):
        r = abs(qc[i] - qb[i]) / dq_max[i]
        if not worst >= r:
            worst = r
    scale = 1.0 / worst if worst > 1.0 else (1.0 if worst == worst else math.nan)
    out = False
    for i in range(n):
        v = qb[i] + scale * (qc[i] - qb[i])
        if v < lo[i] or v > hi[i]:
            out = True
            if clamp:
                v = lo[i] if v < lo[i] else hi[i]
        q_next[i] = v
    chain(links, offset, q_next, T_f_c, zp, T1, Jk, False)
    for r in range(3):  # D = T0⁻¹ T1, T0 rigid: [R0ᵀ R1, R0ᵀ (p1 - p0)]
        for c in range(3):
            Db[r, c] = T0[0, r] * T1[0, c] + T0[1, r] * T1[1, c] + T0[2, r] * T1[2, c]
        Db[r, 3] = T0[0, r] * (T1[0, 3] - T0[0, 3]) + T0[1, r] * (T1[1, 3] - T0[1, 3]) \
            + T0[2, r] * (T1[2, 3] - T0[2, 3])
    Db[3, 0] = Db[3, 1] = Db[3, 2] = 0.0
    Db[3, 3] = 1.0
    return out, manip, c_lo, c_hi


NU_STEP = 0.05
"""The undamped step's Runge-Kutta steps: one per NU_STEP of the twist's norm |ν| (m and rad
per step; `control.arm.integrate`), at most `MAX_SUBSTEPS`."""
MAX_SUBSTEPS = 64


@numba.njit(**_OPTS)
def free_substeps(nu):
    """The number of Runge-Kutta steps of the undamped step of the twist ν (6,): ⌈|ν| /
    NU_STEP⌉, at least 1 (also for a NaN twist), at most `MAX_SUBSTEPS`."""
    nn = math.sqrt(nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2] + nu[3] * nu[3]
                   + nu[4] * nu[4] + nu[5] * nu[5])
    k = 1
    while k < MAX_SUBSTEPS and k * NU_STEP < nn:  # (False for a NaN twist)
        k += 1
    return k


@numba.njit(**_OPTS)
def _rk4(links, offset, qc, T_f_c, nu, lam, h, zp, T, J, A, rd, x, k1, k2, k3, k4, qs):
    """One classical Runge-Kutta step of length h of q̇ = J_c⁺_λ ν, in place on qc (n,), k1
    the rates at qc (`control.arm.flow`)."""
    n = qc.shape[0]
    for i in range(n):
        qs[i] = qc[i] + 0.5 * h * k1[i]
    rates(links, offset, qs, T_f_c, nu, lam, zp, T, J, A, rd, x, k2)
    for i in range(n):
        qs[i] = qc[i] + 0.5 * h * k2[i]
    rates(links, offset, qs, T_f_c, nu, lam, zp, T, J, A, rd, x, k3)
    for i in range(n):
        qs[i] = qc[i] + h * k3[i]
    rates(links, offset, qs, T_f_c, nu, lam, zp, T, J, A, rd, x, k4)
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


# --- the arm's step on lanes of episodes (the lane axis last): the undamped step of a small
# twist by a predictor and Newton corrections, the joints' sines and cosines by angle addition

LANES = 64
"""Episodes stepped side by side by `lanes_step` (every statement a loop over the lanes, which
LLVM compiles to SIMD instructions); `arm_step` runs its batch in groups of as many."""
NEWTON_TOL = 1e-13
"""The fast step's Newton corrections stop once the camera's remaining motion against
ᴮT_C(q) exp(ν) (`_residual`, its largest component, m and rad) is at most this."""
NEWTON_MAX = 3
"""The fast step's largest number of Newton corrections (3 bring a twist of `NU_STEP` from
the predictor's some 1e-2 to the rounding floor, some 4e-16)."""
DELTA_MAX = 0.25
"""Joint increments (rad) within a step up to this get their sine and cosine by the series of
`small_sin_cos` and angle addition; larger ones by the C library's."""
_S3, _S5, _S7, _S9, _S11, _S13, _S15 = (
    (-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, 8))
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16 = (
    (-1.0) ** k / math.factorial(2 * k) for k in range(1, 9))


@numba.njit(inline="always", **_OPTS)
def small_sin_cos(d):
    """sin d and cos d for |d| ≤ `DELTA_MAX` by their Taylor series through d¹⁵ and d¹⁶ (Horner;
    the first term left out is below 1e-24 there: exact to rounding)."""
    x = d * d
    s = d + d * x * (_S3 + x * (_S5 + x * (_S7 + x * (_S9 + x * (_S11 + x * (_S13
                                                                          + x * _S15))))))
    c = 1.0 + x * (_C2 + x * (_C4 + x * (_C6 + x * (_C8 + x * (_C10 + x * (_C12 + x * (
        _C14 + x * _C16)))))))
    return s, c


@numba.njit(**_OPTS)
def sin_cos_lanes(q, offset, C, S):
    """C, S (n, W) = cos and sin of q (n, W) + offset (n,), the C library's."""
    n, W = q.shape
    for i in range(n):
        for c in range(W):
            th = q[i, c] + offset[i]
            C[i, c], S[i, c] = math.cos(th), math.sin(th)


@numba.njit(**_OPTS)
def sin_cos_from(C0, S0, q0, q, offset, C, S):
    """C, S (n, W) of the joints q (n, W) from those at q0 (C0, S0): cos(θ0 + δ) =
    cos θ0 cos δ - sin θ0 sin δ and sin(θ0 + δ) = sin θ0 cos δ + cos θ0 sin δ, δ = q - q0,
    with `small_sin_cos`; the C library's of q + offset where |δ| > `DELTA_MAX` (or NaN).
    (Each lane loop reads rows, 1-d views, so that LLVM vectorises it.)"""
    n, W = q.shape
    far = 0
    for i in range(n):
        c0, s0, q0i, qi, ci, si = C0[i], S0[i], q0[i], q[i], C[i], S[i]
        for c in range(W):
            d = qi[c] - q0i[c]
            sd, cd = small_sin_cos(d)
            ci[c] = c0[c] * cd - s0[c] * sd
            si[c] = s0[c] * cd + c0[c] * sd
        for c in range(W):
            far += 0 if abs(qi[c] - q0i[c]) <= DELTA_MAX else 1
    if far:
        for i in range(n):
            for c in range(W):
                if not abs(q[i, c] - q0[i, c]) <= DELTA_MAX:
                    th = q[i, c] + offset[i]
                    C[i, c], S[i, c] = math.cos(th), math.sin(th)


@numba.njit(**_OPTS)
def chain_lanes(links, C, S, T_f_c, F, Z, T, J, jacobian, axes=False):
    """`chain` on W lanes: ᴮT_C into T (4, 4, W) and, where `jacobian`, J_c into J (6, n, W),
    from the joints' cosines and sines C, S (n, W) (`sin_cos_lanes`, `sin_cos_from`) and
    T_f_c (4, 4, W); F (12, W) (the flange frame's rows 0-2) and Z (n, 6, W) scratch, Z
    written also where `axes` (for `jacobian_lanes` later, if a Newton correction needs it). The
    same operations as `chain`, lane by lane (on rows, 1-d views: vectorised)."""
    n, W = C.shape
    P = links[0]
    F0, F1, F2, F3, F4, F5, F6, F7, F8, F9, F10, F11 = (F[0], F[1], F[2], F[3], F[4], F[5],
                                                        F[6], F[7], F[8], F[9], F[10], F[11])
    for r in range(3):
        for col in range(4):
            Fr = F[4 * r + col]
            for c in range(W):
                Fr[c] = P[r, col]
    for i in range(n):
        if jacobian or axes:
            z0, z1, z2, z3, z4, z5 = Z[i, 0], Z[i, 1], Z[i, 2], Z[i, 3], Z[i, 4], Z[i, 5]
            for c in range(W):
                z0[c], z1[c], z2[c] = F2[c], F6[c], F10[c]
                z3[c], z4[c], z5[c] = F3[c], F7[c], F11[c]
        P = links[i + 1]
        p00, p01, p02, p03 = P[0, 0], P[0, 1], P[0, 2], P[0, 3]
        p10, p11, p12, p13 = P[1, 0], P[1, 1], P[1, 2], P[1, 3]
        m20, m21, m22, m23 = P[2, 0], P[2, 1], P[2, 2], P[2, 3]
        Ci, Si = C[i], S[i]
        for c in range(W):
            c_, s_ = Ci[c], Si[c]
            m00, m01 = c_ * p00 - s_ * p10, c_ * p01 - s_ * p11
            m02, m03 = c_ * p02 - s_ * p12, c_ * p03 - s_ * p13
            m10, m11 = s_ * p00 + c_ * p10, s_ * p01 + c_ * p11
            m12, m13 = s_ * p02 + c_ * p12, s_ * p03 + c_ * p13
            f0, f1, f2, f3 = F0[c], F1[c], F2[c], F3[c]
            F0[c] = f0 * m00 + f1 * m10 + f2 * m20
            F1[c] = f0 * m01 + f1 * m11 + f2 * m21
            F2[c] = f0 * m02 + f1 * m12 + f2 * m22
            F3[c] = f0 * m03 + f1 * m13 + f2 * m23 + f3
            f0, f1, f2, f3 = F4[c], F5[c], F6[c], F7[c]
            F4[c] = f0 * m00 + f1 * m10 + f2 * m20
            F5[c] = f0 * m01 + f1 * m11 + f2 * m21
            F6[c] = f0 * m02 + f1 * m12 + f2 * m22
            F7[c] = f0 * m03 + f1 * m13 + f2 * m23 + f3
            f0, f1, f2, f3 = F8[c], F9[c], F10[c], F11[c]
            F8[c] = f0 * m00 + f1 * m10 + f2 * m20
            F9[c] = f0 * m01 + f1 * m11 + f2 * m21
            F10[c] = f0 * m02 + f1 * m12 + f2 * m22
            F11[c] = f0 * m03 + f1 * m13 + f2 * m23 + f3
    for col in range(4):  # the camera: F T_f_c
        t0, t1, t2, t3 = T_f_c[0, col], T_f_c[1, col], T_f_c[2, col], T_f_c[3, col]
        o0, o1, o2 = T[0, col], T[1, col], T[2, col]
        for c in range(W):
            a0, a1, a2, a3 = t0[c], t1[c], t2[c], t3[c]
            o0[c] = F0[c] * a0 + F1[c] * a1 + F2[c] * a2 + F3[c] * a3
            o1[c] = F4[c] * a0 + F5[c] * a1 + F6[c] * a2 + F7[c] * a3
            o2[c] = F8[c] * a0 + F9[c] * a1 + F10[c] * a2 + F11[c] * a3
    for col in range(4):
        o = T[3, col]
        for c in range(W):
            o[c] = 1.0 if col == 3 else 0.0
    if jacobian:
        jacobian_lanes(F, Z, T, J)


@numba.njit(**_OPTS)
def jacobian_lanes(F, Z, T, J):
    """`chain_lanes`' Jacobian J_c (6, n, W) from what its chain left: the flange frame F
    (12, W), the joints' axes and points Z (n, 6, W) and the camera pose T (4, 4, W) (so a
    chain evaluated without it, its Z kept, gets it later only where it is needed). `chain`'s
    operations, one output row per lane loop: a loop storing one row and loading at most 8
    others is one LLVM vectorises (its runtime overlap checks within LLVM's default limit of
    8; the six rows in one loop were not vectorised, 'too many memory checks needed')."""
    n, W = Z.shape[0], Z.shape[2]
    V = np.empty((3, W))
    vx_, vy_, vz_ = V[0], V[1], V[2]
    F3, F7, F11 = F[3], F[7], F[11]
    r00, r01, r02, px = T[0, 0], T[0, 1], T[0, 2], T[0, 3]
    r10, r11, r12, py = T[1, 0], T[1, 1], T[1, 2], T[1, 3]
    r20, r21, r22, pz = T[2, 0], T[2, 1], T[2, 2], T[2, 3]
    for i in range(n):
        z0, z1, z2, z3, z4, z5 = Z[i, 0], Z[i, 1], Z[i, 2], Z[i, 3], Z[i, 4], Z[i, 5]
        j0, j1, j2, j3, j4, j5 = J[0, i], J[1, i], J[2, i], J[3, i], J[4, i], J[5, i]
        # the flange's velocity z × (p_n - p_i), carried to the camera: v - r × z
        for c in range(W):
            zy, zz, f13, f23 = z1[c], z2[c], F7[c], F11[c]
            vx_[c] = zy * (f23 - z5[c]) - zz * (f13 - z4[c]) \
                - ((py[c] - f13) * zz - (pz[c] - f23) * zy)
        for c in range(W):
            zx, zz, f03, f23 = z0[c], z2[c], F3[c], F11[c]
            vy_[c] = zz * (f03 - z3[c]) - zx * (f23 - z5[c]) \
                - ((pz[c] - f23) * zx - (px[c] - f03) * zz)
        for c in range(W):
            zx, zy, f03, f13 = z0[c], z1[c], F3[c], F7[c]
            vz_[c] = zx * (f13 - z4[c]) - zy * (f03 - z3[c]) \
                - ((px[c] - f03) * zy - (py[c] - f13) * zx)
        # into the camera frame: Rᵀ
        for c in range(W):
            j0[c] = r00[c] * vx_[c] + r10[c] * vy_[c] + r20[c] * vz_[c]
        for c in range(W):
            j1[c] = r01[c] * vx_[c] + r11[c] * vy_[c] + r21[c] * vz_[c]
        for c in range(W):
            j2[c] = r02[c] * vx_[c] + r12[c] * vy_[c] + r22[c] * vz_[c]
        for c in range(W):
            j3[c] = r00[c] * z0[c] + r10[c] * z1[c] + r20[c] * z2[c]
        for c in range(W):
            j4[c] = r01[c] * z0[c] + r11[c] * z1[c] + r21[c] * z2[c]
        for c in range(W):
            j5[c] = r02[c] * z0[c] + r12[c] * z1[c] + r22[c] * z2[c]


@numba.njit(**_OPTS)
def cholesky_lanes(J, A, rd, prod, t):
    """`cholesky` (λ = 0) on W lanes: J (6, n, W), the factor into A (6, 6, W), the diagonal's
    reciprocals into rd (6, W), the product of the diagonal (NaN where a pivot is not
    positive) into prod (W); t (W) scratch (unused)."""
    n, W = J.shape[1], J.shape[2]
    for r in range(6):
        for col in range(r + 1):
            a = A[r, col]
            for c in range(W):
                a[c] = 0.0
            for k in range(n):
                x, y = J[r, k], J[col, k]
                for c in range(W):
                    a[c] += x[c] * y[c]
    for c in range(W):
        prod[c] = 1.0
    for j in range(6):
        ajj, rdj = A[j, j], rd[j]
        for k in range(j):
            a = A[j, k]
            for c in range(W):
                ajj[c] -= a[c] * a[c]
        for c in range(W):
            d = ajj[c]
            p = prod[c] if d > 0.0 else 0.0
            d = math.sqrt(d if d > 0.0 else math.nan)
            ajj[c] = d
            rdj[c] = 1.0 / d
            prod[c] = p * d
        for i in range(j + 1, 6):
            aij = A[i, j]
            for k in range(j):
                x, y = A[i, k], A[j, k]
                for c in range(W):
                    aij[c] -= x[c] * y[c]
            for c in range(W):
                aij[c] = aij[c] * rdj[c]


@numba.njit(**_OPTS)
def apply_lanes(J, A, rd, nu, x, out):
    """`apply` on W lanes: q̇ = Jᵀ (L Lᵀ)⁻¹ ν into out (n, W) for ν (6, W); x (6, W) scratch."""
    n, W = J.shape[1], J.shape[2]
    for i in range(6):
        xi, ni, ri = x[i], nu[i], rd[i]
        for c in range(W):
            xi[c] = ni[c]
        for k in range(i):
            a, xk = A[i, k], x[k]
            for c in range(W):
                xi[c] -= a[c] * xk[c]
        for c in range(W):
            xi[c] = xi[c] * ri[c]
    for i in range(5, -1, -1):
        xi, ri = x[i], rd[i]
        for k in range(i + 1, 6):
            a, xk = A[k, i], x[k]
            for c in range(W):
                xi[c] -= a[c] * xk[c]
        for c in range(W):
            xi[c] = xi[c] * ri[c]
    for j in range(n):
        o = out[j]
        for c in range(W):
            o[c] = 0.0
        for i in range(6):
            a, xi = J[i, j], x[i]
            for c in range(W):
                o[c] += a[c] * xi[c]


@numba.njit(**_OPTS)
def cond_bounds_lanes(A, rd, Li, lo, hi, U):
    """`cond_bounds` on W lanes into lo, hi (W); Li (6, 6, W), U (6, W) scratch."""
    W = A.shape[2]
    for j in range(6):
        lj, rj = Li[j, j], rd[j]
        for c in range(W):
            lj[c] = rj[c]
        for i in range(j + 1, 6):
            lij, ri = Li[i, j], rd[i]
            for c in range(W):
                lij[c] = 0.0
            for k in range(j, i):
                a, lk = A[i, k], Li[k, j]
                for c in range(W):
                    lij[c] -= a[c] * lk[c]
            for c in range(W):
                lij[c] = lij[c] * ri[c]
    tr, tri, dmax, dimax, d, di = U[0], U[1], U[2], U[3], U[4], U[5]
    for c in range(W):
        tr[c], tri[c], dmax[c], dimax[c] = 0.0, 0.0, 0.0, 0.0
    for i in range(6):
        for c in range(W):
            d[c], di[c] = 0.0, 0.0
        for k in range(i + 1):
            a = A[i, k]
            for c in range(W):
                d[c] += a[c] * a[c]
        for k in range(i, 6):
            a = Li[k, i]
            for c in range(W):
                di[c] += a[c] * a[c]
        for c in range(W):
            tr[c] += d[c]
            tri[c] += di[c]
            dmax[c] = d[c] if d[c] > dmax[c] else dmax[c]
            dimax[c] = di[c] if di[c] > dimax[c] else dimax[c]
    for c in range(W):
        lo[c], hi[c] = dmax[c] * dimax[c], tr[c] * tri[c]


@numba.njit(**_OPTS)
def lane_scratch(n, W):
    """`lanes_step`'s scratch for W lanes of an arm of n joints."""
    return (np.empty((n, W)), np.empty((n, W)), np.empty((n, W)), np.empty((n, W)),
            np.empty((12, W)), np.empty((n, 6, W)), np.empty((4, 4, W)), np.empty((4, 4, W)),
            np.empty((4, 4, W)), np.empty((6, n, W)), np.empty((6, 6, W)),
            np.empty((6, 6, W)), np.empty((6, W)), np.empty((6, W)), np.empty((6, W)),
            np.empty((n, W)), np.empty((n, W)), np.empty(W), np.empty(W), np.empty(W),
            np.empty(W), np.zeros(W, np.bool_), np.zeros(W, np.bool_), np.empty((6, W)),
            scratch(n), np.empty(n), np.empty(n), np.empty((4, 4)), np.empty(6), np.empty(n),
            np.empty((6, n)), np.empty((4, 4)))


@numba.njit(**_OPTS)
def lanes_step(links, offset, lo, hi, substeps, q, T_f_c, nu, damping, dq_max, clamp,
               q_next, J, manip, c_lo, c_hi, D, over, L):
    """`arm_step` on W lanes (the lane axis last: q, dq_max, q_next (n, W), T_f_c, D (4, 4, W),
    nu (6, W), damping, clamp (as 0 or 1), manip, c_lo, c_hi, over (W), J (6, n, W)); L its
    scratch (`lane_scratch`).

    A lane whose step is undamped and its twist small (`free_substeps` 1: |ν| ≤ `NU_STEP`)
    takes the fast step: the camera chain and J_c at q, the predictor q₁ = q + J_c(q)⁺ ν (the
    Jacobian the singularity test needs anyway), then Newton corrections q ← q + J_c(q)⁺ e
    onto the camera pose ᴮT_C(q) exp(ν) until e (`_residual`) is at most `NEWTON_TOL` (at most
    `NEWTON_MAX`); the joints' sines and cosines within the step by angle addition from those
    at q (`sin_cos_from`). The camera then ends at exp(ν) to the tolerance; the six-joint
    Puma's joints are the exact flow's to that error, the redundant Panda's differ from the
    flow's by its self-motion (the joint motion that keeps the camera still), O(|ν|²):
    `tests/test_arm_loop.py`. Every other lane takes `step_one` (Runge-Kutta steps)."""
    (C0, S0, C, S, F, Z, T0, T1, Tt, J1, A, Li, rd, x, e, k, qc, t, t2, sn, cs, active,
     moved, U, S1, qb, qnb, Tfb, nub, dqb, Jb, Db) = L
    n, W = q.shape
    sin_cos_lanes(q, offset, C0, S0)
    chain_lanes(links, C0, S0, T_f_c, F, Z, T0, J, True)
    cholesky_lanes(J, A, rd, manip, t)
    cond_bounds_lanes(A, rd, Li, c_lo, c_hi, U)
    apply_lanes(J, A, rd, nu, x, k)
    for c in range(W):  # the target ᴮT_C(q) exp(ν) (`exp_into`'s sine and cosine)
        sn[c], cs[c] = sin_cos(rotation_angle(nu[3, c], nu[4, c], nu[5, c]))
        active[c] = damping[c] == 0.0 and free_substeps(nu[:, c]) == 1
    for c in range(W):
        e00, e01, e02, e03, e10, e11, e12, e13, e20, e21, e22, e23 = exp_rows(
            nu[0, c], nu[1, c], nu[2, c], nu[3, c], nu[4, c], nu[5, c], sn[c], cs[c])
        for r in range(3):
            a0, a1, a2 = T0[r, 0, c], T0[r, 1, c], T0[r, 2, c]
            Tt[r, 0, c] = a0 * e00 + a1 * e10 + a2 * e20
            Tt[r, 1, c] = a0 * e01 + a1 * e11 + a2 * e21
            Tt[r, 2, c] = a0 * e02 + a1 * e12 + a2 * e22
            Tt[r, 3, c] = a0 * e03 + a1 * e13 + a2 * e23 + T0[r, 3, c]
    for i in range(n):
        for c in range(W):
            qc[i, c] = q[i, c] + k[i, c]
    for it in range(NEWTON_MAX + 1):
        sin_cos_from(C0, S0, q, qc, offset, C, S)
        chain_lanes(links, C, S, T_f_c, F, Z, T1, J1, False, True)
        go = False
        for c in range(W):
            _residual_lane(T1, Tt, e, c)
            en = 0.0
            for j in range(6):
                a = abs(e[j, c])
                en = a if not en >= a else en
            act = active[c] and en > NEWTON_TOL and it < NEWTON_MAX
            active[c] = act
            go = go or act
        if not go:
            break
        jacobian_lanes(F, Z, T1, J1)  # only where a correction follows
        cholesky_lanes(J1, A, rd, t2, t)
        apply_lanes(J1, A, rd, e, x, k)
        for i in range(n):
            for c in range(W):
                qc[i, c] = qc[i, c] + k[i, c] if active[c] else qc[i, c]
    # the joint speed limits scale the whole step, the joint limits stop or clamp it
    off = False
    for c in range(W):
        worst = 0.0
        for i in range(n):
            r = abs(qc[i, c] - q[i, c]) / dq_max[i, c]
            if not worst >= r:
                worst = r
        scale = 1.0 / worst if worst > 1.0 else (1.0 if worst == worst else math.nan)
        out, moved[c] = False, scale != 1.0
        for i in range(n):
            v = qc[i, c] if scale == 1.0 else q[i, c] + scale * (qc[i, c] - q[i, c])
            if v < lo[i] or v > hi[i]:
                out = True
                if clamp[c] != 0.0:
                    v = lo[i] if v < lo[i] else hi[i]
                    moved[c] = True
            q_next[i, c] = v
        over[c] = out
        off = off or moved[c]
    if off:  # the camera where the joints were moved off qc: the chain at q_next
        sin_cos_from(C0, S0, q, q_next, offset, C, S)
        chain_lanes(links, C, S, T_f_c, F, Z, Tt, J1, False)
        for c in range(W):
            if moved[c]:
                for r in range(3):
                    for col in range(4):
                        T1[r, col, c] = Tt[r, col, c]
    for c in range(W):  # D = T0⁻¹ T1, T0 rigid: [R0ᵀ R1, R0ᵀ (p1 - p0)]
        for r in range(3):
            for col in range(3):
                D[r, col, c] = T0[0, r, c] * T1[0, col, c] + T0[1, r, c] * T1[1, col, c] \
                    + T0[2, r, c] * T1[2, col, c]
            D[r, 3, c] = T0[0, r, c] * (T1[0, 3, c] - T0[0, 3, c]) \
                + T0[1, r, c] * (T1[1, 3, c] - T0[1, 3, c]) \
                + T0[2, r, c] * (T1[2, 3, c] - T0[2, 3, c])
        D[3, 0, c], D[3, 1, c], D[3, 2, c], D[3, 3, c] = 0.0, 0.0, 0.0, 1.0
    for c in range(W):  # the other lanes: the Runge-Kutta step, one episode at a time
        if damping[c] == 0.0 and free_substeps(nu[:, c]) == 1:
            continue
        for i in range(n):
            qb[i], dqb[i] = q[i, c], dq_max[i, c]
        for j in range(6):
            nub[j] = nu[j, c]
        for r in range(4):
            for col in range(4):
                Tfb[r, col] = T_f_c[r, col, c]
        over[c], manip[c], c_lo[c], c_hi[c] = step_one(
            links, offset, qb, Tfb, nub, damping[c], dqb, lo, hi, clamp[c] != 0.0, substeps,
            qnb, Jb, Db, S1)
        for i in range(n):
            q_next[i, c] = qnb[i]
            for j in range(6):
                J[j, i, c] = Jb[j, i]
        for r in range(4):
            for col in range(4):
                D[r, col, c] = Db[r, col]


@numba.njit(inline="always", **_OPTS)
def _residual_lane(T1, Tt, e, c):
    """`_residual` of lane c of T1, Tt (4, 4, W) into e[:, c]."""
    for r in range(3):
        e[r, c] = T1[0, r, c] * (Tt[0, 3, c] - T1[0, 3, c]) \
            + T1[1, r, c] * (Tt[1, 3, c] - T1[1, 3, c]) + T1[2, r, c] * (Tt[2, 3, c] - T1[2, 3, c])
    m21 = T1[0, 2, c] * Tt[0, 1, c] + T1[1, 2, c] * Tt[1, 1, c] + T1[2, 2, c] * Tt[2, 1, c]
    m12 = T1[0, 1, c] * Tt[0, 2, c] + T1[1, 1, c] * Tt[1, 2, c] + T1[2, 1, c] * Tt[2, 2, c]
    m02 = T1[0, 0, c] * Tt[0, 2, c] + T1[1, 0, c] * Tt[1, 2, c] + T1[2, 0, c] * Tt[2, 2, c]
    m20 = T1[0, 2, c] * Tt[0, 0, c] + T1[1, 2, c] * Tt[1, 0, c] + T1[2, 2, c] * Tt[2, 0, c]
    m10 = T1[0, 1, c] * Tt[0, 0, c] + T1[1, 1, c] * Tt[1, 0, c] + T1[2, 1, c] * Tt[2, 0, c]
    m01 = T1[0, 0, c] * Tt[0, 1, c] + T1[1, 0, c] * Tt[1, 1, c] + T1[2, 0, c] * Tt[2, 1, c]
    e[3, c] = 0.5 * (m21 - m12)
    e[4, c] = 0.5 * (m02 - m20)
    e[5, c] = 0.5 * (m10 - m01)


def _camera_chain_s(links, offset, q, T_f_c, T, J, jacobian) -> float:
    return _OP_S * q.shape[1] * (400 * q.shape[0] + 200)


@_compile(numba.void(_A3, _A1, _A2, _A3, _A3, _A3, numba.boolean), compile_s=3,
          interpreted_s=_camera_chain_s)
def camera_chain(links, offset, q, T_f_c, T, J, jacobian):
    """ᴮT_C into T (4, 4, B) and, where `jacobian`, J_c into J (6, n, B) of the joints q (n, B)
    and T_f_c (4, 4, B), the episode axis last (B lanes of `chain_lanes`): the inverse
    kinematics' chain (`control.arm.solve`)."""
    n, B = q.shape
    C, S, F, Z = np.empty((n, B)), np.empty((n, B)), np.empty((12, B)), np.empty((n, 6, B))
    sin_cos_lanes(q, offset, C, S)
    chain_lanes(links, C, S, T_f_c, F, Z, T, J, jacobian)
