"""Fused steps of point IBVS with a serial arm between the law and the camera
(`control.arm_law`): the lanes of `control.fused` with the arm's step in place of the
free-flying camera's motion.

A Panda step in the generic loop is the engine's generic step of point IBVS around the arm's
compiled step (`arm_kernels.arm_step`): here one compiled call runs every episode, for as many
steps as the engine asks, to its end, `LANES` episodes side by side as `control.fused` does.
The point-IBVS part of a lane step is `fused._lane_steps`' own text (observation, metrics,
error, tests, command, speed limit, jitter, depth estimator) with its primitives imported; the
motion is the arm's: each lane's joints after the commanded twist and its camera motion D by
`arm_kernels.step_one` (the generic arm step's own per-episode code: the same bits), then the
arm's statuses (`unreachable`, `arm_singular`, `joint_limit`, in `ArmLaw.halted`'s order and by
its rule: the bounds on cond², the exact condition number by `jacobi.singular_values` where
they straddle the limit), T ← T D, and the arm's metric accumulators (`ArmLaw.moved`,
`own_metrics`).

It enters through the law seam: `arm_law.with_arm` binds `ARM_STEPS` to the arm law
(`Law.compiled`), and its stepper exists exactly where the inner law's own compiled steps are
the point-IBVS ones (`fused.POINT_STEPS`) and would serve it (`fused.PointKernel.stepper`: a
policy, depth source and motion the lanes know); None otherwise (the generic step). No lane
reads another's numbers, so results are bit-identical across batch cuts and lane positions;
against the generic step they are the same bits without noise (T ← T D is `ArmLaw.compose`'s
product in both), and with noise agree to rounding (libm's log and cos against numpy's, as in
`control.fused`: `ARM_TOLERANCE`), which an episode clamped at a joint limit, its step not
smooth in the joints, may carry further (`tests/test_fused_arm.py`).

Measured (B = 8192, one core of the loaded 2-core machine, CPU time, 2026-12-25): 1.1-1.2 us
an episode-step against free-flying point IBVS's 0.2 us in the same run (0.17-0.19x over
runs; 0.15-0.17x before the Jacobian's lane loops were vectorised, 0.036x on the generic
step), of which the arm's step on the lanes (`arm_kernels.lanes_step`) is some 0.6 us.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from vsexp.common.metrics import CODES
from vsexp.control import arm_kernels
from vsexp.control.fused import (
    _CX,
    _CY,
    _CZ,
    _DERR,
    _DEV,
    _E00,
    _ETERM,
    _FAR,
    _FP,
    _GAIN,
    _HEIGHT,
    _IEXC,
    _ILEN,
    _IOVER,
    _JN,
    _JR,
    _JT,
    _MF,
    _MINZ,
    _MU,
    _MV,
    _N_ACCS,
    _N_CONSTS,
    _NOISE_STREAM,
    _PATH,
    _RATIO,
    _RETREAT,
    _SIGMA,
    _U0,
    _V0,
    _VMAX,
    _WIDTH,
    _Z0,
    BEHIND,
    CONSTANT,
    CONVERGED,
    CURRENT,
    DESIRED,
    DIVERGED,
    ESTIMATE,
    LANES,
    LEFT,
    MAX_ITER,
    MEAN,
    POINT_STEPS,
    RUNNING,
    SECOND_ORDER,
    SINGULAR,
    TRUE,
    _deviation,
    _Episodes,
    _estimate,
    _Lanes,
    _load,
    _normal,
    _owned,
    _point_rows,
    _solve_normal,
    _store,
)
from vsexp.control.metric_kernels import _max_nan, _min_nan
from vsexp.geometry import jacobi
from vsexp.geometry.kernels import _OP_S, _OPTS, _compile, c_array

JOINT_LIMIT, ARM_SINGULAR, UNREACHABLE = (CODES[s] for s in ("joint_limit", "arm_singular",
                                                             "unreachable"))
BOUNDED, MARGIN = 1e8, 1e-6
"""`arm_law._BOUNDED`, `arm_law._MARGIN` (pinned by tests/test_fused_arm.py)."""
ARM_TOLERANCE = 1e-9
"""How far (rtol and atol) the fused arm steps' results may be from the generic step's with
noise: the deviates' libm log and cos against numpy's (rounding, carried by the closed loop);
without noise they are the same bits."""

# per-episode arm numbers: columns of `anum` (B, _N_ARM), rows of the lanes' (_N_ARM, W)
_DAMP, _CLAMP, _REACHED, _LIMIT, _MANIP, _PATH_Q, _MAX_DQ = range(7)
_N_ARM = 7


class _Arm(NamedTuple):
    """The arm's constants: its links (n + 1, 4, 4), joint offsets, lower and upper limits
    (n,), and the damped step's Runge-Kutta steps."""

    links: object
    offset: object
    lo: object
    hi: object
    substeps: object


