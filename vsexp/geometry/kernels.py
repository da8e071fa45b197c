"""Compiled kernels for the servo loop's hot path (numba, compiled when a call pays for it).

The velocity solve, the projection of the target points, the point Jacobian and the pose
update. numpy pays for every elementwise pass through memory: the normal equations of a batch
of small systems are hundreds of passes over the episode axis (see `make bench`). These kernels
make one pass per matrix entry instead; where the episode axis is last, it is innermost, so
the compiler vectorises across episodes. Every episode's arithmetic is the same sequence of
operations whatever else shares its batch (sums run in a fixed order, no fast-math
reassociation), which keeps results identical for any batch, chunk size or worker count.

Each kernel has one signature and starts interpreted: a call too small to pay for compiling
runs the kernel's own Python source on the same numbers, bit for bit, and a larger one compiles
it (once per machine, said on stderr) or loads it from numba's disk cache (`vsexp.geometry.jit`,
which also says where that cache is); each kernel estimates a call's interpreted time in units
of `_OP_S`.

The compiled primitives that kernels in several files share live here, one definition each:
the SE(3) exponential (`exp_rows`), the point Jacobian's rows (`point_rows`) and the LDLᵀ solve
(`ldl_solve`); numba inlines them into their callers, and the kernels' disk cache is keyed by
every kernel source file (`vsexp.geometry.jit`), so a change here recompiles those callers.
"""

from __future__ import annotations

import numba
import numpy as np

from vsexp.geometry.jit import OPTIONS as _OPTS
from vsexp.geometry.jit import kernel as _compile
from vsexp.geometry.se3 import SMALL_ANGLE

_TILE = 256  # episodes per pass: the working set of one tile stays in the L1/L2 caches
_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]
_OP_S = 1e-6
"""About how long the interpreter takes for one scalar operation of a kernel's source (an array
element read or written, one arithmetic operation): the unit of the estimates below."""


@_compile(numba.void(_A3, _A3, _A3), compile_s=1,
          interpreted_s=lambda X, Y, out: _OP_S * X.size * Y.shape[0])
def cross_sums(X, Y, out):
    """out[i, j] = Σ_k X[i, k] Y[j, k] over the episode axis (last); X (n, m, B), Y (p, m, B)."""
    n, m, B = X.shape
    p = Y.shape[0]
    for b0 in range(0, B, _TILE):
        b1 = min(B, b0 + _TILE)
        for i in range(n):
            for j in range(p):
                o = out[i, j, b0:b1]
                o[:] = 0.0
                for k in range(m):
                    x, y = X[i, k, b0:b1], Y[j, k, b0:b1]
                    for b in range(b1 - b0):
                        o[b] += x[b] * y[b]


