"""Image-moment features (vsexp.features.moments): the interaction matrix against central
differences of its own measurement, row by row; the invariants' invariance to rotation about the
optical axis and to scale; α's wrap; the goal's matrix full rank for a non-symmetric target and
decoupled when the camera faces it; a symmetric target's degeneracy."""

import numpy as np

from vsexp.features.base import Observation
from vsexp.features.moments import (
    ALPHA,
    MomentFeature,
    features,
    spread_scale,
    wrap_half_turn,
)
from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera, to_camera

cam = CentralCamera()
# a planar target with no symmetry (metres, in the goal frame): six points
TARGET = np.array([[-0.25, -0.2, 0], [0.2, -0.25, 0], [0.3, 0.1, 0], [0.05, 0.3, 0],
                   [-0.2, 0.2, 0], [-0.1, 0.02, 0]])
FACING = se3.trans(0, 0, -1.0)  # the camera 1 m in front of the target, facing it
# starts up to about 0.3 m off and 1.5 rad about the optical axis (as tests/test_contract.py)
WIDE = se3.trans(0, 0, -1.2) @ se3.exp(np.random.default_rng(7).normal(
    scale=[0.1, 0.1, 0.2, 0.15, 0.15, 0.6], size=(6, 6)))


def _observe(T: np.ndarray, P: np.ndarray = TARGET) -> Observation:
    """The noise-free view of target points P from camera poses T_w_c (B, 4, 4)."""
    P_c = to_camera(T, np.broadcast_to(P, (len(T), *P.shape)))
    return Observation(cam.project_camera(P_c)[0], P_c, None)


def _matrix_and_differences(T: np.ndarray, P: np.ndarray = TARGET, h: float = 1e-6):
    """L at camera poses T and the central differences of `measure` for the camera moved by
    exp(±h ξ) along each of the six twist directions (B, 6, 6) each."""
    f = MomentFeature(len(P))
    obs = _observe(T, P)
    L = f.interaction(f.measure(obs, cam), f.depth_true(obs), cam)
    fd = np.empty_like(L)
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        plus = f.measure(_observe(T @ se3.exp(d), P), cam).s
        minus = f.measure(_observe(T @ se3.exp(-d), P), cam).s
        fd[..., j] = f.error(plus, minus) / (2 * h)
    return L, fd


def test_interaction_matrix_is_the_central_difference_of_its_own_measure_row_by_row():
    starts = np.concatenate([FACING[None], WIDE])
    L, fd = _matrix_and_differences(starts)
    assert np.all(np.isfinite(L))
    # every row to 1e-6 of its own largest entry: the small rows of the invariants too
    scale = np.abs(fd).max(axis=2, keepdims=True)
    assert np.all(np.abs(L - fd) <= 1e-6 * scale)


def test_interaction_matrix_holds_for_a_target_not_facing_the_camera_and_constant_depth():
    # tilted by 0.5 rad: per-point depths differ; a constant depth is the true depth of the
    # target facing the camera at that depth (as points.py)
    tilted = (se3.trans(0.1, 0, -1.3) @ se3.rpy(0.5, -0.2, 0.3))[None]
    L, fd = _matrix_and_differences(tilted)
    assert np.all(np.abs(L - fd) <= 1e-6 * np.abs(fd).max(axis=2, keepdims=True))
    f = MomentFeature(len(TARGET))
    obs = _observe(FACING[None])
    np.testing.assert_allclose(f.depth_constant(np.full((1, 1), 1.0)), f.depth_true(obs),
                               rtol=1e-12)


