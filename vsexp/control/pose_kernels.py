"""Compiled kernels for PBVS's hot path: pose tracking and the fractional move (numba).

Per servo step, PBVS refines each episode's pose estimate by Gauss–Newton on the reprojection
error and converts the remaining motion to twists; in numpy that is dozens of passes over the
batch and scipy's rotation conversions. Here each episode runs its whole sequence in one go,
its few numbers in cache, the episode axis first (B, ...). The arithmetic is that of the numpy
formulas they replace (`se3.exp`, `se3.log`, `se3.interp`, `se3.rotvec`, `camera.point_jacobian`,
`linalg.pinv_apply`), in a fixed order for every episode, so an episode's result never depends
on the batch it runs in. The numpy ones serve the batched API and the generic step; the compiled
SE(3) exponential and point Jacobian are the shared primitives of `vsexp.geometry.kernels`
(`exp_into`, `point_rows`), the kernels' cache keyed by every kernel source file
(`vsexp.geometry.jit`). `tests/test_pbvs_kernels.py` pins them to the numpy code within 1e-12. They
follow the conventions of `vsexp.geometry.kernels` (one signature each, interpreted until a call
pays for compiling, `vsexp.geometry.jit`; cached on disk, nogil, no fast-math).
"""

from __future__ import annotations

import numba
import numpy as np

from vsexp.geometry.kernels import (
    _OP_S,
    _OPTS,
    SMALL_ANGLE,
    _compile,
    exp_into,
    point_rows,
    rotation_coefficients,
    sin_cos,
)

_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]


@numba.njit(**_OPTS)
def _rotvec(R, w):
    """w (3,) = the rotation vector of R (3, 3+) (angle in [0, π]), NaN where R is not finite.

    scipy's `Rotation.from_matrix(R).as_rotvec()` for an orthogonal R (scipy orthogonalises
    first only where R Rᵀ is off the identity by more than 1e-12): Markley's quaternion from
    the largest of the diagonal and the trace, normalised, sign made canonical, then the angle
    2·atan2(|q_xyz|, q_w) with its series below 1e-3.
    """
    for i in range(3):
        for j in range(3):
            if not np.isfinite(R[i, j]):
                w[0], w[1], w[2] = np.nan, np.nan, np.nan
                return
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    k, best = 0, R[0, 0]  # argmax over (R00, R11, R22, trace): the first of equals
    if R[1, 1] > best:
        k, best = 1, R[1, 1]
    if R[2, 2] > best:
        k, best = 2, R[2, 2]
    if tr > best:
        k = 3
    if k == 0:
        x, y, z, s = 1 - tr + 2 * R[0, 0], R[1, 0] + R[0, 1], R[2, 0] + R[0, 2], \
            R[2, 1] - R[1, 2]
    elif k == 1:
        x, y, z, s = R[1, 0] + R[0, 1], 1 - tr + 2 * R[1, 1], R[2, 1] + R[1, 2], \
            R[0, 2] - R[2, 0]
    elif k == 2:
        x, y, z, s = R[2, 0] + R[0, 2], R[2, 1] + R[1, 2], 1 - tr + 2 * R[2, 2], \
            R[1, 0] - R[0, 1]
    else:
        x, y, z, s = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], 1 + tr
    n = np.sqrt(x * x + y * y + z * z + s * s)
    x, y, z, s = x / n, y / n, z / n, s / n
    if s < 0 or (s == 0 and (x < 0 or (x == 0 and (y < 0 or (y == 0 and z < 0))))):
        x, y, z, s = -x, -y, -z, -s
    angle = 2 * np.arctan2(np.sqrt(x * x + y * y + z * z), s)
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 2 + a2 / 12 + 7 * a2 * a2 / 2880
    else:
        scale = angle / np.sin(angle / 2.0)
    w[0], w[1], w[2] = scale * x, scale * y, scale * z


@numba.njit(**_OPTS)
def _log(T, w, out):
    """out (6,) = the SE(3) logarithm (v, ω) of T (3, 4) whose rotation vector w is known
    (`se3.log`): v = V⁻¹ t, V⁻¹ = I - K/2 + d K², K = [ω]×."""
    wx, wy, wz = w[0], w[1], w[2]
    th = np.sqrt(wx * wx + wy * wy + wz * wz)
    s, c = sin_cos(th)
    a, b, _ = rotation_coefficients(th, s, c)
    d = 1 / 12 + th * th / 720 if th < SMALL_ANGLE else (1 - a / (2 * b)) / (th * th)
    # K² = w wᵀ - |w|² I, entry by entry
    xx, yy, zz, xy, xz, yz = wx * wx, wy * wy, wz * wz, wx * wy, wx * wz, wy * wz
    t0, t1, t2 = T[0, 3], T[1, 3], T[2, 3]
    out[0] = (1.0 + d * (-yy - zz)) * t0 + (0.5 * wz + d * xy) * t1 + (-0.5 * wy + d * xz) * t2
    out[1] = (-0.5 * wz + d * xy) * t0 + (1.0 + d * (-xx - zz)) * t1 + (0.5 * wx + d * yz) * t2
    out[2] = (0.5 * wy + d * xz) * t0 + (-0.5 * wx + d * yz) * t1 + (1.0 + d * (-xx - yy)) * t2
    out[3], out[4], out[5] = wx, wy, wz