@numba.njit(**_OPTS)
def ldl_solve(G, R, X, ratio):
    """Solve G X = R by LDLᵀ for the nb episodes of one tile (or lanes of the fused steps): G
    (n, n, nb) (lower triangle read, overwritten by the factors), R and X (n, k, nb) (X may be
    R itself: solved in place); ratio (nb,) receives the smallest pivot over the largest
    diagonal entry (≤ 0 or NaN: singular, and that episode's X is NaN)."""
    n, k, nb = R.shape
    # NaN-propagating extremes (numba's min and max, like Python's, skip a NaN argument)
    scale = np.empty(nb)
    lo = np.empty(nb)
    scale[:] = G[0, 0]
    for i in range(1, n):
        g = G[i, i]
        for b in range(nb):
            if not scale[b] >= g[b] and scale[b] == scale[b]:
                scale[b] = g[b]
    lo[:] = np.inf
    for j in range(n):
        d = G[j, j]
        for q in range(j):
            gjq, dq = G[j, q], G[q, q]
            for b in range(nb):
                d[b] -= gjq[b] * gjq[b] * dq[b]
        for b in range(nb):
            if not lo[b] <= d[b] and lo[b] == lo[b]:
                lo[b] = d[b]
            if not d[b] > 0.0:
                d[b] = np.nan
        for i in range(j + 1, n):
            gij = G[i, j]
            for q in range(j):
                giq, gjq, dq = G[i, q], G[j, q], G[q, q]
                for b in range(nb):
                    gij[b] -= giq[b] * dq[b] * gjq[b]
            for b in range(nb):
                gij[b] /= d[b]
    for b in range(nb):
        ratio[b] = lo[b] / scale[b] if scale[b] > 0.0 else np.nan  # NaN stays NaN
    # forward (L y = R), diagonal, backward (Lᵀ x = y), one right-hand side at a time
    for c in range(k):
        for i in range(n):
            x = X[i, c]
            x[:] = R[i, c]
            for q in range(i):
                giq, xq = G[i, q], X[q, c]
                for b in range(nb):
                    x[b] -= giq[b] * xq[b]
        for i in range(n):
            x, d = X[i, c], G[i, i]
            for b in range(nb):
                x[b] /= d[b]
        for i in range(n - 1, -1, -1):
            x = X[i, c]
            for q in range(i + 1, n):
                gqi, xq = G[q, i], X[q, c]
                for b in range(nb):
                    x[b] -= gqi[b] * xq[b]


@_compile(numba.void(_A3, _A3, numba.boolean, _A3, _A1), compile_s=7,
          interpreted_s=lambda C, R, rhs, X, ratio: _OP_S * C.shape[2] * C.shape[0] * (
              C.shape[0] * C.shape[1] + X.shape[1] * (C.shape[1] + C.shape[0])))
def solve_normal(C, R, rhs_of_rows, X, ratio):
    """Solve (C Cᵀ) X = R' per episode by LDLᵀ, tile by tile with the tile's system in cache.

    C (n, m, B) holds the rows of the system. With `rhs_of_rows`, R (k, m, B) and the right-hand
    sides are R' = C Rᵀ (the normal equations' Jᵀ e); otherwise R (n, k, B) is R' itself.
    X (n, k, B) receives the solutions, ratio (B,) the conditioning indicator of `ldl_solve`.
    """
    n, m, B = C.shape
    k = X.shape[1]
    for b0 in range(0, B, _TILE):
        b1 = min(B, b0 + _TILE)
        nb = b1 - b0
        G, Rt, Xt, rt = np.empty((n, n, nb)), np.empty((n, k, nb)), np.empty((n, k, nb)), \
            np.empty(nb)
        for i in range(n):
            for j in range(i + 1):
                g = G[i, j]
                g[:] = 0.0
                for q in range(m):
                    x, y = C[i, q, b0:b1], C[j, q, b0:b1]
                    for b in range(nb):
                        g[b] += x[b] * y[b]
            for c in range(k):
                r = Rt[i, c]
                if rhs_of_rows:
                    r[:] = 0.0
                    for q in range(m):
                        x, y = C[i, q, b0:b1], R[c, q, b0:b1]
                        for b in range(nb):
                            r[b] += x[b] * y[b]
                else:
                    r[:] = R[i, c, b0:b1]
        ldl_solve(G, Rt, Xt, rt)
        X[:, :, b0:b1] = Xt
        ratio[b0:b1] = rt


def c_array(x: np.ndarray) -> np.ndarray:
    """x as the kernels take it: float64, C-contiguous, writeable (copied only if it is not)."""
    if isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous \
            and x.flags.writeable:
        return x
    return np.array(x, dtype=np.float64, order="C")