class _ArmEpisodes(NamedTuple):
    """The episodes' arm arrays: joints q (B, n), flange-to-camera poses (B, 4, 4), numbers
    (B, `_N_ARM`: damping, clamp, reached, cond_limit and the metrics' accumulators: the
    smallest manipulability, the joint path, the largest joint step), joint step limits
    dq_max (B, n)."""

    q: object
    T_f_c: object
    num: object
    dq_max: object


class _ArmLanes(NamedTuple):
    """`_ArmEpisodes` per lane, the lane axis last."""

    q: object
    T_f_c: object
    num: object
    dq_max: object


@numba.njit(**_OPTS)
def _arm_load(c, b, ae, al):
    """Episode b's arm numbers into lane c."""
    for i in range(ae.q.shape[1]):
        al.q[i, c], al.dq_max[i, c] = ae.q[b, i], ae.dq_max[b, i]
    for i in range(4):
        for j in range(4):
            al.T_f_c[i, j, c] = ae.T_f_c[b, i, j]
    for j in range(_N_ARM):
        al.num[j, c] = ae.num[b, j]


@numba.njit(**_OPTS)
def _arm_store(c, b, ae, al):
    """Lane c's arm state back into episode b's arrays (joints, accumulators)."""
    for i in range(ae.q.shape[1]):
        ae.q[b, i] = al.q[i, c]
    for j in (_MANIP, _PATH_Q, _MAX_DQ):
        ae.num[b, j] = al.num[j, c]


@numba.njit(inline="always", **_OPTS)
def _fmin(a, b):
    """numpy's fmin: the smaller, NaN only where both are."""
    return b if a != a else a if b != b else (a if a <= b else b)


@numba.njit(**_OPTS)
def _cond(J, rows, sv):
    """The exact condition number of J (6, n) (`linalg.condition_number`: its singular values by
    `jacobi.singular_values`), inf where J is not finite; rows (6, n, 1), sv (1, 6) scratch."""
    finite = True
    for i in range(6):
        for k in range(J.shape[1]):
            rows[i, k, 0] = J[i, k]
            finite = finite and math.isfinite(J[i, k])
    if not finite:
        return math.inf
    jacobi.singular_values(rows, sv)
    return sv[0, 0] / sv[0, 5]


