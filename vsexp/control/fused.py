"""Fused steps of point IBVS: many steps of one episode per compiled call, all in cache.

The engine's generic step (`control.engine`) makes some hundred passes over batch-length arrays
per step (observe, the law's error and command, the speed limit, the motion, the metrics, the
statuses), and at B = 1 each pass is a Python call. Here one compiled loop runs each episode,
for as many steps as the engine asks, to its end: projection, interaction matrix (Eq. 15.6),
normal equations and their LDLᵀ solve, speed limit, pose update, metric accumulators and
termination tests, with the episode's few hundred bytes of state in registers and L1.

It enters through the feature seam: `PointFeature.fused()` names "points" (`KERNELS`); the IBVS law
(`control.ibvs.IBVSLaw.fused`) asks it for a stepper for its Jacobian policy and depth source,
and the engine runs the steps it may hand over (summary-only recording, after step 0) through
that stepper, without naming a law or a feature. Policies and depth sources the kernel does
not know get None, and so the generic step. `control.ibvs` imports this module, so a worker
forked from a process that imported the law starts with the kernel loaded.

Twins, pinned by `tests/test_fused.py` (the fused path against the generic one in the same
run): the projection, the pose update and the metric accumulators are the very functions the
generic kernels call (`kernels.view_one`, `kernels.compose_exp_one`,
`metric_kernels.image_path_one`, `metric_kernels.jitter_one`); the rest restates, operation for
operation, numpy code of the generic step: `rng.normal`, `kernels.point_jacobian`,
`solve.pinv_apply` (`kernels.solve_normal`'s sums and `_ldl_tile`), `control.depth`'s
estimator, `se3.delta`, and the engine's tests. Each episode's arithmetic is its own, so results
are bit-identical across batch cuts; against the generic step they agree to rounding (the
transcendental functions of the noise and numpy's summation in `@` and in sums over more than
`solve._LONG` terms may differ in the last bits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from vsexp.control.metric_kernels import _max_nan, image_path_one, jitter_one
from vsexp.features.depth import ConstantDepth, TrueDepth
from vsexp.features.points import EstimatedDepth
from vsexp.geometry.kernels import _compile, c_array, compose_exp_one, view_one

# the engine's status codes (`metrics.ENGINE_STATUSES`), written out: numba freezes globals
# into the cached code, keyed by this file alone (a test pins them equal)
RUNNING, CONVERGED, MAX_ITER, DIVERGED, BEHIND, LEFT, SINGULAR = range(7)
CURRENT, DESIRED, MEAN, SECOND_ORDER = range(4)
"""Jacobian policies (`control.ibvs.JACOBIANS`; each policy class names its `kernel_code`)."""
TRUE, CONSTANT, ESTIMATE = range(3)
"""Depth sources, by class in `DEPTHS`."""
DEPTHS = {TrueDepth: TRUE, ConstantDepth: CONSTANT, EstimatedDepth: ESTIMATE}
MIN_FLOW_SQ = 1e-12
"""`control.depth.MIN_FLOW_SQ`, written out (pinned by a test), for the reason above."""
_NOISE_STREAM = 1
"""`engine._NOISE_STREAM`: the stream of the pixel noise on the target points (pinned)."""

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_OPTS = {"nogil": True, "boundscheck": False, "error_model": "numpy"}


@numba.njit(**_OPTS)
def _min_nan(current, x):
    """min(current, x) with NaN winning, as np.minimum."""
    if current != current or x != x:
        return np.nan
    return x if x < current else current


@numba.njit(**_OPTS)
def _mix(x):
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


@numba.njit(**_OPTS)
def _uniform(seed, counter):
    """`rng._uniform` for one (seed, counter)."""
    x = _mix(_mix(seed + _GOLDEN) ^ (counter * _GOLDEN + _GOLDEN))
    return (np.float64(x >> np.uint64(11)) + 0.5) * (1.0 / 2**53)


@numba.njit(**_OPTS)
def _normal(seed, base, q):
    """Deviate q of `rng.normal` at counter base (the step's and stream's offset)."""
    u1 = _uniform(seed, base + np.uint64(2) * q)
    u2 = _uniform(seed, base + np.uint64(2) * q + np.uint64(1))
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2 * math.pi * u2)


@numba.njit(**_OPTS)
def _solve_normal(M, e, G, x):
    """`solve.pinv_apply` for one tall episode: x (n,) = (Mᵀ M)⁻¹ Mᵀ e for M (m, n), e (m,),
    by LDLᵀ in `kernels.solve_normal`'s order of operations; G (n, n) is scratch. Returns the
    conditioning ratio (smallest pivot over largest diagonal entry)."""
    m, n = M.shape
    for i in range(n):
        for j in range(i + 1):
            g = 0.0
            for q in range(m):
                g += M[q, i] * M[q, j]
            G[i, j] = g
        r = 0.0
        for q in range(m):
            r += M[q, i] * e[q]
        x[i] = r
    scale = G[0, 0]
    for i in range(1, n):
        if not scale >= G[i, i] and scale == scale:
            scale = G[i, i]
    lo = np.inf
    for j in range(n):
        d = G[j, j]
        for q in range(j):
            d -= G[j, q] * G[j, q] * G[q, q]
        if not lo <= d and lo == lo:
            lo = d
        if not d > 0.0:
            d = np.nan
        G[j, j] = d
        for i in range(j + 1, n):
            gij = G[i, j]
            for q in range(j):
                gij -= G[i, q] * G[q, q] * G[j, q]
            G[i, j] = gij / d
    ratio = lo / scale if scale > 0.0 else np.nan
    for i in range(n):
        for q in range(i):
            x[i] -= G[i, q] * x[q]
    for i in range(n):
        x[i] /= G[i, i]
    for i in range(n - 1, -1, -1):
        for q in range(i + 1, n):
            x[i] -= G[q, i] * x[q]
    return ratio


@numba.njit(**_OPTS)
def _point_rows(s, inv_z, fp, u0, v0, J):
    """`kernels.point_jacobian` for one episode: pixels s (2N,) as (u1, v1, ...), inverse depths
    (N,) -> J (2N, 6)."""
    for n in range(inv_z.shape[0]):
        iz = inv_z[n]
        u, v = s[2 * n] - u0, s[2 * n + 1] - v0
        uvf = u * v / fp
        r, t = J[2 * n], J[2 * n + 1]
        r[0], t[0] = -fp * iz, 0.0
        r[1], t[1] = 0.0, -fp * iz
        r[2], t[2] = u * iz, v * iz
        r[3], t[3] = uvf, fp + v * v / fp
        r[4], t[4] = -(fp + u * u / fp), -uvf
        r[5], t[5] = v, -u


@numba.njit(**_OPTS)
def _estimate(uv_prev, s, v, fp, u0, v0, inv_z):
    """`control.depth.estimate_inverse_depth` for one episode, in place on inv_z (N,): pixels
    uv_prev (N, 2) and s (2N,) at steps k-1 and k, velocity v (6,) between them."""
    for n in range(inv_z.shape[0]):
        up, vp = uv_prev[n, 0] - u0, uv_prev[n, 1] - v0
        uvf = up * vp / fp
        a_u = -fp * 1.0 * v[0] + 0.0 * v[1] + up * 1.0 * v[2]
        a_v = 0.0 * v[0] + -fp * 1.0 * v[1] + vp * 1.0 * v[2]
        b_u = (s[2 * n] - uv_prev[n, 0]) - (uvf * v[3] + -(fp + up * up / fp) * v[4] + vp * v[5])
        b_v = (s[2 * n + 1] - uv_prev[n, 1]) - ((fp + vp * vp / fp) * v[3] + -uvf * v[4]
                                                + -up * v[5])
        num = a_u * b_u + a_v * b_v
        den = a_u * a_u + a_v * a_v
        theta = num / den
        if math.isfinite(theta) and theta > 0 and den > MIN_FLOW_SQ:
            inv_z[n] = theta


@numba.njit(**_OPTS)
def _compose_delta(T, v, out):
    """out = T @ se3.delta(v): the first-order update trnorm(I + [skew(ω) v; 0 1])."""
    wx, wy, wz = v[3], v[4], v[5]
    o0, o1, o2 = -wz, 1.0, wx  # the columns o and a of I + skew(ω)
    a0, a1, a2 = wy, -wx, 1.0
    n0, n1, n2 = o1 * a2 - o2 * a1, o2 * a0 - o0 * a2, o0 * a1 - o1 * a0
    o0, o1, o2 = a1 * n2 - a2 * n1, a2 * n0 - a0 * n2, a0 * n1 - a1 * n0
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    no = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    D = np.empty((4, 4))
    D[0, 0], D[1, 0], D[2, 0], D[3, 0] = n0 / nn, n1 / nn, n2 / nn, 0.0
    D[0, 1], D[1, 1], D[2, 1], D[3, 1] = o0 / no, o1 / no, o2 / no, 0.0
    D[0, 2], D[1, 2], D[2, 2], D[3, 2] = a0 / na, a1 / na, a2 / na, 0.0
    D[0, 3], D[1, 3], D[2, 3], D[3, 3] = v[0], v[1], v[2], 1.0
    for i in range(4):
        for j in range(4):
            out[i, j] = T[i, 0] * D[0, j] + T[i, 1] * D[1, j] + T[i, 2] * D[2, j] \
                + T[i, 3] * D[3, j]


_A3 = numba.float64[:, :, ::1]
_A2 = numba.float64[:, ::1]
_A1 = numba.float64[::1]
_I1 = numba.int64[::1]


@_compile(numba.void(
    numba.int64, numba.int64, numba.int64, numba.int64, numba.boolean, numba.boolean,
    numba.boolean, numba.boolean,
    _A3, _A3, _A2, _A2, _A3, _A2, _A2, _I1, numba.uint64[::1],
    _A2, _A3, _A3, _A2, _A3, _A2, _A3, _A3,
    _A1, _A1, _A1, _I1, _A1, _A1, _A1, _A2, _A1, _A1, _A1, _A1,
    _I1, _I1, _A1))
def point_ibvs_steps(k0, k1, policy, depth, noisy, limit_speed, fov_fail, delta,
                     T, P_w, cams, s_star, uv_star, gain, num, niter, seeds,
                     inv_z_fixed, L_star, pinv_star, inv_z, uv_prev, v_prev, img_uv, img_e0,
                     path_length, retreat, min_depth, first_left, img_len, img_over, img_exc,
                     jit_v, jit_t, jit_r, jit_n, depth_err,
                     end_out, step_out, enorm_out):
    """Steps k0 .. k1-1 of point IBVS for every episode b, each to its end (see the module
    docstring); in place on the pose T (B, 4, 4), the estimator's state and the accumulators.

    policy, depth: `CURRENT`.., `TRUE`..; noisy, limit_speed: the engine's batch flags; fov_fail:
    `controller.fov = "fail"`; delta: first-order motion. P_w (B, N, 3); cams (B, 8): the true
    camera's f', u0, v0, width, height and the model's f', u0, v0; s_star (B, 2N); uv_star,
    img_e0 (B, N, 2): desired and initial-error pixels; gain (B, 6); num (B, 10): vmax, eterm,
    sigma, cond_limit⁻², diverge_limit, the target centroid (3), its initial depth z0 and the
    initial squared pixel error; inv_z_fixed (B, N): a constant depth's 1/Z; L_star (B, 2N, 6),
    pinv_star (B, 6, 2N): the desired Jacobian and pseudo-inverse; inv_z, uv_prev, v_prev: the
    estimator's state; img_uv (B, N, 2), jit_v (B, 6) and the (B,) accumulators of
    `engine.Tracks` (its `image` and `jitter` parts). Out: each episode's status (RUNNING if
    it runs past k1), the step it ended at and its error norm there.
    """
    B, N = P_w.shape[0], P_w.shape[1]
    m = 2 * N
    P_c, uv = np.empty((N, 3)), np.empty((N, 2))
    s, e, iz = np.empty(m), np.empty(m), np.empty(N)
    J, M, G = np.empty((m, 6)), np.empty((m, 6)), np.empty((6, 6))
    v, Tn, D = np.empty(6), np.empty((4, 4)), np.empty((3, 4))
    for b in range(B):
        fp, u0, v0, width, height = cams[b, 0], cams[b, 1], cams[b, 2], cams[b, 3], cams[b, 4]
        mf, mu, mv = cams[b, 5], cams[b, 6], cams[b, 7]
        vmax, eterm, sigma, ratio_limit, far_limit = num[b, 0], num[b, 1], num[b, 2], \
            num[b, 3], num[b, 4]
        cx, cy, cz, z0, e00 = num[b, 5], num[b, 6], num[b, 7], num[b, 8], num[b, 9]
        Tb = T[b]
        end_out[b], step_out[b], enorm_out[b] = RUNNING, k1, np.nan
        for k in range(k0, k1):
            # observe: the true view, then what the features measure (noise included)
            zmin, visible = view_one(Tb, P_w[b], fp, u0, v0, width, height, P_c, uv)
            if noisy:
                base = (np.uint64(_NOISE_STREAM) << np.uint64(48)) \
                    + np.uint64(k) * np.uint64(2 * m + 1)
                for q in range(m):
                    s[q] = uv[q // 2, q % 2] + sigma * _normal(seeds[b], base, np.uint64(q))
            else:
                for q in range(m):
                    s[q] = uv[q // 2, q % 2]
            min_depth[b] = _min_nan(min_depth[b], zmin)
            if not visible and first_left[b] < 0:
                first_left[b] = k
            along = (cx - Tb[0, 3]) * Tb[0, 2] + (cy - Tb[1, 3]) * Tb[1, 2] \
                + (cz - Tb[2, 3]) * Tb[2, 2]
            retreat[b] = _max_nan(retreat[b], along - z0)
            img_len[b], img_over[b], img_exc[b] = image_path_one(
                uv, img_uv[b], uv_star[b], img_e0[b], e00, u0, v0, img_len[b], img_over[b],
                img_exc[b])
            img_uv[b, :, :] = uv

            # the error and the tests before moving
            for q in range(m):
                e[q] = s_star[b, q] - s[q]
            acc = e[0] * e[0]
            for q in range(1, m):
                acc += e[q] * e[q]
            enorm = math.sqrt(acc)
            end = MAX_ITER if k >= niter[b] else RUNNING
            if enorm < eterm:
                end = CONVERGED
            if fov_fail and not visible:
                end = LEFT
            if not math.isfinite(enorm):
                end = DIVERGED
            if zmin <= 0:
                end = BEHIND

            # the command: v = gain * pinv(J) e for the policy's J
            if policy != DESIRED:
                for n in range(N):
                    iz[n] = 1.0 / P_c[n, 2] if depth == TRUE else \
                        inv_z_fixed[b, n] if depth == CONSTANT else inv_z[b, n]
                _point_rows(s, iz, mf, mu, mv, J)
            if policy == MEAN:
                for q in range(m):
                    for j in range(6):
                        M[q, j] = 0.5 * (J[q, j] + L_star[b, q, j])
            ratio = _solve_normal(L_star[b] if policy == DESIRED else M if policy == MEAN
                                  else J, e, G, v)
            if policy == SECOND_ORDER:
                for i in range(6):
                    o = 0.0
                    for q in range(m):
                        o += pinv_star[b, i, q] * e[q]
                    v[i] = 0.5 * (v[i] + o)
            singular = not ratio > ratio_limit
            for j in range(6):
                v[j] *= gain[b, j]
                singular |= not math.isfinite(v[j])
            if limit_speed:
                acc = v[0] * v[0]
                for j in range(1, 6):
                    acc += v[j] * v[j]
                speed = math.sqrt(acc)
                scale = _min_nan(1.0, vmax / (speed if speed > 0 else 1.0))
                for j in range(6):
                    v[j] *= scale
            if end == RUNNING and singular:
                end = SINGULAR
            moving = end == RUNNING
            if moving:
                jit_n[b], jit_t[b], jit_r[b] = jitter_one(v, jit_v[b], jit_n[b], jit_t[b],
                                                          jit_r[b])
            else:
                v[:] = 0.0

            # move, learn, and the tests after the motion
            if delta:
                _compose_delta(Tb, v, Tn)
            else:
                compose_exp_one(Tb, v, Tn, D)
            if depth == ESTIMATE:
                worst = 0.0
                for n in range(N):
                    Z = P_c[n, 2]
                    rel = abs(1.0 / inv_z[b, n] - Z) / Z
                    worst = rel if n == 0 else _max_nan(worst, rel)
                depth_err[b] = worst
                _estimate(uv_prev[b], s, v_prev[b], mf, mu, mv, inv_z[b])
                for q in range(m):
                    uv_prev[b, q // 2, q % 2] = s[q]
                v_prev[b, :] = v
            dx, dy, dz = Tn[0, 3] - cx, Tn[1, 3] - cy, Tn[2, 3] - cz
            if moving and not math.sqrt(dx * dx + dy * dy + dz * dz) < far_limit:
                end = DIVERGED
            dx, dy, dz = Tn[0, 3] - Tb[0, 3], Tn[1, 3] - Tb[1, 3], Tn[2, 3] - Tb[2, 3]
            path_length[b] += math.sqrt(dx * dx + dy * dy + dz * dz)
            Tb[:, :] = Tn
            if end != RUNNING:
                end_out[b], step_out[b], enorm_out[b] = end, k, enorm
                break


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

    def __call__(self, k0: int, k1: int, ep, tracks, state, noisy: bool, limit_speed: bool):
        B = ep.size
        c, own = c_array, _owned
        cam, model = ep.cam, ep.cam_model
        cams = np.stack([cam.fpix, cam.u0, cam.v0, cam.width, cam.height, model.fpix,
                         model.u0, model.v0], axis=1)
        num = np.concatenate([np.stack([ep.vmax, ep.eterm, ep.sigma, ep.cond_limit ** -2,
                                        ep.diverge_limit], axis=1), tracks.centroid,
                              np.stack([tracks.z0, tracks.image.e00], axis=1)], axis=1)
        dummy2, dummy3 = np.zeros((1, 1)), np.zeros((1, 1, 1))
        fixed = c(self.features.depth_constant(ep.depth)[0]) if self.depth == CONSTANT \
            else dummy2
        est = state.depth if self.depth == ESTIMATE else None
        if est is not None:
            est.inv_z, est.uv_prev, est.v_prev = own(est.inv_z), own(est.uv_prev), \
                own(est.v_prev)
        t, im, jt = tracks, tracks.image, tracks.jitter
        for part, names in ((t, ("T", "path_length", "retreat", "min_depth", "depth_err")),
                            (im, ("length", "over", "exc", "uv")),
                            (jt, ("v_prev", "sum_t", "sum_r", "moves"))):
            for name in names:
                setattr(part, name, own(getattr(part, name)))
        t.first_left_image = np.array(t.first_left_image, dtype=np.int64, order="C")
        end, step, enorm = np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int64), \
            np.empty(B)
        point_ibvs_steps(
            k0, k1, self.policy, self.depth, noisy, limit_speed, self.fov_fail, self.delta,
            t.T, c(ep.P_w), cams, c(ep.s_star), c(ep.uv_star), c(ep.gain), num,
            np.array(ep.niter, dtype=np.int64, order="C"),
            np.ascontiguousarray(ep.seeds, dtype=np.uint64), fixed,
            dummy3 if state.L_star is None else c(state.L_star),
            dummy3 if state.pinv_star is None else c(state.pinv_star),
            dummy2 if est is None else est.inv_z, dummy3 if est is None else est.uv_prev,
            dummy2 if est is None else est.v_prev, im.uv, c(im.e0),
            t.path_length, t.retreat, t.min_depth, t.first_left_image, im.length, im.over,
            im.exc, jt.v_prev, jt.sum_t, jt.sum_r, jt.moves, t.depth_err, end, step, enorm)
        return end, step, enorm


def _owned(x: np.ndarray) -> np.ndarray:
    """A float64, C-contiguous copy of x that the kernel may write (x may share memory with
    other arrays of the state, such as the first and the latest image positions)."""
    return np.array(x, dtype=np.float64, order="C")


class PointKernel:
    """What `PointFeature.fused` names: the compiled steps for a law's policy and depth
    source, or None where the kernel has no code for one of them (the generic step then)."""

    def stepper(self, features, policy, depth_source, ep, options) -> PointSteps | None:
        code, depth = getattr(policy, "kernel_code", None), DEPTHS.get(type(depth_source))
        if code is None or depth is None or options.motion not in ("exp", "delta") \
                or 2 * ep.P_w.shape[1] < 6:  # the wide (fewer than three points) solve: generic
            return None
        return PointSteps(features, code, depth, options.motion == "delta",
                          options.fov == "fail")


POINT_STEPS = PointKernel()
# The compiled steps by the name a feature's `fused()` gives: a feature names the steps that
# serve it, and the law looks them up here, so the features layer never imports the laws.
KERNELS = {"points": POINT_STEPS}