@numba.njit(**_OPTS)
def _reproject(T, P_g, uv, fp, u0, v0, P_c, uv_hat):
    """The goal points in the estimated camera frame T (4, 4) (P_c (N, 3)), their projections
    (uv_hat (N, 2)), and the reprojection RMS over the 2N coordinates (NaN where a point is not
    in front of the camera)."""
    N = P_g.shape[0]
    sq, front = 0.0, True
    for n in range(N):
        for j in range(3):
            P_c[n, j] = P_g[n, 0] * T[j, 0] + P_g[n, 1] * T[j, 1] + P_g[n, 2] * T[j, 2] + T[j, 3]
        Z = P_c[n, 2]
        uv_hat[n, 0] = P_c[n, 0] / Z * fp + u0
        uv_hat[n, 1] = P_c[n, 1] / Z * fp + v0
        front &= Z > 0
        du, dv = uv[n, 0] - uv_hat[n, 0], uv[n, 1] - uv_hat[n, 1]
        sq += du * du
        sq += dv * dv
    return np.sqrt(sq / (2 * N)) if front else np.nan


@numba.njit(inline="always", **_OPTS)
def _add_row(G, r, k, ak, a2, a3, a4, a5, e):
    """G += aᵀa (lower triangle) and r += aᵀe for one row a of the point Jacobian (Eq. 15.6):
    of its translation entries, the u row has only a0 and the v row only a1 (k = 0 or 1, the
    value ak), so the products of the other one, zero, are skipped."""
    G[k, k] += ak * ak
    G[2, k] += a2 * ak
    G[3, k] += a3 * ak
    G[4, k] += a4 * ak
    G[5, k] += a5 * ak
    r[k] += ak * e
    G[2, 2] += a2 * a2
    G[3, 2] += a3 * a2
    G[3, 3] += a3 * a3
    G[4, 2] += a4 * a2
    G[4, 3] += a4 * a3
    G[4, 4] += a4 * a4
    G[5, 2] += a5 * a2
    G[5, 3] += a5 * a3
    G[5, 4] += a5 * a4
    G[5, 5] += a5 * a5
    r[2] += a2 * e
    r[3] += a3 * e
    r[4] += a4 * e
    r[5] += a5 * e


@numba.njit(**_OPTS)
def _gauss_newton_step(P_c, uv_hat, uv, fp, u0, v0, G, r):
    """The step δ (r (6,)) that moves the camera to reduce the reprojection error: the normal
    equations (JᵀJ) δ = Jᵀ e of the point Jacobian J (Eq. 15.6) and e = uv - uv_hat, summed
    row by row (u1, v1, u2, ...) and solved by LDLᵀ with the arithmetic of
    `kernels.solve_normal` (NaN where singular)."""
    N = P_c.shape[0]
    G[:, :] = 0.0
    r[:] = 0.0
    for n in range(N):
        a0, _, a2, a3, a4, a5, _, b1, b2, b3, b4, b5 = point_rows(
            uv_hat[n, 0] - u0, uv_hat[n, 1] - v0, 1.0 / P_c[n, 2], fp)
        _add_row(G, r, 0, a0, a2, a3, a4, a5, uv[n, 0] - uv_hat[n, 0])
        _add_row(G, r, 1, b1, b2, b3, b4, b5, uv[n, 1] - uv_hat[n, 1])
    for j in range(6):
        d = G[j, j]
        for q in range(j):
            d -= G[j, q] * G[j, q] * G[q, q]
        if not d > 0.0:
            d = np.nan
        G[j, j] = d
        for i in range(j + 1, 6):
            g = G[i, j]
            for q in range(j):
                g -= G[i, q] * G[q, q] * G[j, q]
            G[i, j] = g / d
    for i in range(6):
        for q in range(i):
            r[i] -= G[i, q] * r[q]
    for i in range(6):
        r[i] /= G[i, i]
    for i in range(5, -1, -1):
        for q in range(i + 1, 6):
            r[i] -= G[q, i] * r[q]


@_compile(numba.void(_A3, _A3, _A3, _A1, _A1, _A1, numba.int64, _A3, _A1), compile_s=4,
          interpreted_s=lambda T, P_g, uv, f, u0, v0, iters, out, rms:
          _OP_S * 80 * P_g.shape[0] * P_g.shape[1] * (iters + 1))
