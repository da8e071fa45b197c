"""Fused steps of point IBVS: many steps of many episodes per compiled call, all in cache.

The engine's generic step (`control.engine`) makes some hundred passes over batch-length arrays
per step (observe, the law's error and command, the speed limit, the motion, the metrics, the
statuses), and at B = 1 each pass is a Python call. Here one compiled call runs every episode,
for as many steps as the engine asks, to its end: projection, interaction matrix (Eq. 15.6),
normal equations and their LDLᵀ solve, speed limit, pose update, metric accumulators and
termination tests. `LANES` episodes step side by side, their numbers in lane arrays (the lane
axis last, some 60 kB in all, in L1 and L2), and every statement is a loop over the lanes with
no branch but selects, which LLVM compiles to SIMD instructions: four or eight episodes per
instruction instead of one. An episode that ends writes its state back and hands its lane to
the next one waiting, so lanes stay full however long each episode runs.

It enters by explicit registration: the IBVS law type registers `POINT_STEPS` for the point
feature alone (`control.ibvs.LAW.compiled`, keyed by the feature type's name), the assembly
binds it to a law of exactly that (law, feature) pair (`Law.compiled`), and the engine asks it
(`control.law.compiled_stepper`) for a stepper for the law's Jacobian policy and depth source,
and runs the steps it may hand over (summary-only recording) through that stepper, without
naming a law or a feature. Policies and depth sources the kernel does not know get None, and
so the generic step; so does any other law, a subclass of IBVS too. A batch too small to pay
for compiling runs the kernel's source interpreted, the same bits (`vsexp.geometry.jit`).

Step 0 runs here too (`PointSteps.step0`) for a true or constant depth and at most
`linalg.JACOBI_ROWS` feature rows: every episode's step 0 side by side first (with the exact
condition number of the matrix it inverts, `_exact_cond`: `jacobi.singular_values`' sweeps
restated on the lanes, and the image path's start), then the episodes it did not end from
step 1 on; each ending episode's final pixel error is computed as it ends. So a run is one
compiled call from its first step to its last: no generic step 0 (whose kernels a fresh
process runs interpreted until it has spent `jit.BUDGET_S`) and no last view of the batch.

The compiled primitives are the generic kernels' own (`vsexp.geometry.kernels`): the SE(3)
exponential (`exp_rows`), the point Jacobian's rows (`point_rows`), the LDLᵀ solve
(`ldl_solve`), SplitMix64 (`rng.mix`) and the NaN-winning extremes (`metric_kernels`); numba's
cache of this file is keyed by every kernel source file (`vsexp.geometry.jit`), so a change
there recompiles this one. Twins, pinned by `tests/test_fused.py` (the fused path against the
generic one in the same run): the lane loops restate per lane, operation for operation and in
the same order, `kernels.view_one`, `metric_kernels.image_path_one`,
`metric_kernels.jitter_one`, `rng.normal`'s deviates, the normal equations' sums of
`kernels.solve_normal`, the depth estimator (`features.depth_estimate`), `se3.delta`, and the
engine's tests. The lanes' numbers are one record (`_Lanes`), the episodes' arrays another
(`_Episodes`). No lane reads another's
numbers and no operation is reordered for the vector units (no fast-math, no fused multiply-add),
so results are bit-identical across batch cuts and lane positions; against the generic step
they are the same bits without noise and with the exponential motion, and agree to rounding
otherwise (the transcendental functions of the noise and numpy's summation in `@` and in sums
over more than `solve._LONG` terms may differ in the last bits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from vsexp.common.metrics import CODES
from vsexp.control.metric_kernels import _max_nan, _min_nan
from vsexp.features.depth import ConstantDepth, TrueDepth
from vsexp.features.depth_estimate import MIN_FLOW_SQ
from vsexp.features.points import EstimatedDepth
from vsexp.geometry import rng
from vsexp.geometry.jacobi import MAX_SWEEPS, ORTHOGONAL
from vsexp.geometry.kernels import (
    _OP_S,
    _OPTS,
    _compile,
    c_array,
    exp_rows,
    ldl_solve,
    point_rows,
    rotation_angle,
)
from vsexp.geometry.linalg import JACOBI_ROWS

RUNNING, CONVERGED, MAX_ITER, DIVERGED, BEHIND, LEFT, SINGULAR = (CODES[s] for s in (
    "running", "converged", "max_iter", "diverged", "behind_camera", "left_image", "singular"))
"""The statuses the lanes test for, their codes from the records (`metrics.STATUS_RECORDS`)."""
CURRENT, DESIRED, MEAN, SECOND_ORDER = range(4)
"""Jacobian policies, by their names in `POLICIES`."""
POLICIES = {"current": CURRENT, "desired": DESIRED, "mean": MEAN, "second_order": SECOND_ORDER}
"""The kernel's code of each Jacobian policy it knows (`control.ibvs.JACOBIANS`, by name)."""
TRUE, CONSTANT, ESTIMATE = range(3)
"""Depth sources, by class in `DEPTHS`."""
DEPTHS = {TrueDepth: TRUE, ConstantDepth: CONSTANT, EstimatedDepth: ESTIMATE}
"""The inverse-depth filter (`features.points.FilteredDepth`) has no code here: a law with it
gets no stepper, and the generic step runs it (never this kernel's rule in its place)."""
_NOISE_STREAM = 1
"""`engine._NOISE_STREAM`: the stream of the pixel noise on the target points (pinned)."""

_mix = numba.njit(inline="always", **_OPTS)(rng.mix)
"""SplitMix64's finaliser, `rng.mix` itself compiled (numpy runs the same function on arrays)."""


@numba.njit(**_OPTS)
def _uniform(seed, counter):
    """`rng._uniform` for one (seed, counter)."""
    x = _mix(_mix(seed + rng.GOLDEN) ^ (counter * rng.GOLDEN + rng.GOLDEN))
    return (np.float64(x >> np.uint64(11)) + 0.5) * (1.0 / 2**53)


@numba.njit(**_OPTS)
def _normal(seed, base, q):
    """Deviate q of `rng.normal` at counter base (the step's and stream's offset)."""
    u1 = _uniform(seed, base + np.uint64(2) * q)
    u2 = _uniform(seed, base + np.uint64(2) * q + np.uint64(1))
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2 * math.pi * u2)


LANES = 64
"""Episodes stepped side by side in one call: every statement of the step is a loop over the
lanes (the lane axis last, contiguous), which LLVM compiles to SIMD instructions; an episode
that ends hands its lane to the next one waiting."""

