"""Compiled running accumulators of the per-episode metrics (`common.metrics`): one pass per step.

In numpy the image-path and jitter metrics are some thirty elementwise passes over the episode
axis per step, which would add about a third to a point-IBVS step; here they are one loop over
the episodes, each summing its own points and velocity components in a fixed order, so an
episode's values are the same bits in any batch. A maximum propagates NaN, as `np.maximum`
does: an episode whose projection is not finite has no defined excursion or overshoot. Compiled
and cached as `vsexp.geometry.kernels` compiles its own.
"""

from __future__ import annotations

import math

import numba

from vsexp.geometry.kernels import _compile

_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]


@numba.njit(inline="always")
def _max_nan(current, x):
    """max(current, x) with NaN winning, as np.maximum."""
    if current != current or x != x:
        return math.nan
    return x if x > current else current


@_compile(numba.void(_A3, _A3, _A3, _A3, _A1, _A1, _A1, _A1, _A1, _A1))
def image_path_step(uv, uv_prev, uv_star, e0, e00, u0, v0, length, over, excursion):
    """One step of the image-path accumulators, in place, per episode b.

    uv, uv_prev (B, N, 2): the target points' true pixels now and at the previous step (the same
    array at step 0); uv_star (B, N, 2) the desired ones; e0 (B, N, 2) and e00 (B,): the initial
    error uv(0) - uv_star and its squared norm; u0, v0 (B,) the principal point. Adds the step's
    image path length Σ_i |uv_i - uv_prev_i| to `length`, raises `over` to -<e, e0> / e00 and
    `excursion` to max_i |uv_i - (u0, v0)|.
    """
    B, N = uv.shape[0], uv.shape[1]
    for b in range(B):
        step, dot, far = 0.0, 0.0, 0.0
        for i in range(N):
            du, dv = uv[b, i, 0] - uv_prev[b, i, 0], uv[b, i, 1] - uv_prev[b, i, 1]
            step += math.sqrt(du * du + dv * dv)
            dot += (uv[b, i, 0] - uv_star[b, i, 0]) * e0[b, i, 0] + \
                (uv[b, i, 1] - uv_star[b, i, 1]) * e0[b, i, 1]
            pu, pv = uv[b, i, 0] - u0[b], uv[b, i, 1] - v0[b]
            far = _max_nan(far, pu * pu + pv * pv)  # squared: sqrt is monotone, taken once
        length[b] += step
        over[b] = _max_nan(over[b], -dot / e00[b])
        excursion[b] = _max_nan(excursion[b], math.sqrt(far))


@_compile(numba.void(_A2, _A2, numba.boolean[::1], _A1, _A1, _A1))
def jitter_step(v, v_prev, moving, moves, sum_t, sum_r):
    """One step of the velocity-jitter sums, in place: for each moving episode b after its first
    move, adds |Δv|² of the translation (v[:3]) to sum_t and of the rotation (v[3:]) to sum_r;
    counts the move in `moves` and keeps v as v_prev."""
    B = v.shape[0]
    for b in range(B):
        if moving[b]:
            if moves[b] > 0:
                t, r = 0.0, 0.0
                for j in range(3):
                    d = v[b, j] - v_prev[b, j]
                    t += d * d
                    d = v[b, j + 3] - v_prev[b, j + 3]
                    r += d * d
                sum_t[b] += t
                sum_r[b] += r
            moves[b] += 1.0
            for j in range(6):
                v_prev[b, j] = v[b, j]