@numba.njit(inline="always", **_OPTS)
def _lane_steps(W, k0, k1, flags, ep, arm, ae, end_out, step_out, enorm_out):
    """`arm_ibvs_steps` on W lanes: flags its (policy, depth, noisy, limit_speed, fov_fail),
    ep its point-IBVS arrays (`fused._Episodes`), arm the arm's constants (`_Arm`), ae its
    episodes' arrays (`_ArmEpisodes`)."""
    policy, depth, noisy, limit_speed, fov_fail = flags
    B, N = ep.P_w.shape[0], ep.P_w.shape[1]
    m = 2 * N
    end_out[:], step_out[:], enorm_out[:] = RUNNING, k1, np.nan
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
    nj = arm.links.shape[0] - 1
    al = _ArmLanes(np.zeros((nj, W)), np.zeros((4, 4, W)), np.zeros((_N_ARM, W)),
                   np.zeros((nj, W)))
    aq, aTfc, anum, adq = al
    # the arm step's (`arm_kernels.lanes_step`): its scratch, the joints after the step, J_c,
    # the manipulability, the bounds on cond², the camera's motion, whether it left the limits
    LS = arm_kernels.lane_scratch(nj, W)
    qn, Jl, D = np.zeros((nj, W)), np.zeros((6, nj, W)), np.zeros((4, 4, W))
    ml, clo, chi, over = np.zeros(W), np.zeros(W), np.zeros(W), np.zeros(W, np.bool_)
    Jb = np.zeros((6, nj))
    rows, sv = np.zeros((6, nj, 1)), np.zeros((1, 6))  # J_c's rows, its singular values
    # the step's scratch
    P_c, uv, s, e, iz = np.zeros((N, 3, W)), np.zeros((N, 2, W)), np.zeros((m, W)), \
        np.zeros((m, W)), np.zeros((N, W))
    J, M, G, v = np.zeros((m, 6, W)), np.zeros((m, 6, W)), np.zeros((6, 6, W)), np.zeros((6, W))
    zmin, visible, end, enorm = np.zeros(W), np.zeros(W, np.bool_), np.zeros(W, np.int64), \
        np.zeros(W)
    ratio, moving, singular = np.zeros(W), np.zeros(W, np.bool_), np.zeros(W, np.bool_)
    step, dot, far = np.zeros(W), np.zeros(W), np.zeros(W)  # the image path's sums
    t1, t2 = np.zeros(W), np.zeros(W)  # scratch: second-order sums, speed, jitter, sin and cos
    A = J if policy in (CURRENT, SECOND_ORDER) else Ls if policy == DESIRED else M
    nxt, active = 0, 0
    for c in range(W):  # the lanes no episode fills compute on a copy of the first
        b = nxt if nxt < B else 0
        _load(c, b, ep, ln, Tl, policy, depth)
        _arm_load(c, b, ae, al)
        if nxt < B:
            lane[c], kk[c], nxt, active = nxt, k0, nxt + 1, active + 1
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
        for c in range(W):
            end[c] = SINGULAR if end[c] == RUNNING and singular[c] else end[c]
        # the arm's step (`control.arm_law.ArmLaw.halted`): its joints after the twist, the
        # camera's motion, and the arm's own end of an episode
        arm_kernels.lanes_step(arm.links, arm.offset, arm.lo, arm.hi, arm.substeps, aq, aTfc,
                               v, anum[_DAMP], adq, anum[_CLAMP], qn, Jl, ml, clo, chi, D,
                               over, LS)
        for c in range(W):
            manip, c_lo, c_hi, out = ml[c], clo[c], chi[c], over[c]
            anum[_MANIP, c] = _fmin(anum[_MANIP, c], manip)
            limit2 = anum[_LIMIT, c] * anum[_LIMIT, c]
            bad = c_lo <= BOUNDED and c_lo * (1.0 - MARGIN) > limit2
            if not bad and not (c_hi <= BOUNDED and c_hi * (1.0 + MARGIN) <= limit2):
                for j in range(6):
                    for i in range(nj):
                        Jb[j, i] = Jl[j, i, c]
                bad = not _cond(Jb, rows, sv) <= anum[_LIMIT, c]
            for i in range(nj):
                bad = bad or not math.isfinite(qn[i, c])
            code = 0
            code = UNREACHABLE if anum[_REACHED, c] == 0.0 else code
            code = ARM_SINGULAR if code == 0 and bad else code
            code = JOINT_LIMIT if code == 0 and out and anum[_CLAMP, c] == 0.0 else code
            end[c] = code if end[c] == RUNNING and code != 0 else end[c]
        # the jitter sums (`metric_kernels.jitter_one`) of a moving step, else no motion
        for c in range(W):
            code = end[c]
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
        for c in range(W):  # T ← T D, D the arm's motion where moving, else I (`ArmLaw.motion`)
            go = moving[c]
            for i in range(4):
                for j in range(4):
                    D[i, j, c] = D[i, j, c] if go else (1.0 if i == j else 0.0)
        for i in range(4):  # (`ArmLaw.compose`: each entry summed left to right)
            for j in range(4):
                out_ij, d0, d1, d2, d3 = Tn[i, j], D[0, j], D[1, j], D[2, j], D[3, j]
                t0, t1_, t2_, t3 = Tl[i, 0], Tl[i, 1], Tl[i, 2], Tl[i, 3]
                for c in range(W):
                    out_ij[c] = t0[c] * d0[c] + t1_[c] * d1[c] + t2_[c] * d2[c] + t3[c] * d3[c]
        # the arm learns (`ArmLaw.moved`): where the step moved, its joint step and metrics
        for c in range(W):
            went = False
            for j in range(6):
                went = went or v[j, c] != 0.0
            ss, big = 0.0, 0.0
            for i in range(nj):
                d = qn[i, c] - aq[i, c] if went else 0.0
                ss += d * d
                big = _max_nan(big, abs(d)) if i > 0 else abs(d)
                aq[i, c] += d
            anum[_PATH_Q, c] += math.sqrt(ss)
            anum[_MAX_DQ, c] = _max_nan(anum[_MAX_DQ, c], big)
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
            _store(c, b, ep, ln, Tl, depth, False, Tl[0, 0])  # step 0 is the generic's
            _arm_store(c, b, ae, al)
            lane[c] = -1
            active -= 1
            if nxt < B:
                _load(c, nxt, ep, ln, Tl, policy, depth)
                _arm_load(c, nxt, ae, al)
                lane[c], kk[c], nxt, active = nxt, k0, nxt + 1, active + 1