# lane constants: rows of `consts` (C, LANES)
_FP, _U0, _V0, _WIDTH, _HEIGHT, _MF, _MU, _MV = range(8)
_VMAX, _ETERM, _SIGMA, _RATIO, _FAR, _CX, _CY, _CZ, _Z0, _E00 = range(8, 18)
_GAIN = 18  # .. 23
_SEG = 24  # .. 29: the camera's initial and desired positions (path_deviation's segment)
_CLIM = 30  # cond_limit (the exact condition number's test at step 0)
_N_CONSTS = 31
# lane accumulators: rows of `accs` (A, LANES)
_PATH, _RETREAT, _MINZ, _ILEN, _IOVER, _IEXC, _JT, _JR, _JN, _DERR, _DEV = range(11)
_N_ACCS = 11


@numba.njit(**_OPTS)
def _solve_normal(M, e, G, x, ratio):
    """`solve.pinv_apply` for each lane's tall system: x (n, W) = (Mᵀ M)⁻¹ Mᵀ e for M (m, n, W),
    e (m, W): the normal equations summed in `kernels.solve_normal`'s order, solved by
    `kernels.ldl_solve`; G (n, n, W) is scratch. ratio (W): the conditioning ratio (smallest
    pivot over largest diagonal entry)."""
    m, n, W = M.shape
    for i in range(n):
        for j in range(i + 1):
            g = G[i, j]
            for c in range(W):
                g[c] = 0.0
            for q in range(m):
                a, b = M[q, i], M[q, j]
                for c in range(W):
                    g[c] += a[c] * b[c]
        r = x[i]
        for c in range(W):
            r[c] = 0.0
        for q in range(m):
            a, eq = M[q, i], e[q]
            for c in range(W):
                r[c] += a[c] * eq[c]
    x3 = x.reshape((n, 1, W))
    ldl_solve(G, x3, x3, ratio)


@numba.njit(inline="always", **_OPTS)
def _column_sq(X, a):
    """Each lane's squared column norms of X (n, m, W) into a (n, W), summed in k's order (the
    Jacobi sweeps' a_i and, after them, the singular values' squares)."""
    n, m, W = X.shape
    for i in range(n):
        for q in range(W):
            a[i, q] = 0.0
        for k in range(m):
            for q in range(W):
                a[i, q] += X[i, k, q] * X[i, k, q]


