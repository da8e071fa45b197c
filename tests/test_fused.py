"""The fused point-IBVS steps (`vsexp.control.fused`) against the engine's generic step.

Both paths run in the same test on the same episodes (`Options.fused` selects). Tolerance:
where the two do the same IEEE operations in the same order (no noise, exponential motion) the
results are the same bits; with pixel noise (libm's log and cos against numpy's) and with the
first-order motion (numpy's `@` against a written-out product) they agree to rounding: the
same statuses and step counts, every metric within rtol = atol = 1e-9 (in its own units) and
the final poses within 1e-12.
"""

from dataclasses import replace

import numpy as np
import pytest

from vsexp.control import engine, fused, ibvs
from vsexp.control.engine import simulate
from vsexp.control.law import compiled_stepper
from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import IBVS, PBVS, IBVSEllipse, IBVSLines, IBVSPhotometric, build

cam = CentralCamera()
START = se3.trans(1, 1, -3) @ se3.rz(0.6)
TOL = 1e-9


def _poses(B: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = START @ se3.exp(rng.normal(scale=[0.2, 0.2, 0.2, 0.05, 0.05, 0.2], size=(B, 6)))
    # and episodes built to fail: behind the camera, a run-away half turn, out of the image
    poses[1] = se3.trans(0, 0, 1)
    poses[2] = se3.trans(0, 0, -1) @ se3.rz(np.pi)
    poses[3] = se3.trans(2.5, 0, -1.5) @ se3.rz(0.3)
    return poses


CASES = {
    "current_true": {},
    "current_true_noise": {"noise": 0.7},
    "current_constant": {"depth": 2.0},
    "current_estimate": {"depth": "estimate", "depth0": 1.5},
    "current_estimate_noise": {"depth": "estimate", "noise": 0.3},
    "desired_true": {"jacobian": "desired"},
    "desired_constant": {"jacobian": "desired", "depth": 3.0},
    "mean_true": {"jacobian": "mean"},
    "mean_estimate": {"jacobian": "mean", "depth": "estimate"},
    "second_order_true": {"jacobian": "second_order"},
    "second_order_constant_noise": {"jacobian": "second_order", "depth": 2.5, "noise": 0.5},
    "vmax_fov_fail": {"vmax": 0.03, "fov": "fail", "niter": 120},
    "delta_vmax": {"motion": "delta", "vmax": 0.05},
    "cond_limit": {"cond_limit": 60.0},
    "per_episode_niter": {"niter": 1 + np.arange(24) * 9},
}
EXACT = {"current_true", "current_constant", "current_estimate", "desired_true",
         "desired_constant", "mean_true", "mean_estimate", "second_order_true",
         "vmax_fov_fail", "cond_limit", "per_episode_niter"}


def _both(servo):
    """The fused and the generic result of one servo's episodes, in the same run."""
    fast = simulate(servo.law, servo.episodes, servo.options)
    slow = simulate(servo.law, servo.episodes, replace(servo.options, fused=False))
    return fast, slow


@pytest.mark.parametrize("case", CASES)
def test_fused_steps_equal_the_generic_step(case):
    servo = IBVS(cam, pose0=_poses(24), seed=np.arange(24, dtype=np.uint64), record="none",
                 **CASES[case])
    assert compiled_stepper(servo.law, servo.episodes, servo.options) is not None  # fast path
    fast, slow = _both(servo)
    np.testing.assert_array_equal(fast.status, slow.status)
    np.testing.assert_array_equal(fast.steps, slow.steps)
    assert len(set(fast.status)) > 1  # failing episodes too
    for name in fast.metrics:
        if case in EXACT:
            np.testing.assert_array_equal(fast.metrics[name], slow.metrics[name], err_msg=name)
        else:
            np.testing.assert_allclose(fast.metrics[name], slow.metrics[name], rtol=TOL,
                                       atol=TOL, err_msg=name)
    np.testing.assert_allclose(fast.pose, slow.pose, rtol=0, atol=1e-12)
    if case in EXACT:
        np.testing.assert_array_equal(fast.pose, slow.pose)


@pytest.mark.parametrize("case", ["current_true", "mean_estimate", "second_order_true"])
def test_lanes_refilled_many_times_equal_the_generic_step(case):
    # more episodes than lanes: the kernel's constant-width loops, each lane refilled as its
    # episodes end (the cases above, with 24 episodes, run on fewer lanes than `LANES`)
    B = 3 * fused.LANES + 5
    servo = IBVS(cam, pose0=_poses(B, seed=4), seed=np.arange(B, dtype=np.uint64),
                 record="none", **CASES[case])
    fast, slow = _both(servo)
    np.testing.assert_array_equal(fast.status, slow.status)
    np.testing.assert_array_equal(fast.steps, slow.steps)
    assert len(set(fast.steps)) > 10  # episodes of many lengths: lanes refilled at many steps
    for name in fast.metrics:
        np.testing.assert_array_equal(fast.metrics[name], slow.metrics[name], err_msg=name)
    np.testing.assert_array_equal(fast.pose, slow.pose)


def test_fused_steps_are_bit_identical_across_batch_cuts():
    B = 70
    poses, seeds = _poses(B, seed=3), np.arange(B, dtype=np.uint64) + 5

    def run(rows, **options):
        return IBVS(cam, pose0=poses[rows], seed=seeds[rows], record="none", noise=0.4,
                    depth="estimate", jacobian="mean", vmax=0.08, **options).run().summary

    whole = run(slice(None))
    for i in range(0, B, 25):
        part = run(slice(i, i + 25))
        assert whole.iloc[i : i + 25].reset_index(drop=True).equals(part), i
    for i in (0, 1, 2, 3, 69):
        assert whole.iloc[[i]].reset_index(drop=True).equals(run([i])), i


def test_every_policy_and_depth_source_of_point_ibvs_has_a_kernel_code():
    """All but the inverse-depth filter, which the generic step runs
    (tests/test_depth_filter.py: the kernel hands it back)."""
    assert set(fused.POLICIES) == set(ibvs.JACOBIANS)
    assert sorted(fused.POLICIES.values()) == \
        [fused.CURRENT, fused.DESIRED, fused.MEAN, fused.SECOND_ORDER]
    from vsexp.features.points import FEATURE, FilteredDepth

    assert set(FEATURE.depth_sources.values()) - {FilteredDepth} == set(fused.DEPTHS)
    assert FilteredDepth not in fused.DEPTHS


def test_constants_written_out_in_the_kernel_are_the_sources_values():
    from vsexp.common.metrics import ENGINE_STATUSES
    from vsexp.features import depth_estimate as depth

    codes = (fused.RUNNING, fused.CONVERGED, fused.MAX_ITER, fused.DIVERGED, fused.BEHIND,
             fused.LEFT, fused.SINGULAR)
    assert codes == (engine.RUNNING, engine.CONVERGED, engine.MAX_ITER, engine.DIVERGED,
                     engine.BEHIND, engine.LEFT, engine.SINGULAR)
    # every engine status but joint_limit, arm_singular and unreachable, a law's own (the
    # pan/tilt head and the arm have no kernel), and lost_feature (the rendered discs' have
    # none either)
    assert len(codes) == len(ENGINE_STATUSES) - 4
    assert fused.MIN_FLOW_SQ is depth.MIN_FLOW_SQ
    assert fused._NOISE_STREAM == engine._NOISE_STREAM


def test_laws_and_features_without_a_kernel_keep_the_generic_step():
    B = 4
    poses = se3.trans(0.5, 0.4, -1) @ se3.rz(0.4) @ se3.exp(
        np.random.default_rng(1).normal(scale=0.05, size=(B, 6)))
    for servo in (IBVSLines(cam, pose0=poses, record="none"),
                  IBVSEllipse(cam, pose0=poses, record="none"),
                  IBVSPhotometric(cam, grid=8, record="none"),
                  build("ibvs_normalized", cam, np.array([[-0.25, -0.25, 0], [-0.25, 0.25, 0],
                                                          [0.25, 0.25, 0], [0.25, -0.25, 0]]),
                        _poses(B), record="none")):
        assert compiled_stepper(servo.law, servo.episodes, servo.options) is None
        fast, slow = _both(servo)
        np.testing.assert_array_equal(fast.status, slow.status)
        for name in fast.metrics:
            np.testing.assert_array_equal(fast.metrics[name], slow.metrics[name])
    assert compiled_stepper(PBVS(cam).law, None, None) is None


def test_a_kept_history_runs_the_generic_step_and_agrees_with_the_summary_only_run():
    poses = _poses(6)
    full = IBVS(cam, pose0=poses, record="full", noise=0.2).run()
    none = IBVS(cam, pose0=poses, record="none", noise=0.2).run()
    generic = IBVS(cam, pose0=poses, record="none", noise=0.2)
    slow = simulate(generic.law, generic.episodes, replace(generic.options, fused=False))
    np.testing.assert_array_equal(full.engine.steps, none.engine.steps)
    np.testing.assert_array_equal(full.engine.status, none.engine.status)
    for name in none.engine.metrics:  # max_jcond too: exact at step 0 alone, history or not
        np.testing.assert_allclose(none.engine.metrics[name], slow.metrics[name],
                                   rtol=TOL, atol=TOL)
        np.testing.assert_allclose(none.engine.metrics[name], full.engine.metrics[name],
                                   rtol=TOL, atol=TOL)


def test_step_0_runs_in_the_kernel_with_the_generic_exact_condition_number():
    # step 0 on all lanes (more episodes than lanes): the exact condition number
    # (max_jcond, and cond_limit ending episodes as singular at step 0 itself), the image
    # path's start and the final pixel error, the generic step's bits
    B = fused.LANES + 9
    servo = IBVS(cam, pose0=_poses(B, seed=6), seed=np.arange(B, dtype=np.uint64),
                 record="none", cond_limit=np.linspace(20.0, 200.0, B))
    stepper = compiled_stepper(servo.law, servo.episodes, servo.options)
    assert stepper.step0
    fast, slow = _both(servo)
    singular_at_0 = (fast.steps == 0) & (fast.status == engine.SINGULAR)
    assert 0 < singular_at_0.sum() < B - 10  # some end at step 0 on the exact number alone
    np.testing.assert_array_equal(fast.status, slow.status)
    np.testing.assert_array_equal(fast.steps, slow.steps)
    for name in fast.metrics:
        np.testing.assert_array_equal(fast.metrics[name], slow.metrics[name], err_msg=name)
    assert np.isfinite(fast.max_jcond).all()
    np.testing.assert_array_equal(fast.pose, slow.pose)


def test_step_0_stays_generic_where_the_kernel_has_no_rule_for_it():
    # the estimator learns from step 0's motion, and beyond `linalg.JACOBI_ROWS` rows the
    # generic step's exact condition number is LAPACK's: step 0 on the generic step then
    def step0(servo):
        return compiled_stepper(servo.law, servo.episodes, servo.options).step0

    from vsexp.geometry.targets import mkgrid

    assert not step0(IBVS(cam, pose0=_poses(4), record="none", depth="estimate"))
    assert step0(IBVS(cam, pose0=_poses(4), record="none", depth=2.0))
    assert not step0(IBVS(cam, P=mkgrid(5, 0.5), pose0=_poses(4), posef=se3.trans(0, 0, -1),
                          record="none"))
    assert step0(IBVS(cam, P=mkgrid(4, 0.5), pose0=_poses(4), posef=se3.trans(0, 0, -1),
                      record="none"))