def _rotate_and_scale(xy: np.ndarray, theta: float, k: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return k * xy @ np.array([[c, s], [-s, c]])


def test_invariants_do_not_change_under_image_rotation_and_scale_and_alpha_turns_with_it():
    xy = _observe(WIDE).uv
    xy = cam.normalized(xy)
    scale = np.ones(len(xy))
    s = features(xy, scale)
    for theta in (0.3, -1.2, 2.9):
        turned = features(_rotate_and_scale(xy, theta, 1.0), scale)
        np.testing.assert_allclose(turned[:, 3:5], s[:, 3:5], rtol=1e-10)  # r1, r2
        np.testing.assert_allclose(turned[:, 2], s[:, 2], rtol=1e-12)  # a_n
        np.testing.assert_allclose(wrap_half_turn(turned[:, ALPHA] - s[:, ALPHA] - theta), 0,
                                   atol=1e-12)
        # the centroid turns with the image
        np.testing.assert_allclose(turned[:, :2], _rotate_and_scale(s[:, None, :2], theta,
                                                                    1.0)[:, 0], atol=1e-14)
    bigger = features(_rotate_and_scale(xy, 0.0, 1.7), scale)
    np.testing.assert_allclose(bigger[:, 3:], s[:, 3:], rtol=1e-10)  # r1, r2, α
    np.testing.assert_allclose(bigger[:, 2], s[:, 2] / 1.7, rtol=1e-12)  # a_n ∝ 1/scale


def test_alpha_error_wraps_at_a_half_turn_and_the_others_subtract():
    f = MomentFeature(len(TARGET))
    a = np.array([[0.1, 0.2, 1.0, 0.01, 0.02, np.pi / 2 - 0.01]])
    b = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, -np.pi / 2 + 0.01]])
    e = f.error(a, b)
    np.testing.assert_allclose(e[0, ALPHA], -0.02, atol=1e-12)
    np.testing.assert_allclose(e[0, :ALPHA], (a - b)[0, :ALPHA], atol=0)


def test_an_is_the_depth_of_a_view_facing_the_target():
    T = np.stack([se3.trans(0, 0, -1.0), se3.trans(0.2, -0.1, -2.5) @ se3.rz(1.0)])
    f = MomentFeature(len(TARGET))
    meas = f.measure(_observe(T), cam)
    np.testing.assert_allclose(meas.s[:, 2], [1.0, 2.5], rtol=1e-12)
    np.testing.assert_allclose(meas.scale, spread_scale(TARGET[None])[0], rtol=1e-12)
    # x_n, y_n are then the target centroid's X, Y in the camera frame
    centroid = to_camera(T, np.broadcast_to(TARGET, (2, *TARGET.shape))).mean(axis=1)
    np.testing.assert_allclose(meas.s[:, :2], centroid[:, :2], atol=1e-12)


def _goal_matrix(P: np.ndarray) -> np.ndarray:
    f = MomentFeature(len(P))
    obs = _observe(FACING[None], P)
    return f.interaction(f.measure(obs, cam), f.depth_true(obs), cam)[0]


def test_goal_matrix_is_full_rank_and_decoupled_in_translation_for_a_non_symmetric_target():
    for P in (TARGET, TARGET[:5], TARGET[:3]):  # six, five and three points
        L = _goal_matrix(P)
        assert np.linalg.matrix_rank(L, tol=1e-6) == 6
        assert np.linalg.cond(L) < 1e4
        # facing the target: x_n, y_n, a_n move as -v, the rest not with translation
        np.testing.assert_allclose(L[:3, :3], -np.eye(3), atol=1e-12)
        np.testing.assert_allclose(L[3:, :3], 0, atol=1e-12)
        # and the orientation α turns as -ω_z, the invariants not at all
        np.testing.assert_allclose(L[3:, 5], [0, 0, -1], atol=1e-12)


def test_a_symmetric_target_has_no_orientation_and_flat_invariants():
    # the square: μ20 = μ02 and μ11 = 0, so α is undefined (0/0), and the third-order moments
    # vanish to second order, so r1, r2 do not move: the feature needs a non-symmetric target
    square = np.array([[-0.25, -0.25, 0], [0.25, -0.25, 0], [0.25, 0.25, 0], [-0.25, 0.25, 0]])
    with np.errstate(invalid="ignore"):
        L = _goal_matrix(square)
    assert np.all(np.isnan(L[ALPHA]))
    np.testing.assert_allclose(L[3:5], 0, atol=1e-12)