@numba.njit(**_OPTS)
def _exact_cond(A, X, a, g, t, cs, sn, bad, jc):
    """`linalg.condition_number` of each lane's matrix A (m, n, W), m ≥ n, into jc (W): the
    one-sided Jacobi of `jacobi.singular_values` restated on the lanes, operation for operation
    (a lane whose columns are orthogonal rotates by c = 1, s = 0, its numbers unchanged, so
    each lane's values are its own), then the largest singular value over the smallest; inf
    where A is not finite. X (n, m, W), a (n, W), g, t, cs, sn, bad (W): scratch. A pair of
    columns no lane turns is not rotated (its rotation would change no number)."""
    m, n, W = A.shape
    for q in range(W):
        bad[q] = False
    for i in range(n):
        for k in range(m):
            for q in range(W):
                x = A[k, i, q]
                bad[q] |= not math.isfinite(x)
                X[i, k, q] = x
    for q in range(W):
        if bad[q]:
            for i in range(n):
                for k in range(m):
                    X[i, k, q] = 0.0
    for _ in range(MAX_SWEEPS):
        _column_sq(X, a)
        rotated = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                turned = False
                for q in range(W):
                    g[q] = 0.0
                for k in range(m):
                    for q in range(W):
                        g[q] += X[i, k, q] * X[j, k, q]
                for q in range(W):
                    gq, ai, aj = g[q], a[i, q], a[j, q]
                    turn = abs(gq) > ORTHOGONAL * math.sqrt(ai * aj)
                    zeta = (aj - ai) / (2.0 * gq) if turn else 0.0
                    big = abs(zeta) > 1e150
                    tq = 0.5 / zeta if big else math.copysign(1.0, zeta) / (
                        abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                    tq = tq if turn else 0.0
                    cq = 1.0 / math.sqrt(1.0 + tq * tq)
                    t[q], cs[q], sn[q] = tq, cq, cq * tq
                    turned |= turn
                if not turned:  # every lane's rotation is c = 1, s = 0: no number changes
                    continue
                rotated = True
                for k in range(m):
                    for q in range(W):
                        x, y = X[i, k, q], X[j, k, q]
                        X[i, k, q] = cs[q] * x - sn[q] * y
                        X[j, k, q] = sn[q] * x + cs[q] * y
                for q in range(W):
                    a[i, q] -= t[q] * g[q]
                    a[j, q] += t[q] * g[q]
        if not rotated:
            break
    # the singular values (a's rows, reused) and the largest over the smallest: np.sort's
    # v[n - 1] / v[0], NaN where any is NaN (sorted last), without sorting
    _column_sq(X, a)
    for i in range(n):
        for q in range(W):
            a[i, q] = math.sqrt(a[i, q])
    for q in range(W):
        g[q], t[q], cs[q] = a[0, q], a[0, q], 0.0  # largest, smallest, NaN seen
    for i in range(n):
        for q in range(W):
            x = a[i, q]
            cs[q] = cs[q] + 1.0 if x != x else cs[q]
            g[q] = x if x > g[q] else g[q]
            t[q] = x if x < t[q] else t[q]
    for q in range(W):
        ratio = g[q] / t[q] if cs[q] == 0.0 else np.nan
        jc[q] = np.inf if bad[q] else ratio


@numba.njit(**_OPTS)
def _point_rows(s, inv_z, fp, u0, v0, J):
    """`kernels.point_jacobian` for each lane (its `point_rows`): pixels s (2N, W) as
    (u1, v1, ...), inverse depths (N, W), the model camera's f', u0, v0 (W,) -> J (2N, 6, W).
    One loop over the lanes per entry (`point_rows` inlined, the entry's own arithmetic kept):
    a loop storing into one array alone is one LLVM vectorises (twelve stores in one loop it
    ran one lane at a time, with scalar divides)."""
    N, W = inv_z.shape
    for n in range(N):
        su, sv, izn, r, t = s[2 * n], s[2 * n + 1], inv_z[n], J[2 * n], J[2 * n + 1]
        for c in range(W):
            r[0, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[0]
        for c in range(W):
            r[1, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[1]
        for c in range(W):
            r[2, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[2]
        for c in range(W):
            r[3, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[3]
        for c in range(W):
            r[4, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[4]
        for c in range(W):
            r[5, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[5]
        for c in range(W):
            t[0, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[6]
        for c in range(W):
            t[1, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[7]
        for c in range(W):
            t[2, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[8]
        for c in range(W):
            t[3, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[9]
        for c in range(W):
            t[4, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[10]
        for c in range(W):
            t[5, c] = point_rows(su[c] - u0[c], sv[c] - v0[c], izn[c], fp[c])[11]


@numba.njit(**_OPTS)
def _estimate(uv_prev, s, v, fp, u0, v0, inv_z):
    """`control.depth.estimate_inverse_depth` for each lane, in place on inv_z (N, W): pixels
    uv_prev (N, 2, W) and s (2N, W) at steps k-1 and k, velocity v (6, W) between them, the
    model camera's f', u0, v0 (W,)."""
    for n in range(inv_z.shape[0]):
        for c in range(inv_z.shape[1]):
            f = fp[c]
            up, vp = uv_prev[n, 0, c] - u0[c], uv_prev[n, 1, c] - v0[c]
            uvf = up * vp / f
            a_u = -f * 1.0 * v[0, c] + 0.0 * v[1, c] + up * 1.0 * v[2, c]
            a_v = 0.0 * v[0, c] + -f * 1.0 * v[1, c] + vp * 1.0 * v[2, c]
            b_u = (s[2 * n, c] - uv_prev[n, 0, c]) - (uvf * v[3, c] + -(f + up * up / f) * v[4, c]
                                                      + vp * v[5, c])
            b_v = (s[2 * n + 1, c] - uv_prev[n, 1, c]) - ((f + vp * vp / f) * v[3, c]
                                                          + -uvf * v[4, c] + -up * v[5, c])
            num = a_u * b_u + a_v * b_v
            den = a_u * a_u + a_v * a_v
            theta = num / den
            keep = math.isfinite(theta) and theta > 0 and den > MIN_FLOW_SQ
            inv_z[n, c] = theta if keep else inv_z[n, c]


@numba.njit(**_OPTS)
def _compose_delta(T, v, out):
    """out = T @ se3.delta(v) per lane: the first-order update trnorm(I + [skew(ω) v; 0 1]);
    T, out (4, 4, W), v (6, W)."""
    for c in range(T.shape[2]):
        wx, wy, wz = v[3, c], v[4, c], v[5, c]
        o0, o1, o2 = -wz, 1.0, wx  # the columns o and a of I + skew(ω)
        a0, a1, a2 = wy, -wx, 1.0
        n0, n1, n2 = o1 * a2 - o2 * a1, o2 * a0 - o0 * a2, o0 * a1 - o1 * a0
        o0, o1, o2 = a1 * n2 - a2 * n1, a2 * n0 - a0 * n2, a0 * n1 - a1 * n0
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        no = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        d00, d10, d20, d30 = n0 / nn, n1 / nn, n2 / nn, 0.0
        d01, d11, d21, d31 = o0 / no, o1 / no, o2 / no, 0.0
        d02, d12, d22, d32 = a0 / na, a1 / na, a2 / na, 0.0
        d03, d13, d23, d33 = v[0, c], v[1, c], v[2, c], 1.0
        for i in range(4):
            t0, t1, t2, t3 = T[i, 0, c], T[i, 1, c], T[i, 2, c], T[i, 3, c]
            out[i, 0, c] = t0 * d00 + t1 * d10 + t2 * d20 + t3 * d30
            out[i, 1, c] = t0 * d01 + t1 * d11 + t2 * d21 + t3 * d31
            out[i, 2, c] = t0 * d02 + t1 * d12 + t2 * d22 + t3 * d32
            out[i, 3, c] = t0 * d03 + t1 * d13 + t2 * d23 + t3 * d33


@numba.njit(**_OPTS)
def _compose_exp(T, v, out, sin_th, cos_th):
    """out = T @ exp(v) per lane (`kernels.exp_rows`, with the product of
    `kernels.compose_exp_one`); T, out (4, 4, W), v (6, W); sin_th, cos_th (W,) scratch: libm's
    sin and cos, the loop's only calls, in a loop of their own."""
    W = T.shape[2]
    for c in range(W):
        th = rotation_angle(v[3, c], v[4, c], v[5, c])
        sin_th[c], cos_th[c] = math.sin(th), math.cos(th)
    for c in range(W):
        d00, d01, d02, d03, d10, d11, d12, d13, d20, d21, d22, d23 = exp_rows(
            v[0, c], v[1, c], v[2, c], v[3, c], v[4, c], v[5, c], sin_th[c], cos_th[c])
        for i in range(3):
            t0, t1, t2, t3 = T[i, 0, c], T[i, 1, c], T[i, 2, c], T[i, 3, c]
            out[i, 0, c] = t0 * d00 + t1 * d10 + t2 * d20
            out[i, 1, c] = t0 * d01 + t1 * d11 + t2 * d21
            out[i, 2, c] = t0 * d02 + t1 * d12 + t2 * d22
            out[i, 3, c] = t0 * d03 + t1 * d13 + t2 * d23 + t3
        out[3, 0, c], out[3, 1, c], out[3, 2, c], out[3, 3, c] = 0.0, 0.0, 0.0, 1.0


class _Episodes(NamedTuple):
    """The episodes' arrays as `point_ibvs_steps` takes them (B, ...; see its docstring), in
    place for the pose, the estimator's state and the accumulators."""

    T: object
    P_w: object
    cams: object
    s_star: object
    uv_star: object
    gain: object
    num: object
    niter: object
    seeds: object
    inv_z_fixed: object
    L_star: object
    pinv_star: object
    inv_z: object
    uv_prev: object
    v_prev: object
    img_uv: object
    img_e0: object
    path_length: object
    retreat: object
    min_depth: object
    first_left: object
    img_len: object
    img_over: object
    img_exc: object
    jit_v: object
    jit_t: object
    jit_r: object
    jit_n: object
    depth_err: object
    path_dev: object
    todo: object
    uv0: object
    jcond: object
    final_err: object


class _Lanes(NamedTuple):
    """One episode's numbers per lane, the lane axis last (W): its targets P_w (N, 3, W), the
    constants (`_N_CONSTS`, W: the camera's and the options' numbers, rows `_FP` ..), desired
    pixels s_star (2N, W) and uv_star (N, 2, W), the initial error e0 (N, 2, W), seed and
    niter (W), a constant depth's 1/Z (N, W), the desired Jacobian and pseudo-inverse
    (2N, 6, W), (6, 2N, W), the estimator's 1/Z, previous pixels and velocity, the image path's
    last pixels (N, 2, W), the accumulators (`_N_ACCS`, W: rows `_PATH` ..), the jitter's last
    velocity (6, W) and the first step out of the image (W). The pose is kept apart (it
    alternates between two arrays from step to step)."""

    P_w: object
    consts: object
    s_star: object
    uv_star: object
    e0: object
    seed: object
    niter: object
    inv_z_fixed: object
    L_star: object
    pinv_star: object
    inv_z: object
    uv_prev: object
    v_prev: object
    img_uv: object
    accs: object
    jit_v: object
    first_left: object


@numba.njit(**_OPTS)
def _load(c, b, ep, ln, Tl, policy, depth):
    """Episode b's numbers (`_Episodes` ep) into lane c of the lanes (`_Lanes` ln, pose Tl)."""
    N = ep.P_w.shape[1]
    for i in range(4):
        for j in range(4):
            Tl[i, j, c] = ep.T[b, i, j]
    for n in range(N):
        for j in range(3):
            ln.P_w[n, j, c] = ep.P_w[b, n, j]
        for j in range(2):
            ln.uv_star[n, j, c], ln.e0[n, j, c], ln.img_uv[n, j, c] = ep.uv_star[b, n, j], \
                ep.img_e0[b, n, j], ep.img_uv[b, n, j]
    for q in range(2 * N):
        ln.s_star[q, c] = ep.s_star[b, q]
    for j in range(8):
        ln.consts[j, c] = ep.cams[b, j]
    for j in range(10):
        ln.consts[_VMAX + j, c] = ep.num[b, j]
    for j in range(6):
        ln.consts[_SEG + j, c] = ep.num[b, 10 + j]
    ln.consts[_CLIM, c] = ep.num[b, 16]
    for j in range(6):
        ln.consts[_GAIN + j, c] = ep.gain[b, j]
        ln.jit_v[j, c] = ep.jit_v[b, j]
    ln.seed[c], ln.niter[c] = ep.seeds[b], ep.niter[b]
    if depth == CONSTANT:
        for n in range(N):
            ln.inv_z_fixed[n, c] = ep.inv_z_fixed[b, n]
    if depth == ESTIMATE:
        for n in range(N):
            ln.inv_z[n, c] = ep.inv_z[b, n]
            ln.uv_prev[n, 0, c], ln.uv_prev[n, 1, c] = ep.uv_prev[b, n, 0], ep.uv_prev[b, n, 1]
        for j in range(6):
            ln.v_prev[j, c] = ep.v_prev[b, j]
    if policy in (DESIRED, MEAN):
        for q in range(2 * N):
            for j in range(6):
                ln.L_star[q, j, c] = ep.L_star[b, q, j]
    if policy == SECOND_ORDER:
        for j in range(6):
            for q in range(2 * N):
                ln.pinv_star[j, q, c] = ep.pinv_star[b, j, q]
    accs = ln.accs
    accs[_PATH, c], accs[_RETREAT, c], accs[_MINZ, c] = ep.path_length[b], ep.retreat[b], \
        ep.min_depth[b]
    accs[_ILEN, c], accs[_IOVER, c], accs[_IEXC, c] = ep.img_len[b], ep.img_over[b], \
        ep.img_exc[b]
    accs[_JT, c], accs[_JR, c], accs[_JN, c] = ep.jit_t[b], ep.jit_r[b], ep.jit_n[b]
    accs[_DERR, c], accs[_DEV, c] = ep.depth_err[b], ep.path_dev[b]
    ln.first_left[c] = ep.first_left[b]


@numba.njit(**_OPTS)
def _store(c, b, ep, ln, Tl, depth, first, jc):
    """Lane c's state back into episode b's arrays (the reverse of `_load`); after step 0
    (`first`) also its image path's start (the pixels, the initial error and its squared norm)
    and the exact condition number jc[c]; and the final pixel error at the pose Tl (the
    engine's `final_err_px`: the true view's arithmetic, `kernels.view_one`, and the largest
    distance of a point from its desired pixel, NaN winning)."""
    N = ln.img_uv.shape[0]
    consts, err = ln.consts, 0.0
    for n in range(N):
        d0 = ln.P_w[n, 0, c] - Tl[0, 3, c]
        d1 = ln.P_w[n, 1, c] - Tl[1, 3, c]
        d2 = ln.P_w[n, 2, c] - Tl[2, 3, c]
        x = d0 * Tl[0, 0, c] + d1 * Tl[1, 0, c] + d2 * Tl[2, 0, c]
        y = d0 * Tl[0, 1, c] + d1 * Tl[1, 1, c] + d2 * Tl[2, 1, c]
        Z = d0 * Tl[0, 2, c] + d1 * Tl[1, 2, c] + d2 * Tl[2, 2, c]
        du = (x / Z * consts[_FP, c] + consts[_U0, c]) - ln.uv_star[n, 0, c]
        dv = (y / Z * consts[_FP, c] + consts[_V0, c]) - ln.uv_star[n, 1, c]
        d = math.sqrt(du * du + dv * dv)
        err = d if n == 0 else _max_nan(err, d)
    ep.final_err[b] = err
    if first:
        for n in range(N):
            for j in range(2):
                ep.uv0[b, n, j], ep.img_e0[b, n, j] = ln.img_uv[n, j, c], ln.e0[n, j, c]
        ep.num[b, 9], ep.jcond[b] = ln.consts[_E00, c], jc[c]
    for i in range(4):
        for j in range(4):
            ep.T[b, i, j] = Tl[i, j, c]
    for n in range(N):
        ep.img_uv[b, n, 0], ep.img_uv[b, n, 1] = ln.img_uv[n, 0, c], ln.img_uv[n, 1, c]
    for j in range(6):
        ep.jit_v[b, j] = ln.jit_v[j, c]
    accs = ln.accs
    if depth == ESTIMATE:
        for n in range(N):
            ep.inv_z[b, n] = ln.inv_z[n, c]
            ep.uv_prev[b, n, 0], ep.uv_prev[b, n, 1] = ln.uv_prev[n, 0, c], ln.uv_prev[n, 1, c]
        for j in range(6):
            ep.v_prev[b, j] = ln.v_prev[j, c]
        ep.depth_err[b] = accs[_DERR, c]
    ep.path_length[b], ep.retreat[b], ep.min_depth[b] = accs[_PATH, c], accs[_RETREAT, c], \
        accs[_MINZ, c]
    ep.img_len[b], ep.img_over[b], ep.img_exc[b] = accs[_ILEN, c], accs[_IOVER, c], \
        accs[_IEXC, c]
    ep.jit_t[b], ep.jit_r[b], ep.jit_n[b] = accs[_JT, c], accs[_JR, c], accs[_JN, c]
    ep.path_dev[b] = accs[_DEV, c]
    ep.first_left[b] = ln.first_left[c]


@numba.njit(inline="always", **_OPTS)
def _deviation(Tn, consts, c):
    """Lane c's camera centre's distance from its segment (`engine._deviation`'s arithmetic,
    in its order)."""
    ax, ay, az = consts[_SEG, c], consts[_SEG + 1, c], consts[_SEG + 2, c]
    dx, dy, dz = consts[_SEG + 3, c] - ax, consts[_SEG + 4, c] - ay, consts[_SEG + 5, c] - az
    wx, wy, wz = Tn[0, 3, c] - ax, Tn[1, 3, c] - ay, Tn[2, 3, c] - az
    dd = dx * dx + dy * dy + dz * dz
    wd = wx * dx + wy * dy + wz * dz
    t = _min_nan(_max_nan(wd / (dd if dd > 0 else 1.0), 0.0), 1.0) if dd > 0 else 0.0
    rx, ry, rz = wx - t * dx, wy - t * dy, wz - t * dz
    return math.sqrt(rx * rx + ry * ry + rz * rz)


_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]
_I1 = numba.int64[::1]


@numba.njit(inline="always", **_OPTS)
def _lane_steps(W, k0, k1, flags, ep, end_out, step_out, enorm_out):
    """`point_ibvs_steps` on W lanes (inlined there with W = `LANES`, a constant, so that LLVM
    unrolls and vectorises each lane loop without a remainder; and in `point_ibvs_steps_few`
    with W = B < LANES): flags its (policy, depth, noisy, limit_speed, fov_fail, delta,
    first), ep its arrays (`_Episodes`); the episodes `ep.todo` run."""
    policy, depth, noisy, limit_speed, fov_fail, delta, first = flags
    B, N = ep.todo.shape[0], ep.P_w.shape[1]
    m = 2 * N
    for i in range(B):
        b = ep.todo[i]
        end_out[b], step_out[b], enorm_out[b] = RUNNING, k1, np.nan
    if k0 >= k1 or B == 0:
        return
    # each lane's episode (-1: none), its step, and its numbers (`_Lanes`, see `_load`)
    lane, kk = np.full(W, -1, np.int64), np.zeros(W, np.int64)
    Tl, Tn = np.zeros((4, 4, W)), np.zeros((4, 4, W))
    ln = _Lanes(np.zeros((N, 3, W)), np.zeros((_N_CONSTS, W)), np.zeros((m, W)),
                np.zeros((N, 2, W)), np.zeros((N, 2, W)), np.zeros(W, np.uint64),
                np.zeros(W, np.int64), np.zeros((N, W)), np.zeros((m, 6, W)),
                np.zeros((6, m, W)), np.zeros((N, W)), np.zeros((N, 2, W)), np.zeros((6, W)),
                np.zeros((N, 2, W)), np.zeros((_N_ACCS, W)), np.zeros((6, W)),
                np.zeros(W, np.int64))
    Pw, consts, sst, ust, e0l, seed, nit, izf, Ls, Ps, izl, uvp, vpl, iuv, accs, jvl, fl = ln
    # the step's scratch
    P_c, uv, s, e, iz = np.zeros((N, 3, W)), np.zeros((N, 2, W)), np.zeros((m, W)), \
        np.zeros((m, W)), np.zeros((N, W))
    J, M, G, v = np.zeros((m, 6, W)), np.zeros((m, 6, W)), np.zeros((6, 6, W)), np.zeros((6, W))
    zmin, visible, end, enorm = np.zeros(W), np.zeros(W, np.bool_), np.zeros(W, np.int64), \
        np.zeros(W)
    ratio, moving, singular = np.zeros(W), np.zeros(W, np.bool_), np.zeros(W, np.bool_)
    step, dot, far = np.zeros(W), np.zeros(W), np.zeros(W)  # the image path's sums
    t1, t2 = np.zeros(W), np.zeros(W)  # scratch: second-order sums, speed, jitter, sin and cos
    # step 0's exact condition number (`_exact_cond`) and its scratch
    jc, jX, ja = np.full(W, np.nan), np.zeros((6, m, W)), np.zeros((6, W))
    jg, jt, jcs, jsn, jbad = np.zeros(W), np.zeros(W), np.zeros(W), np.zeros(W), \
        np.zeros(W, np.bool_)
    A = J if policy in (CURRENT, SECOND_ORDER) else Ls if policy == DESIRED else M
    nxt, active = 0, 0
    for c in range(W):  # the lanes no episode fills compute on a copy of the first
        b = ep.todo[nxt] if nxt < B else ep.todo[0]
        _load(c, b, ep, ln, Tl, policy, depth)
        if nxt < B:
            lane[c], kk[c], nxt, active = b, k0, nxt + 1, active + 1
    fp, u0, v0, width, height = consts[_FP], consts[_U0], consts[_V0], consts[_WIDTH], \
        consts[_HEIGHT]
    mf, mu, mv = consts[_MF], consts[_MU], consts[_MV]
    while active > 0:
        # observe: the true view (`kernels.view_one`), then what the features measure
        for c in range(W):
            zmin[c], visible[c] = np.inf, True
        for n in range(N):
            for c in range(W):
                d0 = Pw[n, 0, c] - Tl[0, 3, c]
                d1 = Pw[n, 1, c] - Tl[1, 3, c]
                d2 = Pw[n, 2, c] - Tl[2, 3, c]
                x = d0 * Tl[0, 0, c] + d1 * Tl[1, 0, c] + d2 * Tl[2, 0, c]
                y = d0 * Tl[0, 1, c] + d1 * Tl[1, 1, c] + d2 * Tl[2, 1, c]
                Z = d0 * Tl[0, 2, c] + d1 * Tl[1, 2, c] + d2 * Tl[2, 2, c]
                P_c[n, 0, c], P_c[n, 1, c], P_c[n, 2, c] = x, y, Z
                u = x / Z * fp[c] + u0[c]
                vv = y / Z * fp[c] + v0[c]
                uv[n, 0, c], uv[n, 1, c] = u, vv
                visible[c] &= Z > 0 and u >= 0 and u <= width[c] and vv >= 0 \
                    and vv <= height[c]
                zm = zmin[c]
                zmin[c] = Z if not zm <= Z and zm == zm else zm
        if noisy:
            for c in range(W):
                base = (np.uint64(_NOISE_STREAM) << np.uint64(48)) \
                    + np.uint64(kk[c]) * np.uint64(2 * m + 1)
                sigma = consts[_SIGMA, c]
                for q in range(m):
                    s[q, c] = uv[q // 2, q % 2, c] + sigma * _normal(seed[c], base, np.uint64(q))
        else:
            for n in range(N):
                for c in range(W):
                    s[2 * n, c], s[2 * n + 1, c] = uv[n, 0, c], uv[n, 1, c]
        for c in range(W):
            accs[_MINZ, c] = _min_nan(accs[_MINZ, c], zmin[c])
            fl[c] = kk[c] if not visible[c] and fl[c] < 0 else fl[c]
            along = (consts[_CX, c] - Tl[0, 3, c]) * Tl[0, 2, c] \
                + (consts[_CY, c] - Tl[1, 3, c]) * Tl[1, 2, c] \
                + (consts[_CZ, c] - Tl[2, 3, c]) * Tl[2, 2, c]
            accs[_RETREAT, c] = _max_nan(accs[_RETREAT, c], along - consts[_Z0, c])
        if first:  # step 0: the image path's start (`engine._ImagePath.step` at k = 0)
            for c in range(W):
                t1[c] = 0.0
            for n in range(N):
                for j in range(2):
                    for c in range(W):
                        d = uv[n, j, c] - ust[n, j, c]
                        e0l[n, j, c], iuv[n, j, c] = d, uv[n, j, c]
                        t1[c] = t1[c] + d * d
            for c in range(W):
                consts[_E00, c] = t1[c]
        # the image path (`metric_kernels.image_path_one`): its step, <e, e0>, the farthest
        for c in range(W):
            step[c], dot[c], far[c] = 0.0, 0.0, 0.0
        for n in range(N):
            for c in range(W):
                du, dv = uv[n, 0, c] - iuv[n, 0, c], uv[n, 1, c] - iuv[n, 1, c]
                step[c] += math.sqrt(du * du + dv * dv)
                dot[c] += (uv[n, 0, c] - ust[n, 0, c]) * e0l[n, 0, c] \
                    + (uv[n, 1, c] - ust[n, 1, c]) * e0l[n, 1, c]
                pu, pv = uv[n, 0, c] - u0[c], uv[n, 1, c] - v0[c]
                far[c] = _max_nan(far[c], pu * pu + pv * pv)
                iuv[n, 0, c], iuv[n, 1, c] = uv[n, 0, c], uv[n, 1, c]
        for c in range(W):
            accs[_ILEN, c] = accs[_ILEN, c] + step[c]
            accs[_IOVER, c] = _max_nan(accs[_IOVER, c], -dot[c] / consts[_E00, c])
            accs[_IEXC, c] = _max_nan(accs[_IEXC, c], math.sqrt(far[c]))

        # the error and the tests before moving
        for q in range(m):
            for c in range(W):
                e[q, c] = sst[q, c] - s[q, c]
        for c in range(W):
            enorm[c] = e[0, c] * e[0, c]
        for q in range(1, m):
            for c in range(W):
                enorm[c] += e[q, c] * e[q, c]
        for c in range(W):
            en = math.sqrt(enorm[c])
            code = MAX_ITER if kk[c] >= nit[c] else RUNNING
            code = CONVERGED if en < consts[_ETERM, c] else code
            code = LEFT if fov_fail and not visible[c] else code
            code = DIVERGED if not math.isfinite(en) else code
            code = BEHIND if zmin[c] <= 0 else code
            enorm[c], end[c] = en, code

        # the command: v = gain * pinv(J) e for the policy's J
        if policy != DESIRED:
            for n in range(N):
                for c in range(W):
                    iz[n, c] = 1.0 / P_c[n, 2, c] if depth == TRUE else \
                        izf[n, c] if depth == CONSTANT else izl[n, c]
            _point_rows(s, iz, mf, mu, mv, J)
        if policy == MEAN:
            for q in range(m):
                for j in range(6):
                    for c in range(W):
                        M[q, j, c] = 0.5 * (J[q, j, c] + Ls[q, j, c])
        _solve_normal(A, e, G, v, ratio)
        if policy == SECOND_ORDER:
            for i in range(6):
                for c in range(W):
                    t1[c] = 0.0
                for q in range(m):
                    for c in range(W):
                        t1[c] += Ps[i, q, c] * e[q, c]
                for c in range(W):
                    v[i, c] = 0.5 * (v[i, c] + t1[c])
        for c in range(W):
            singular[c] = not ratio[c] > consts[_RATIO, c]
        if first:  # step 0: the exact condition number's test too (`law.singularity`)
            _exact_cond(A, jX, ja, jg, jt, jcs, jsn, jbad, jc)
            for c in range(W):
                singular[c] |= jc[c] > consts[_CLIM, c]
        for j in range(6):
            for c in range(W):
                v[j, c] *= consts[_GAIN + j, c]
                singular[c] |= not math.isfinite(v[j, c])
        if limit_speed:
            for c in range(W):
                t1[c] = v[0, c] * v[0, c]
            for j in range(1, 6):
                for c in range(W):
                    t1[c] += v[j, c] * v[j, c]
            for c in range(W):
                speed = math.sqrt(t1[c])
                t1[c] = _min_nan(1.0, consts[_VMAX, c] / (speed if speed > 0 else 1.0))
            for j in range(6):
                for c in range(W):
                    v[j, c] *= t1[c]
        # the jitter sums (`metric_kernels.jitter_one`) of a moving step, else no motion
        for c in range(W):
            code = SINGULAR if end[c] == RUNNING and singular[c] else end[c]
            end[c] = code
            moving[c] = code == RUNNING
            t1[c], t2[c] = 0.0, 0.0
        for j in range(3):
            for c in range(W):
                d = v[j, c] - jvl[j, c]
                t1[c] += d * d
                d = v[j + 3, c] - jvl[j + 3, c]
                t2[c] += d * d
        for c in range(W):
            go = moving[c]
            later = go and accs[_JN, c] > 0
            accs[_JT, c] = accs[_JT, c] + t1[c] if later else accs[_JT, c]
            accs[_JR, c] = accs[_JR, c] + t2[c] if later else accs[_JR, c]
            accs[_JN, c] = accs[_JN, c] + 1.0 if go else accs[_JN, c]
        for j in range(6):
            for c in range(W):
                go = moving[c]
                jvl[j, c] = v[j, c] if go else jvl[j, c]
                v[j, c] = v[j, c] if go else 0.0

        # move, learn, and the tests after the motion
        if delta:
            _compose_delta(Tl, v, Tn)
        else:
            _compose_exp(Tl, v, Tn, t1, t2)
        if depth == ESTIMATE:
            for n in range(N):
                for c in range(W):
                    Z = P_c[n, 2, c]
                    rel = abs(1.0 / izl[n, c] - Z) / Z
                    accs[_DERR, c] = rel if n == 0 else _max_nan(accs[_DERR, c], rel)
            _estimate(uvp, s, vpl, mf, mu, mv, izl)
            for n in range(N):
                for c in range(W):
                    uvp[n, 0, c], uvp[n, 1, c] = s[2 * n, c], s[2 * n + 1, c]
            for j in range(6):
                for c in range(W):
                    vpl[j, c] = v[j, c]
        for c in range(W):
            dx = Tn[0, 3, c] - consts[_CX, c]
            dy = Tn[1, 3, c] - consts[_CY, c]
            dz = Tn[2, 3, c] - consts[_CZ, c]
            astray = not math.sqrt(dx * dx + dy * dy + dz * dz) < consts[_FAR, c]
            end[c] = DIVERGED if moving[c] and astray else end[c]
            dx, dy, dz = Tn[0, 3, c] - Tl[0, 3, c], Tn[1, 3, c] - Tl[1, 3, c], \
                Tn[2, 3, c] - Tl[2, 3, c]
            accs[_PATH, c] += math.sqrt(dx * dx + dy * dy + dz * dz)
            accs[_DEV, c] = _max_nan(accs[_DEV, c], _deviation(Tn, consts, c))
        Tl, Tn = Tn, Tl

        # episodes that ended (or reached k1) hand their lane to the next one waiting
        for c in range(W):
            b = lane[c]
            if b < 0:
                continue
            done = end[c] != RUNNING
            if done:
                end_out[b], step_out[b], enorm_out[b] = end[c], kk[c], enorm[c]
            if not done and kk[c] + 1 < k1:
                kk[c] += 1
                continue
            _store(c, b, ep, ln, Tl, depth, first, jc)
            lane[c] = -1
            active -= 1
            if nxt < B:
                b = ep.todo[nxt]
                _load(c, b, ep, ln, Tl, policy, depth)
                lane[c], kk[c], nxt, active = b, k0, nxt + 1, active + 1


_STEPS_SIGNATURE = numba.void(
    numba.int64, numba.int64, numba.int64, numba.int64, numba.boolean, numba.boolean,
    numba.boolean, numba.boolean, numba.boolean,
    _A3, _A3, _A2, _A2, _A3, _A2, _A2, _I1, numba.uint64[::1],
    _A2, _A3, _A3, _A2, _A3, _A2, _A3, _A3,
    _A1, _A1, _A1, _I1, _A1, _A1, _A1, _A2, _A1, _A1, _A1, _A1, _A1,
    _I1, _I1, _A1, _I1, _A3, _A1, _A1)


def _interpreted_s(k0, k1, policy, depth, noisy, limit, fov, delta, first, T, P_w, *rest
                   ) -> float:
    """The interpreted steps' time: at most k1 - k0 steps of each episode's points (and step
    0's Jacobi sweeps)."""
    return _OP_S * 100 * P_w.shape[0] * P_w.shape[1] * (max(0, k1 - k0) + 20 * first)


@_compile(_STEPS_SIGNATURE, compile_s=26, interpreted_s=_interpreted_s)
def point_ibvs_steps(k0, k1, policy, depth, noisy, limit_speed, fov_fail, delta, first,
                     T, P_w, cams, s_star, uv_star, gain, num, niter, seeds,
                     inv_z_fixed, L_star, pinv_star, inv_z, uv_prev, v_prev, img_uv, img_e0,
                     path_length, retreat, min_depth, first_left, img_len, img_over, img_exc,
                     jit_v, jit_t, jit_r, jit_n, depth_err, path_dev,
                     end_out, step_out, enorm_out, todo, uv0, jcond, final_err):
    """Steps k0 .. k1-1 of point IBVS for every episode b, each to its end (see the module
    docstring), `LANES` episodes side by side; in place on the pose T (B, 4, 4), the
    estimator's state and the accumulators.

    policy, depth: `CURRENT`.., `TRUE`..; noisy, limit_speed: the engine's batch flags; fov_fail:
    `controller.fov = "fail"`; delta: first-order motion; first: k0 = 0, k1 = 1, step 0 with
    its exact condition number and the image path's start. P_w (B, N, 3); cams (B, 8): the true
    camera's f', u0, v0, width, height and the model's f', u0, v0; s_star (B, 2N); uv_star,
    img_e0 (B, N, 2): desired and initial-error pixels; gain (B, 6); num (B, 17): vmax, eterm,
    sigma, cond_limit⁻², diverge_limit, the target centroid (3), its initial depth z0, the
    initial squared pixel error, path_deviation's segment (the camera's initial and desired
    positions, 6) and cond_limit; inv_z_fixed (B, N): a constant depth's 1/Z; L_star (B, 2N, 6),
    pinv_star (B, 6, 2N): the desired Jacobian and pseudo-inverse; inv_z, uv_prev, v_prev: the
    estimator's state; img_uv (B, N, 2), jit_v (B, 6) and the (B,) accumulators of
    `engine.Tracks` (its `image` and `jitter` parts). Out: each episode's status (RUNNING if
    it runs past k1), the step it ended at and its error norm there. todo: the episodes that
    run (the others' numbers are left as they are); with `first`, uv0 (B, N, 2), img_e0 and
    num's initial squared error are written (the image path's start) and jcond (B,), the
    exact condition number of the matrix step 0 inverted (`linalg.condition_number`);
    final_err (B,): each episode's final pixel error (the engine's `final_err_px`).
    """
    ep = _Episodes(T, P_w, cams, s_star, uv_star, gain, num, niter, seeds, inv_z_fixed, L_star,
                   pinv_star, inv_z, uv_prev, v_prev, img_uv, img_e0, path_length, retreat,
                   min_depth, first_left, img_len, img_over, img_exc, jit_v, jit_t, jit_r,
                   jit_n, depth_err, path_dev, todo, uv0, jcond, final_err)
    _lane_steps(LANES, k0, k1, (policy, depth, noisy, limit_speed, fov_fail, delta, first), ep,
                end_out, step_out, enorm_out)


@_compile(_STEPS_SIGNATURE, compile_s=15, interpreted_s=_interpreted_s)
def point_ibvs_steps_few(k0, k1, policy, depth, noisy, limit_speed, fov_fail, delta,
                         first, T, P_w, cams, s_star, uv_star, gain, num, niter, seeds,
                         inv_z_fixed, L_star, pinv_star, inv_z, uv_prev, v_prev, img_uv,
                         img_e0, path_length, retreat, min_depth, first_left, img_len,
                         img_over, img_exc, jit_v, jit_t, jit_r, jit_n, depth_err, path_dev,
                         end_out, step_out, enorm_out, todo, uv0, jcond, final_err):
    """`point_ibvs_steps` for a batch of fewer than `LANES` episodes, on as many lanes: its own
    kernel, so that a run of large batches compiles only the constant-width one (26 s, against
    40 s for both) and a batch of one episode does not step 64 lanes. The lanes are
    independent: their count changes no episode's numbers (`tests/test_fused.py`)."""
    ep = _Episodes(T, P_w, cams, s_star, uv_star, gain, num, niter, seeds, inv_z_fixed, L_star,
                   pinv_star, inv_z, uv_prev, v_prev, img_uv, img_e0, path_length, retreat,
                   min_depth, first_left, img_len, img_over, img_exc, jit_v, jit_t, jit_r,
                   jit_n, depth_err, path_dev, todo, uv0, jcond, final_err)
    _lane_steps(P_w.shape[0], k0, k1, (policy, depth, noisy, limit_speed, fov_fail, delta,
                                       first), ep,
                end_out, step_out, enorm_out)


@dataclass(frozen=True)
class PointSteps:
    """The compiled steps of one point-IBVS law (`point_ibvs_steps`): its feature stack, Jacobian
    policy and depth source codes, and the options' motion and field-of-view rule. Called by the
    engine as stepper(k0, k1, ep, tracks, state, noisy, limit_speed) -> (status (B,), step
    (B,), enorm (B,)), in place on `tracks` (`engine.Tracks`) and the law's `state`."""

    features: object
    policy: int
    depth: int
    delta: bool
    fov_fail: bool
    step0: bool = False
    """Whether it runs step 0 too (`engine.simulate` then hands it every step): its exact
    condition number compiled (`_exact_cond`, `jacobi.singular_values`' own arithmetic), for
    matrices of at most `linalg.JACOBI_ROWS` rows (beyond them the generic step's LAPACK) and
    a depth source with no step-0 rule of its own (the estimator learns from step 0's motion:
    the generic step 0 for it)."""

    def __call__(self, k0: int, k1: int, ep, tracks, state, noisy: bool, limit_speed: bool):
        B, N = ep.size, ep.P_w.shape[1]
        c, own = c_array, _owned
        cam, model = ep.cam, ep.cam_model
        t, im, jt = tracks, tracks.image, tracks.jitter
        first = k0 == 0
        t.final_err_px = np.full(B, np.nan)
        if first:  # the image path's start and the exact condition number: the kernel's
            im.uv, im.e0, im.e00 = np.zeros((B, N, 2)), np.zeros((B, N, 2)), np.zeros(B)
            im.uv0, im.u0, im.v0 = np.zeros((B, N, 2)), c(cam.u0), c(cam.v0)
            t.max_jcond = np.full(B, np.nan)
        cams = np.stack([cam.fpix, cam.u0, cam.v0, cam.width, cam.height, model.fpix,
                         model.u0, model.v0], axis=1)
        num = np.concatenate([np.stack([ep.vmax, ep.eterm, ep.sigma, ep.cond_limit ** -2,
                                        ep.diverge_limit], axis=1), tracks.centroid,
                              np.stack([tracks.z0, im.e00], axis=1),
                              tracks.segment.reshape(B, 6), ep.cond_limit[:, None]], axis=1)
        dummy2, dummy3 = np.zeros((1, 1)), np.zeros((1, 1, 1))
        fp = ep.feature_params
        fixed = c(self.features.depth_constant(fp.depth)[0]) if self.depth == CONSTANT \
            else dummy2
        est = state.depth if self.depth == ESTIMATE else None
        if est is not None:
            est.inv_z, est.uv_prev, est.v_prev = own(est.inv_z), own(est.uv_prev), \
                own(est.v_prev)
        for part, names in ((t, ("T", "path_length", "retreat", "min_depth", "depth_err",
                                 "path_deviation")),
                            (im, ("length", "over", "exc", "uv")),
                            (jt, ("v_prev", "sum_t", "sum_r", "moves"))):
            for name in names:
                setattr(part, name, own(getattr(part, name)))
        t.first_left_image = np.array(t.first_left_image, dtype=np.int64, order="C")
        end, step, enorm = np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int64), \
            np.empty(B)
        steps = point_ibvs_steps if B >= LANES else point_ibvs_steps_few
        uv0, jcond = (im.uv0, t.max_jcond) if first else (np.zeros((1, 1, 1)), np.zeros(1))
        args = (t.T, c(ep.P_w), cams, c(fp.s_star.s), c(ep.uv_star), c(ep.gain), num,
                np.array(ep.niter, dtype=np.int64, order="C"),
                np.ascontiguousarray(ep.seeds, dtype=np.uint64), fixed,
                dummy3 if state.L_star is None else c(state.L_star),
                dummy3 if state.pinv_star is None else c(state.pinv_star),
                dummy2 if est is None else est.inv_z, dummy3 if est is None else est.uv_prev,
                dummy2 if est is None else est.v_prev, im.uv, im.e0 if first else c(im.e0),
                t.path_length, t.retreat, t.min_depth, t.first_left_image, im.length,
                im.over, im.exc, jt.v_prev, jt.sum_t, jt.sum_r, jt.moves, t.depth_err,
                t.path_deviation, end, step, enorm)
        flags = (self.policy, self.depth, noisy, limit_speed, self.fov_fail, self.delta)
        todo = np.arange(B)
        if first:  # step 0 of every episode side by side, then the others from step 1 on
            steps(0, 1, *flags, True, *args, todo, uv0, jcond, t.final_err_px)
            k0, todo = 1, np.flatnonzero(end == RUNNING)
        steps(k0, k1, *flags, False, *args, todo, uv0, jcond, t.final_err_px)
        if first:
            im.e00 = num[:, 9].copy()
        return end, step, enorm


def _owned(x: np.ndarray) -> np.ndarray:
    """A float64, C-contiguous copy of x that the kernel may write (x may share memory with
    other arrays of the state, such as the first and the latest image positions)."""
    return np.array(x, dtype=np.float64, order="C")


class PointKernel:
    """The compiled steps the IBVS law type registers for the point feature
    (`control.law.CompiledSteps`): a stepper for a law's policy and depth source, or None
    where the kernel has no code for one of them (the generic step then)."""

    def stepper(self, law, ep, options) -> PointSteps | None:
        code, depth = POLICIES.get(law.policy.name), DEPTHS.get(type(law.depth))
        if code is None or depth is None or options.motion not in ("exp", "delta") \
                or 2 * ep.P_w.shape[1] < 6 \
                or getattr(law, "trajectory", None) is not None \
                or getattr(law, "axes", None) is not None:
            # the wide (fewer than three points) solve, a trajectory of the desired features
            # (`control.trajectory`: these steps know only a still goal), or a subset of the
            # axes (`controller.axes`): the generic step
            return None
        return PointSteps(law.features, code, depth, options.motion == "delta",
                          options.fov == "fail",
                          step0=depth != ESTIMATE and 2 * ep.P_w.shape[1] <= JACOBI_ROWS)


POINT_STEPS = PointKernel()