def normal_solve(C: np.ndarray, R: np.ndarray, rhs_of_rows: bool = False
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Solve (C Cᵀ) X = R' per episode: C (n, m, B) rows of the system; R' = R (n, k, B), or
    with `rhs_of_rows` R' = C Rᵀ for R (k, m, B). Returns X (n, k, B) and the conditioning
    ratio (B,) (see `ldl_solve`)."""
    C, R = c_array(C), c_array(R)
    n, _, B = C.shape
    X = np.empty((n, R.shape[0] if rhs_of_rows else R.shape[1], B))
    ratio = np.empty(B)
    solve_normal(C, R, rhs_of_rows, X, ratio)
    return X, ratio


def products(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Σ_k X[i, k] Y[j, k] per episode: X (n, m, B), Y (p, m, B) -> (n, p, B)."""
    X, Y = c_array(X), c_array(Y)
    out = np.empty((X.shape[0], Y.shape[0], X.shape[2]))
    cross_sums(X, Y, out)
    return out


@numba.njit(inline="always", **_OPTS)
def rotation_angle(wx, wy, wz):
    """|ω|, the angle of the rotation part of a twist (the argument of `exp_rows`' sine)."""
    return np.sqrt(wx * wx + wy * wy + wz * wz)


@numba.njit(inline="always", **_OPTS)
def sin_cos(th):
    """sin θ and cos θ where `rotation_coefficients` reads them (θ ≥ `SMALL_ANGLE`), else 0, 1."""
    return (np.sin(th), np.cos(th)) if not th < SMALL_ANGLE else (0.0, 1.0)


@numba.njit(inline="always", **_OPTS)
def rotation_coefficients(th, s, co):
    """sin θ/θ, (1 - cos θ)/θ², (θ - sin θ)/θ³ of the angle th, from its sine s and cosine co,
    and their Taylor series below `SMALL_ANGLE` (`se3._rotation_coefficients`)."""
    t2 = th * th
    if th < SMALL_ANGLE:
        return 1 - t2 / 6, 0.5 - t2 / 24, 1 / 6 - t2 / 120
    return s / th, (1.0 - co) / t2, (th - s) / (t2 * th)


@numba.njit(inline="always", **_OPTS)
def exp_rows(vx, vy, vz, wx, wy, wz, s, co):
    """The top three rows of the SE(3) exponential of the twist (v, ω) (`se3.exp`, the one
    compiled definition): R = I + a K + b K² (Rodrigues, K = [ω]×), t = v + b ω × v + c ω × (ω × v),
    with a, b, c = sin θ/θ, (1 - cos θ)/θ², (θ - sin θ)/θ³ and their series below `SMALL_ANGLE`;
    s, co: sin θ and cos θ of θ = `rotation_angle(ω)` (read only at or above `SMALL_ANGLE`; a
    caller on many lanes computes them in a loop of their own). Returns the 12 entries
    (d00, d01, d02, d03, d10, .., d23) row by row."""
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    a, b, c = rotation_coefficients(np.sqrt(xx + yy + zz), s, co)
    xy, xz, yz = b * wx * wy, b * wx * wz, b * wy * wz
    ax, ay, az = a * wx, a * wy, a * wz
    px, py, pz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    qx, qy, qz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
    return (1.0 - b * (yy + zz), xy - az, xz + ay, vx + b * px + c * qx,
            xy + az, 1.0 - b * (xx + zz), yz - ax, vy + b * py + c * qy,
            xz - ay, yz + ax, 1.0 - b * (xx + yy), vz + b * pz + c * qz)


@numba.njit(inline="always", **_OPTS)
def exp_into(vx, vy, vz, wx, wy, wz, D):
    """D[:3, :4] = `exp_rows` of the twist (v, ω), its sine and cosine computed here (only where
    they are read)."""
    s, co = sin_cos(rotation_angle(wx, wy, wz))
    (D[0, 0], D[0, 1], D[0, 2], D[0, 3], D[1, 0], D[1, 1], D[1, 2], D[1, 3],
     D[2, 0], D[2, 1], D[2, 2], D[2, 3]) = exp_rows(vx, vy, vz, wx, wy, wz, s, co)


@numba.njit(inline="always", **_OPTS)
def point_rows(u, v, iz, f):
    """The two rows of the point Jacobian (Eq. 15.6, the one compiled definition) at pixel
    (u, v) relative to the principal point, inverse depth iz and focal length f (px): the u
    row's six entries, then the v row's."""
    uvf = u * v / f
    return (-f * iz, 0.0, u * iz, uvf, -(f + u * u / f), v,
            0.0, -f * iz, v * iz, f + v * v / f, -uvf, -u)


@numba.njit(**_OPTS)
def view_one(T_w_c, P_w, fpix, u0, v0, width, height, P_c, uv):
    """One episode of `view_points`: points P_w (N, 3) from the camera at T_w_c (4, 4) into
    P_c (N, 3) and uv (N, 2); returns (the smallest depth, whether every point is visible).
    The fused steps (`vsexp.control.fused`) restate it per lane."""
    zmin, visible = np.inf, True  # a NaN depth makes zmin NaN (as numpy's min would)
    for n in range(P_w.shape[0]):
        d0 = P_w[n, 0] - T_w_c[0, 3]
        d1 = P_w[n, 1] - T_w_c[1, 3]
        d2 = P_w[n, 2] - T_w_c[2, 3]
        for j in range(3):  # (X - t) @ R
            P_c[n, j] = d0 * T_w_c[0, j] + d1 * T_w_c[1, j] + d2 * T_w_c[2, j]
        Z = P_c[n, 2]
        u = P_c[n, 0] / Z * fpix + u0
        v = P_c[n, 1] / Z * fpix + v0
        uv[n, 0], uv[n, 1] = u, v
        visible &= Z > 0 and u >= 0 and u <= width and v >= 0 and v <= height
        if not zmin <= Z and zmin == zmin:
            zmin = Z
    return zmin, visible


@_compile(numba.void(_A3, _A3, _A1, _A1, _A1, _A1, _A1, _A3, _A3, _A1, numba.boolean[::1]),
          compile_s=1, interpreted_s=lambda T, P_w, *rest: _OP_S * 20 * P_w.shape[0] * P_w.shape[1])
def view_points(T_w_c, P_w, fpix, u0, v0, width, height, P_c, uv, zmin, all_visible):
    """Points P_w (B, N, 3) seen from camera poses T_w_c (B, 4, 4) through each episode's
    pinhole camera: P_c (B, N, 3) in the camera frame, pixels uv (B, N, 2), and per episode the
    smallest depth and whether every point is visible (in front of the camera and inside
    [0, W] × [0, H]). The arithmetic of `CentralCamera.project`."""
    for b in range(P_w.shape[0]):
        zmin[b], all_visible[b] = view_one(T_w_c[b], P_w[b], fpix[b], u0[b], v0[b], width[b],
                                           height[b], P_c[b], uv[b])


@_compile(numba.void(_A3, _A2, _A1, _A1, _A1, numba.float64[:, :, :, ::1]), compile_s=1,
          interpreted_s=lambda uv, *rest: _OP_S * 10 * uv.shape[0] * uv.shape[1])
def point_jacobian(uv, inv_z, fpix, u0, v0, out):
    """Eq. 15.6 for pixels uv (B, N, 2) and inverse depths (B, N) into out (6, N, 2, B): column c
    of the rows (u_n, v_n) of each episode, the episode axis last (see `camera.point_jacobian`)."""
    B, N, _ = uv.shape
    for n in range(N):
        for b in range(B):
            (out[0, n, 0, b], out[1, n, 0, b], out[2, n, 0, b], out[3, n, 0, b], out[4, n, 0, b],
             out[5, n, 0, b], out[0, n, 1, b], out[1, n, 1, b], out[2, n, 1, b], out[3, n, 1, b],
             out[4, n, 1, b], out[5, n, 1, b]) = point_rows(uv[b, n, 0] - u0[b],
                                                            uv[b, n, 1] - v0[b], inv_z[b, n],
                                                            fpix[b])


@numba.njit(**_OPTS)
def compose_exp_one(T, twist, out, D):
    """One episode of `compose_exp`: out (4, 4) = T @ exp(twist); D (3, 4) is scratch. The
    fused steps (`vsexp.control.fused`) step it per lane."""
    exp_into(twist[0], twist[1], twist[2], twist[3], twist[4], twist[5], D)
    for i in range(3):
        for j in range(4):
            out[i, j] = T[i, 0] * D[0, j] + T[i, 1] * D[1, j] + T[i, 2] * D[2, j]
        out[i, 3] += T[i, 3]
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


@_compile(numba.void(_A3, _A2, _A3), compile_s=1,
          interpreted_s=lambda T, twist, out: _OP_S * 50 * T.shape[0])
def compose_exp(T, twist, out):
    """out = T @ exp(twist) per episode: T (B, 4, 4), twist (B, 6) = (v, ω); the formulas of
    `se3.exp` (Rodrigues, and the left Jacobian applied to v) fused with the product."""
    D = np.empty((3, 4))
    for b in range(T.shape[0]):
        compose_exp_one(T[b], twist[b], out[b], D)


@_compile(numba.void(_A2, _A3), compile_s=1,
          interpreted_s=lambda angles, out: _OP_S * 40 * angles.shape[0])
def rpy_matrices(angles, out):
    """out (n, 3, 3): the rotations Rz(yaw) Ry(pitch) Rx(roll) of angles (n, 3) = (yaw, pitch,
    roll), as scipy's `Rotation.from_euler("ZYX", angles).as_matrix()` computes them, operation
    for operation (its Cython backend: the elementary quaternions (sin and cos of half angles,
    from the same C library), their products in its order, zero terms included, and its
    quaternion-to-matrix formula), so the bits are scipy's (`tests/test_kernels.py`) at about a
    tenth of its time. `se3.rpy` calls it for large batches."""
    for i in range(angles.shape[0]):
        # p = the yaw's quaternion (x, y, z, w), q = the pitch's: r = p q, as scipy composes
        half = angles[i, 0] / 2
        p0, p1, p2, p3 = 0.0, 0.0, np.sin(half), np.cos(half)
        half = angles[i, 1] / 2
        q0, q1, q2, q3 = 0.0, np.sin(half), 0.0, np.cos(half)
        r0 = p3 * q0 + q3 * p0 + p1 * q2 - p2 * q1
        r1 = p3 * q1 + q3 * p1 + p2 * q0 - p0 * q2
        r2 = p3 * q2 + q3 * p2 + p0 * q1 - p1 * q0
        r3 = p3 * q3 - p0 * q0 - p1 * q1 - p2 * q2
        half = angles[i, 2] / 2  # then r times the roll's quaternion
        q0, q1, q2, q3 = np.sin(half), 0.0, 0.0, np.cos(half)
        x = r3 * q0 + q3 * r0 + r1 * q2 - r2 * q1
        y = r3 * q1 + q3 * r1 + r2 * q0 - r0 * q2
        z = r3 * q2 + q3 * r2 + r0 * q1 - r1 * q0
        w = r3 * q3 - r0 * q0 - r1 * q1 - r2 * q2
        x2, y2, z2, w2 = x * x, y * y, z * z, w * w
        xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
        out[i, 0, 0] = x2 - y2 - z2 + w2
        out[i, 1, 0] = 2 * (xy + zw)
        out[i, 2, 0] = 2 * (xz - yw)
        out[i, 0, 1] = 2 * (xy - zw)
        out[i, 1, 1] = - x2 + y2 - z2 + w2
        out[i, 2, 1] = 2 * (yz + xw)
        out[i, 0, 2] = 2 * (xz + yw)
        out[i, 1, 2] = 2 * (yz - xw)
        out[i, 2, 2] = - x2 - y2 + z2 + w2
