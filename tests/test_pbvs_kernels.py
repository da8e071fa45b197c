"""PBVS's compiled pose kernels against the numpy and scipy formulas they replace.

The reference below is PBVS's step written with `se3` (scipy's rotation conversions), the
point Jacobian of `camera` and the batched solve of `solve`: the implementation before the
kernels. The kernels differ from it by round-off only (their sums run in another order than
numpy's matmul); the tolerances are stated per test.
"""

import numpy as np
import pytest

from vsexp.control import pbvs, pose_kernels
from vsexp.control.engine import simulate
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera, point_jacobian
from vsexp.geometry.linalg import pinv_apply, rowsum
from vsexp.run.servo import PBVS

cam = CentralCamera()
rng = np.random.default_rng(11)
START = se3.trans(1, 1, -3) @ se3.rz(0.6)


# --------------------------------------------------------------------------- the reference


def ref_reproject(T_c_g, P_g, uv, cam):
    P_c = P_g @ np.swapaxes(T_c_g[:, :3, :3], -1, -2) + T_c_g[:, None, :3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv_hat = cam.project_camera(P_c)[0]
    d = uv - uv_hat
    sq = rowsum(np.moveaxis((d * d).reshape(len(d), -1), -1, 0))
    rms = np.where(np.all(P_c[..., 2] > 0, axis=-1), np.sqrt(sq / d[0].size), np.nan)
    return P_c, uv_hat, rms


def ref_refine(T_c_g, P_g, uv, cam, iters=pbvs.REFINE_STEPS):
    P_c, uv_hat, rms = ref_reproject(T_c_g, P_g, uv, cam)
    for _ in range(iters):
        J = point_jacobian(uv_hat, 1.0 / P_c[..., 2], cam.fpix, cam.u0, cam.v0)
        delta, _ = pinv_apply(J, (uv - uv_hat).reshape(len(uv), -1))
        T_c_g = se3.exp(-delta) @ T_c_g
        P_c, uv_hat, rms = ref_reproject(T_c_g, P_g, uv, cam)
    return T_c_g, rms


def ref_track(T_pred, P_g, uv, cam, sigma):
    T, residual = ref_refine(T_pred, P_g, uv, cam)
    refit = ~(residual <= pbvs.refit_threshold(sigma))
    if np.any(refit):
        model = cam.take(refit)
        T_new = pbvs.solvepnp(P_g[refit], uv[refit], model.K)
        r_new = ref_reproject(T_new, P_g[refit], uv[refit], model)[2]
        old = residual[refit]
        better = np.isnan(old) | (r_new < old)
        sub = T[refit]
        sub[better] = T_new[better]
        T[refit] = sub
    return T


def ref_motion(T_c_g, T_cd_g, gain):
    T_delta = T_c_g @ se3.inv(T_cd_g)
    xi = se3.log(T_delta)
    motion = se3.interp(T_delta, gain, w=xi[:, 3:])
    w = gain[:, None] * xi[:, 3:]
    folded = gain * np.sqrt(np.sum(xi[:, 3:] ** 2, axis=1)) > np.pi
    if np.any(folded):
        w[folded] = se3.rotvec(motion[folded])
    return motion, xi, se3.log(motion, w=w)


class ReferenceLaw(pbvs.PBVSLaw):
    """PBVSLaw with the reference's tracking, fractional move and carried estimate."""

    def error(self, state, ep, obs, k):
        cm, p = ep.cam_model, ep.law_params
        state.T_c_g = (pbvs.solvepnp(p.P_g, obs.uv, cm.K) if k == 0 else
                       ref_track(state.T_c_g, p.P_g, obs.uv, cm, ep.sigma))
        state.motion, state.xi, state.v = ref_motion(state.T_c_g, p.T_cd_g, ep.gain[:, 0])
        return np.sqrt(rowsum(np.moveaxis(state.xi**2, -1, 0)))

    def moved(self, state, obs, v, D, cam):
        state.T_c_g = se3.inv(D) @ state.T_c_g


# --------------------------------------------------------------------------- kernel by kernel


def _goal_views(B, scale=0.3):
    """Goal poses seen from B cameras around the chapter's start, the 4-point target, its
    exact pixels, and a batched camera with varied intrinsics."""
    model = CentralCamera(f=rng.uniform(6e-3, 1e-2, B),
                          pp=(rng.uniform(450, 570, B), rng.uniform(450, 570, B)))
    T_c_g = se3.inv(START @ se3.exp(rng.normal(scale=scale, size=(B, 6))))
    P_g = np.broadcast_to(targets.mkgrid(2, 0.5), (B, 4, 3)).copy()
    uv = model.project_camera(P_g @ np.swapaxes(T_c_g[:, :3, :3], -1, -2)
                              + T_c_g[:, None, :3, 3])[0]
    return T_c_g, P_g, uv, model


def test_refine_pose_is_the_numpy_gauss_newton_to_round_off():
    # predictions off by up to ~3 cm and ~1 degree, pixels with 1 px noise: each Gauss-Newton
    # step of the kernel equals numpy's to 1e-12 (pose entries, m) and its residual to 1e-9 px
    B = 300
    T_c_g, P_g, uv, model = _goal_views(B)
    uv = uv + rng.normal(scale=1.0, size=uv.shape)
    T_pred = se3.exp(rng.normal(scale=[0.01, 0.01, 0.01, 0.005, 0.005, 0.005],
                                size=(B, 6))) @ T_c_g
    for iters in (0, 1, 2, 3):
        T, rms = pbvs.refine_pose(T_pred, P_g, uv, model, iters)
        T_ref, rms_ref = ref_refine(T_pred, P_g, uv, model, iters)
        np.testing.assert_allclose(T, T_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rms, rms_ref, rtol=0, atol=1e-9)
    assert rms.max() < 2.0  # converged to the noise, not to a wrong minimum


def test_reprojection_rms_is_nan_behind_the_camera_or_for_a_failed_pose():
    T_c_g, P_g, uv, model = _goal_views(4)
    T_c_g[1, 2, 3] = -T_c_g[1, 2, 3]  # the target behind the camera
    T_c_g[2] = np.nan  # a failed estimate
    rms = pbvs.reprojection_rms(T_c_g, P_g, uv, model)
    ref = ref_reproject(T_c_g, P_g, uv, model)[2]
    assert np.isnan(rms[1:3]).all() and np.isnan(ref[1:3]).all()
    np.testing.assert_allclose(rms[[0, 3]], ref[[0, 3]], rtol=0, atol=1e-9)


def test_a_singular_pose_problem_gives_nan_not_an_exception():
    # all four points on one pixel: JᵀJ has rank 2, the LDLᵀ pivots fail, the step is NaN
    T_c_g, P_g, uv, model = _goal_views(3)
    P_g[1] = P_g[1, :1]
    T, rms = pbvs.refine_pose(T_c_g, P_g, uv, model)
    assert np.isnan(T[1, :3]).all() and np.isnan(rms[1])
    assert np.isfinite(T[[0, 2]]).all() and (rms[[0, 2]] < 1e-6).all()


def test_pbvs_motion_is_the_scipy_log_and_interpolation_to_round_off():
    # remaining motions of every angle, down through the series branches (below 1e-3 and
    # 1e-4 rad) and up to near a half turn, with gains that fold the move past pi: twists and
    # motions within 1e-12 of the scipy-based reference. (Both convert the rotation matrix to
    # the same rotation vector to within its own round-off, ~1e-16 absolute; just above
    # SMALL_ANGLE, V⁻¹'s closed form keeps ~8 digits of its θ² term, so that difference moves
    # the twist's translation by up to ~1e-13, in the reference as much as in the kernel.)
    B = 400
    angles = np.concatenate([np.logspace(-9, 0, 200), np.linspace(1, np.pi - 1e-6, 200)])
    axis = rng.normal(size=(B, 3))
    w = angles[:, None] * axis / np.linalg.norm(axis, axis=1, keepdims=True)
    T_delta = se3.exp(np.concatenate([rng.normal(size=(B, 3)), w], axis=1))
    T_delta[0, :3, :3] = np.eye(3)  # exactly no rotation
    T_cd_g = se3.trans(0, 0, 1) @ se3.exp(rng.normal(scale=0.2, size=(B, 6)))
    T_c_g = T_delta @ T_cd_g
    gain = rng.choice([0.05, 0.5, 1.0, 1.2, 1.9], size=B)
    assert np.any(gain * angles > np.pi)  # the folded case arises
    for got, ref in zip(pbvs.pbvs_motion(T_c_g, T_cd_g, gain), ref_motion(T_c_g, T_cd_g, gain),
                        strict=True):
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


def test_pbvs_motion_of_a_non_finite_estimate_is_nan():
    T_c_g = np.broadcast_to(se3.trans(0, 0, 1), (3, 4, 4)).copy()
    T_c_g[1, 0, 0] = np.nan
    T_c_g[2, 1, 3] = np.inf
    motion, xi, v = pbvs.pbvs_motion(T_c_g, T_c_g[[0, 0, 0]], np.full(3, 0.1))
    assert np.isnan(xi[1]).all() and np.isnan(v[1]).all() and not np.isfinite(xi[2]).all()
    assert np.isnan(motion[1, :3, :3]).all() and not np.isfinite(motion[2, :3]).all()
    assert np.isfinite(xi[0]).all() and np.isfinite(v[0]).all() and np.isfinite(motion[0]).all()


def test_carried_estimate_is_the_inverse_motion_times_the_estimate():
    D = se3.exp(rng.normal(size=(100, 6)))
    T = se3.exp(rng.normal(size=(100, 6)))
    out = np.empty_like(T)
    pose_kernels.carry(D, T, out)
    np.testing.assert_allclose(out, se3.inv(D) @ T, rtol=0, atol=1e-14)


def test_the_kernels_switch_to_the_series_at_se3s_angle():
    assert pose_kernels.SMALL_ANGLE == se3.SMALL_ANGLE


# --------------------------------------------------------------------------- whole episodes


CASES = {
    "nominal": {},
    "noise": {"noise": 0.5},  # below the refit threshold: tracking alone
    "gain_1.2_delta": {"gain": 1.2, "motion": "delta"},  # the folded move
    "vmax": {"vmax": 0.05},
    "calibration": {"model": CentralCamera(f=8.5e-3)},
}


@pytest.mark.parametrize("case", CASES)
def test_pbvs_episodes_equal_the_reference_implementation_to_round_off(case):
    # same statuses and step counts; final poses within 1e-12 m (seen: 3e-14), the other
    # metrics within 1e-8 relative (seen: 2e-10); pose_err_r is an arccos near 1, which turns
    # 1e-16 into 1e-8 rad, so it gets 1e-7 rad absolute
    B = 48
    poses = START @ se3.exp(rng.normal(scale=[0.2, 0.2, 0.2, 0.05, 0.05, 0.2], size=(B, 6)))
    servo = PBVS(cam, pose0=poses, seed=np.arange(B), record="none", **CASES[case])
    got = servo.run().engine
    ref = simulate(ReferenceLaw(), servo.episodes, servo.options)
    np.testing.assert_array_equal(got.status, ref.status)
    np.testing.assert_array_equal(got.metrics["steps"], ref.metrics["steps"])
    np.testing.assert_allclose(got.pose, ref.pose, rtol=0, atol=1e-12)
    for name in got.metrics:
        atol = 1e-7 if name == "pose_err_r" else 1e-12
        np.testing.assert_allclose(got.metrics[name], ref.metrics[name], rtol=1e-8, atol=atol,
                                   err_msg=name)
