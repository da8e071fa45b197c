"""Image-moment features (vsexp.features.moments): the interaction matrix against central
differences of its own measurement, row by row; the invariants' invariance to rotation about the
optical axis and to scale; α's wrap; the goal's matrix full rank for a non-symmetric target and
decoupled when the camera faces it; a symmetric target's degeneracy. Then the servo checks of
tests/test_contract.py on a non-symmetric target (the contract's is a centrally symmetric circle,
on which the moments' matrix is singular): a batch is its episodes and any cut of it, bit for
bit; a NaN episode ends alone; every depth source servoes to the goal; and the study runs."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
from click.testing import CliRunner

from vsexp.cli import main
from vsexp.config.expect import check
from vsexp.config.spec import load_experiment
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
from vsexp.run.servo import build
from vsexp.store import store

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


# the near starts of tests/test_contract.py, 1 m in front of the target, and wider ones
NEAR = np.stack([se3.trans(0.05, -0.03, -1.2) @ se3.rpy(0.05, -0.04, 0.1),
                 se3.trans(-0.04, 0.02, -1.1) @ se3.rpy(-0.03, 0.02, -0.08),
                 se3.trans(0.02, 0.05, -1.25) @ se3.rpy(0.02, 0.03, 0.05)])
APART = np.stack([se3.trans(0.2, -0.1, -1.5) @ se3.rpy(0.2, -0.15, 0.8),
                  se3.trans(-0.15, 0.1, -0.8) @ se3.rpy(-0.1, 0.2, -1.0),
                  se3.trans(0.0, 0.0, -1.0) @ se3.rz(1.5)])


def _servo(starts, **options):
    options.setdefault("niter", 300)
    options.setdefault("record", "none")
    return build("moments", cam, TARGET, starts, seed=np.arange(len(starts)), **options)


def _same(a, b) -> None:
    assert list(a.status) == list(b.status)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
    np.testing.assert_array_equal(a.pose, b.pose)


def _concat(results) -> SimpleNamespace:
    return SimpleNamespace(
        status=np.concatenate([r.status for r in results]),
        metrics={n: np.concatenate([r.metrics[n] for r in results]) for n in results[0].metrics},
        pose=np.concatenate([r.pose for r in results]))


def test_every_depth_source_servoes_to_the_goal():
    # from the near starts with either source, and from the starts apart with the true depth
    # (with the constant 1.1 m, the first of those, 1.5 m away, ends at the half-turn twin of
    # the test below: the approximate matrix turns it past a quarter turn on the way)
    for depth, starts in (("true", np.concatenate([NEAR, APART])), (1.1, NEAR)):
        r = _servo(starts, depth=depth).run()
        assert list(r.status) == ["converged"] * len(starts), depth
        assert np.all(r.summary.pose_err_t < 1e-3) and np.all(r.summary.pose_err_r < 1e-3)


def test_no_retreat_for_a_rotation_about_the_optical_axis_below_a_quarter_turn():
    yaw = np.array([0.4, 0.8, 1.2, 1.5])
    r = _servo(se3.trans(0, 0, -1.0) @ np.stack([se3.rz(a) for a in yaw])).run()
    assert list(r.status) == ["converged"] * len(yaw)
    assert np.all(r.summary.retreat < 1e-9)  # round-off: the camera never backs away
    assert np.all(r.summary.pose_err_r < 1e-3)


def test_a_batch_is_its_episodes_one_by_one_and_any_cut_of_it_and_with_history():
    starts = np.concatenate([NEAR, APART])
    whole = _servo(starts).run().engine
    _same(whole, _concat([_servo(starts[i:i + 1]).run().engine for i in range(len(starts))]))
    _same(whole, _concat([_servo(starts[:2]).run().engine, _servo(starts[2:]).run().engine]))
    _same(whole, _servo(starts, record="full").run().engine)


def test_a_nan_episode_ends_alone():
    starts = np.concatenate([NEAR, APART])
    broken = starts.copy()
    broken[1, 0, 3] = np.nan
    r = _servo(broken).run().engine
    assert r.status_names[1] != "converged"
    clean = _servo(starts).run().engine
    keep = [i for i in range(len(starts)) if i != 1]
    for name in r.metrics:
        np.testing.assert_array_equal(r.metrics[name][keep], clean.metrics[name][keep])


def test_the_measurement_keeps_its_points_and_compacts_with_the_episodes():
    f = MomentFeature(len(TARGET))
    meas = f.measure(_observe(WIDE), cam)
    kept = meas.take(np.array([4, 1]))
    np.testing.assert_array_equal(kept.s, meas.s[[4, 1]])
    np.testing.assert_array_equal(kept.xy, meas.xy[[4, 1]])
    np.testing.assert_array_equal(kept.scale, meas.scale[[4, 1]])


def test_the_study_runs_through_the_cli_and_its_expectations_hold(tmp_path):
    path = Path(__file__).parent.parent / "experiments" / "exercises" / "moments_rotation.toml"
    result = CliRunner().invoke(main, ["run", str(path), "--results", str(tmp_path),
                                       "--workers", "1", "--quiet"])
    exp = load_experiment(path)
    runs = store.Store(tmp_path, exp.name).load_runs()
    outcomes = check(exp.expect, runs)
    assert outcomes and all(o.ok for o in outcomes), [o for o in outcomes if not o.ok]
    assert result.exit_code == 0, result.output


def test_past_a_quarter_turn_it_converges_to_the_half_turn_twin():
    # α is defined modulo π: from a rotation about the optical axis past π/2 the wrapped error
    # turns the camera the other way, to the goal turned by π, shifted so that the centroid
    # (off the axis here) matches: the moments of this target cannot tell the two apart in α
    yaw = np.array([1.8, 2.6, 3.1])
    r = _servo(se3.trans(0, 0, -1.0) @ np.stack([se3.rz(a) for a in yaw])).run()
    assert list(r.status) == ["converged"] * len(yaw)
    np.testing.assert_allclose(r.summary.pose_err_r, np.pi, atol=1e-3)
    centroid_offset = 2 * np.abs(TARGET[:, 1].mean())  # the centroid's image, turned by π
    np.testing.assert_allclose(r.summary.pose_err_t, centroid_offset, rtol=0.01)