_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]
_I1 = numba.int64[::1]
_SIGNATURE = numba.void(
    numba.int64, numba.int64, numba.int64, numba.int64, numba.boolean, numba.boolean,
    numba.boolean,
    _A3, _A3, _A2, _A2, _A3, _A2, _A2, _I1, numba.uint64[::1],
    _A2, _A3, _A3, _A2, _A3, _A2, _A3, _A3,
    _A1, _A1, _A1, _I1, _A1, _A1, _A1, _A2, _A1, _A1, _A1, _A1, _A1,
    _A3, _A1, _A1, _A1, numba.int64, _A2, _A3, _A2, _A2,
    _I1, _I1, _A1)


def _interpreted_s(k0, k1, policy, depth, noisy, limit, fov, T, P_w, *rest) -> float:
    """The interpreted steps' time: at most k1 - k0 steps of each episode's points and arm."""
    return _OP_S * (100 * P_w.shape[1] + 8000) * P_w.shape[0] * max(0, k1 - k0)


@_compile(_SIGNATURE, compile_s=30, interpreted_s=_interpreted_s)
def arm_ibvs_steps(k0, k1, policy, depth, noisy, limit_speed, fov_fail,
                   T, P_w, cams, s_star, uv_star, gain, num, niter, seeds,
                   inv_z_fixed, L_star, pinv_star, inv_z, uv_prev, v_prev, img_uv, img_e0,
                   path_length, retreat, min_depth, first_left, img_len, img_over, img_exc,
                   jit_v, jit_t, jit_r, jit_n, depth_err, path_dev,
                   links, offset, lo, hi, substeps, q, T_f_c, arm_num, dq_max,
                   end_out, step_out, enorm_out):
    """Steps k0 .. k1-1 of point IBVS on an arm for every episode b, each to its end (the
    module docstring), min(B, `LANES`) episodes side by side; the point-IBVS arguments are
    `fused.point_ibvs_steps`' (without its first-order motion), then the arm's: links
    (n + 1, 4, 4), offset, lo, hi (n,), the damped step's Runge-Kutta steps; per episode its
    joints q (B, n), flange-to-camera pose T_f_c (B, 4, 4), numbers arm_num (B, 7: damping,
    clamp, reached, cond_limit, and the smallest manipulability, joint path and largest joint
    step, updated in place) and joint step limits dq_max (B, n)."""
    ep = _Episodes(T, P_w, cams, s_star, uv_star, gain, num, niter, seeds, inv_z_fixed, L_star,
                   pinv_star, inv_z, uv_prev, v_prev, img_uv, img_e0, path_length, retreat,
                   min_depth, first_left, img_len, img_over, img_exc, jit_v, jit_t, jit_r,
                   jit_n, depth_err, path_dev, np.arange(P_w.shape[0]), np.zeros((1, 1, 1)),
                   np.zeros(1), np.empty(P_w.shape[0]))  # no step 0 here: its outputs unused
    _lane_steps(min(P_w.shape[0], LANES), k0, k1, (policy, depth, noisy, limit_speed, fov_fail),
                ep, _Arm(links, offset, lo, hi, substeps), _ArmEpisodes(q, T_f_c, arm_num, dq_max),
                end_out, step_out, enorm_out)