def refine_poses(T_c_g, P_g, uv, fpix, u0, v0, iters, out, rms):
    """`iters` Gauss–Newton steps on the reprojection error from the estimates T_c_g (B, 4, 4)
    of the goal points P_g (B, N, 3) seen at uv (B, N, 2) through pinhole cameras (fpix, u0, v0
    (B,)): the refined estimates into out (B, 4, 4), their reprojection RMS into rms (B,).

    Each step solves the normal equations of the point Jacobian for the camera motion δ and maps
    the estimate to exp(-δ) T_c_g (see `pbvs.refine_pose`). N ≥ 3 (JᵀJ is 6 × 6 of rank 6).
    """
    B, N, _ = P_g.shape
    P_c, uv_hat = np.empty((N, 3)), np.empty((N, 2))
    T, D = np.empty((4, 4)), np.empty((3, 4))
    G, r = np.empty((6, 6)), np.empty(6)
    for b in range(B):
        fp, cu, cv = fpix[b], u0[b], v0[b]
        T[:, :] = T_c_g[b]
        res = _reproject(T, P_g[b], uv[b], fp, cu, cv, P_c, uv_hat)
        for _ in range(iters):
            _gauss_newton_step(P_c, uv_hat, uv[b], fp, cu, cv, G, r)
            exp_into(-r[0], -r[1], -r[2], -r[3], -r[4], -r[5], D)
            for j in range(4):  # T ← exp(-δ) T (the bottom row of both is 0 0 0 1)
                c0, c1, c2 = T[0, j], T[1, j], T[2, j]
                for i in range(3):
                    T[i, j] = D[i, 0] * c0 + D[i, 1] * c1 + D[i, 2] * c2
            for i in range(3):
                T[i, 3] += D[i, 3]
            res = _reproject(T, P_g[b], uv[b], fp, cu, cv, P_c, uv_hat)
        out[b] = T
        rms[b] = res


@_compile(numba.void(_A3, _A3, _A1, _A3, _A2, _A2), compile_s=2,
          interpreted_s=lambda T, *rest: _OP_S * 200 * T.shape[0])
def fractional_moves(T_c_g, T_cd_g, gain, motion, xi, vel):
    """PBVS's step for estimates T_c_g and desired goal poses T_cd_g (B, 4, 4), gains λ (B,):
    the remaining motion T_Δ = ᶜT_G · (ᶜ*T_G)⁻¹ as its twist ξ_Δ = log T_Δ into xi (B, 6), the
    fractional move interp(T_Δ, λ) into motion (B, 4, 4), and that move's own twist into
    vel (B, 6) (see `pbvs.pbvs_motion`).

    The move turns by λ ω_Δ, which is its rotation vector while that turn is at most π;
    beyond, its rotation vector is converted from its matrix (the folded one).
    """
    B = T_c_g.shape[0]
    Td, w, wm, ci = np.empty((3, 4)), np.empty(3), np.empty(3), np.empty(3)
    for b in range(B):
        A, C = T_c_g[b], T_cd_g[b]
        # T_Δ = A · C⁻¹, C⁻¹ = [C_Rᵀ | -C_Rᵀ C_t]
        for i in range(3):
            ci[i] = -(C[0, i] * C[0, 3] + C[1, i] * C[1, 3] + C[2, i] * C[2, 3])
        for i in range(3):
            for j in range(3):
                Td[i, j] = A[i, 0] * C[j, 0] + A[i, 1] * C[j, 1] + A[i, 2] * C[j, 2]
            Td[i, 3] = A[i, 0] * ci[0] + A[i, 1] * ci[1] + A[i, 2] * ci[2] + A[i, 3]
        _rotvec(Td, w)
        _log(Td, w, xi[b])
        s = gain[b]
        M = motion[b]
        exp_into(0.0, 0.0, 0.0, s * w[0], s * w[1], s * w[2], M)
        M[0, 3], M[1, 3], M[2, 3] = s * Td[0, 3], s * Td[1, 3], s * Td[2, 3]
        M[3, 0], M[3, 1], M[3, 2], M[3, 3] = 0.0, 0.0, 0.0, 1.0
        wm[0], wm[1], wm[2] = s * w[0], s * w[1], s * w[2]
        if s * np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) > np.pi:
            _rotvec(M, wm)
        _log(M, wm, vel[b])


@_compile(numba.void(_A3, _A3, _A3), compile_s=1,
          interpreted_s=lambda D, T, out: _OP_S * 30 * T.shape[0])
def carry(D, T, out):
    """out = D⁻¹ · T per episode for rigid motions D and poses T (B, 4, 4): an estimate of the
    goal's pose carried through the camera's motion D."""
    B = T.shape[0]
    for b in range(B):
        Db, Tb, o = D[b], T[b], out[b]
        for i in range(3):
            for j in range(4):
                o[i, j] = Db[0, i] * Tb[0, j] + Db[1, i] * Tb[1, j] + Db[2, i] * Tb[2, j]
            o[i, 3] -= Db[0, i] * Db[0, 3] + Db[1, i] * Db[1, 3] + Db[2, i] * Db[2, 3]
        o[3, 0], o[3, 1], o[3, 2], o[3, 3] = 0.0, 0.0, 0.0, 1.0
