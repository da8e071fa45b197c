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

from vsexp.geometry.kernels import _OP_S, _compile

_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]


@numba.njit(inline="always")
def _max_nan(current, x):
    """max(current, x) with NaN winning, as np.maximum."""
    if current != current or x != x:
        return math.nan
    return x if x > current else current


@numba.njit(inline="always")
def _min_nan(current, x):
    """min(current, x) with NaN winning, as np.minimum."""
    if current != current or x != x:
        return math.nan
    return x if x < current else current


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def image_path_one(uv, uv_prev, uv_star, e0, e00, u0, v0, length, over, excursion):
    """One episode of `image_path_step` on its own arrays (N, 2) and numbers: returns the new
    (length, over, excursion). The fused steps (`vsexp.control.fused`) restate it per lane
(their lane loops vectorise across episodes)."""
    step, dot, far = 0.0, 0.0, 0.0
    for i in range(uv.shape[0]):
        du, dv = uv[i, 0] - uv_prev[i, 0], uv[i, 1] - uv_prev[i, 1]
        step += math.sqrt(du * du + dv * dv)
        dot += (uv[i, 0] - uv_star[i, 0]) * e0[i, 0] + (uv[i, 1] - uv_star[i, 1]) * e0[i, 1]
        pu, pv = uv[i, 0] - u0, uv[i, 1] - v0
        far = _max_nan(far, pu * pu + pv * pv)  # squared: sqrt is monotone, taken once
    return length + step, _max_nan(over, -dot / e00), _max_nan(excursion, math.sqrt(far))


@_compile(numba.void(_A3, _A3, _A3, _A3, _A1, _A1, _A1, _A1, _A1, _A1), compile_s=1,
          interpreted_s=lambda uv, *rest: _OP_S * 15 * uv.shape[0] * uv.shape[1])
def image_path_step(uv, uv_prev, uv_star, e0, e00, u0, v0, length, over, excursion):
    """One step of the image-path accumulators, in place, per episode b.

    uv, uv_prev (B, N, 2): the target points' true pixels now and at the previous step (the same
    array at step 0); uv_star (B, N, 2) the desired ones; e0 (B, N, 2) and e00 (B,): the initial
    error uv(0) - uv_star and its squared norm; u0, v0 (B,) the principal point. Adds the step's
    image path length Σ_i |uv_i - uv_prev_i| to `length`, raises `over` to -<e, e0> / e00 and
    `excursion` to max_i |uv_i - (u0, v0)|.
    """
    for b in range(uv.shape[0]):
        length[b], over[b], excursion[b] = image_path_one(
            uv[b], uv_prev[b], uv_star[b], e0[b], e00[b], u0[b], v0[b], length[b], over[b],
            excursion[b])


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def jitter_one(v, v_prev, moves, sum_t, sum_r):
    """One moving step of one episode of `jitter_step`: v, v_prev (6,); returns the new
    (moves, sum_t, sum_r) and keeps v in v_prev. The fused steps restate it per lane."""
    if moves > 0:
        t, r = 0.0, 0.0
        for j in range(3):
            d = v[j] - v_prev[j]
            t += d * d
            d = v[j + 3] - v_prev[j + 3]
            r += d * d
        sum_t += t
        sum_r += r
    for j in range(6):
        v_prev[j] = v[j]
    return moves + 1.0, sum_t, sum_r


@_compile(numba.void(_A2, _A2, numba.boolean[::1], _A1, _A1, _A1), compile_s=1,
          interpreted_s=lambda v, *rest: _OP_S * 15 * v.shape[0])
def jitter_step(v, v_prev, moving, moves, sum_t, sum_r):
    """One step of the velocity-jitter sums, in place: for each moving episode b after its first
    move, adds |Δv|² of the translation (v[:3]) to sum_t and of the rotation (v[3:]) to sum_r;
    counts the move in `moves` and keeps v as v_prev."""
    for b in range(v.shape[0]):
        if moving[b]:
            moves[b], sum_t[b], sum_r[b] = jitter_one(v[b], v_prev[b], moves[b], sum_t[b],
                                                      sum_r[b])