@dataclass(frozen=True)
class ArmSteps:
    """The compiled steps of one point-IBVS law on an arm (`arm_ibvs_steps`): the inner law's
    point steps (`fused.PointSteps`: its policy, depth source and field-of-view rule) and the
    arm law. Called by the engine as stepper(k0, k1, ep, tracks, state, noisy, limit_speed) ->
    (status (B,), step (B,), enorm (B,)), in place on `tracks` and the arm law's `state`
    (`arm_law.ArmState`, the inner law's within)."""

    point: object
    law: object

    def __call__(self, k0: int, k1: int, ep, tracks, state, noisy: bool, limit_speed: bool):
        from vsexp.control import arm as chain

        B, c, own, pt = ep.size, c_array, _owned, self.point
        arm, p = self.law.arm, state.p
        cam, model = ep.cam, ep.cam_model
        cams = np.stack([cam.fpix, cam.u0, cam.v0, cam.width, cam.height, model.fpix,
                         model.u0, model.v0], axis=1)
        num = np.concatenate([np.stack([ep.vmax, ep.eterm, ep.sigma, ep.cond_limit ** -2,
                                        ep.diverge_limit], axis=1), tracks.centroid,
                              np.stack([tracks.z0, tracks.image.e00], axis=1),
                              tracks.segment.reshape(B, 6), ep.cond_limit[:, None]], axis=1)
        dummy2, dummy3 = np.zeros((1, 1)), np.zeros((1, 1, 1))
        fp, inner = ep.feature_params, state.inner
        fixed = c(pt.features.depth_constant(fp.depth)[0]) if pt.depth == CONSTANT else dummy2
        est = inner.depth if pt.depth == ESTIMATE else None
        if est is not None:
            est.inv_z, est.uv_prev, est.v_prev = own(est.inv_z), own(est.uv_prev), \
                own(est.v_prev)
        t, im, jt = tracks, tracks.image, tracks.jitter
        for part, names in ((t, ("T", "path_length", "retreat", "min_depth", "depth_err",
                                 "path_deviation")),
                            (im, ("length", "over", "exc", "uv")),
                            (jt, ("v_prev", "sum_t", "sum_r", "moves"))):
            for name in names:
                setattr(part, name, own(getattr(part, name)))
        t.first_left_image = np.array(t.first_left_image, dtype=np.int64, order="C")
        anum = np.stack([p.damping, p.clamp.astype(float), state.reached.astype(float),
                         ep.cond_limit, state.min_manip, state.joint_path, state.max_dq],
                        axis=1)
        q = own(state.q)
        end, step, enorm = np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int64), \
            np.empty(B)
        arm_ibvs_steps(
            k0, k1, pt.policy, pt.depth, noisy, limit_speed, pt.fov_fail,
            t.T, c(ep.P_w), cams, c(fp.s_star.s), c(ep.uv_star), c(ep.gain), num,
            np.array(ep.niter, dtype=np.int64, order="C"),
            np.ascontiguousarray(ep.seeds, dtype=np.uint64), fixed,
            dummy3 if inner.L_star is None else c(inner.L_star),
            dummy3 if inner.pinv_star is None else c(inner.pinv_star),
            dummy2 if est is None else est.inv_z, dummy3 if est is None else est.uv_prev,
            dummy2 if est is None else est.v_prev, im.uv, c(im.e0),
            t.path_length, t.retreat, t.min_depth, t.first_left_image, im.length, im.over,
            im.exc, jt.v_prev, jt.sum_t, jt.sum_r, jt.moves, t.depth_err, t.path_deviation,
            c(arm.links), c(arm.offset), c(arm.qlim[0]), c(arm.qlim[1]), chain.SUBSTEPS,
            q, c(p.T_f_c), anum, c(p.dq_max), end, step, enorm)
        state.q = q
        state.min_manip, state.joint_path, state.max_dq = (anum[:, j].copy() for j in
                                                           (_MANIP, _PATH_Q, _MAX_DQ))
        return end, step, enorm


class ArmKernel:
    """The compiled steps `arm_law.with_arm` binds to an arm law (`control.law.CompiledSteps`):
    a stepper where the inner law is served by the point-IBVS steps (`fused.POINT_STEPS`) and
    they know its policy and depth source, None otherwise (the generic step then)."""

    def stepper(self, law, ep, options) -> ArmSteps | None:
        inner = law.inner
        if getattr(inner, "compiled", None) is not POINT_STEPS or options.motion != "exp" \
                or getattr(inner, "halted", None) is not None:
            return None
        point = POINT_STEPS.stepper(inner, ep, options)
        return None if point is None else ArmSteps(point, law)


ARM_STEPS = ArmKernel()
