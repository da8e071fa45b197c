"""Photometric features: the interaction matrix against central differences of the rendered
image, zero error at the goal, convergence, batch independence, and the exercise's experiment."""

from pathlib import Path

import numpy as np
from click.testing import CliRunner

from vsexp.cli import main
from vsexp.config.expect import check
from vsexp.config.spec import load_experiment
from vsexp.control.engine import observe
from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import IBVSPhotometric
from vsexp.store import store

cam = CentralCamera()
START = se3.trans(0.05, -0.03, -1.2) @ se3.rpy(0.05, -0.04, 0.1)
WIDE = se3.trans(0, 0, -1.2) @ se3.exp(np.random.default_rng(7).normal(
    scale=[0.1, 0.1, 0.2, 0.15, 0.15, 0.6], size=(6, 6)))


def _column_errors(n: int, sigma: float, poses=START) -> np.ndarray:
    """Per episode and velocity component (B, 6) or (6,) for one pose: how far the interaction
    matrix's column is from central differences of the measured image, relative to its size."""
    servo = IBVSPhotometric(cam, grid=n, sigma=sigma, pose0=poses)
    ep, f = servo.episodes, servo.law.features

    def measure(T):
        obs = observe(ep, T, 0, False)[0]
        return f.measure(obs, ep.cam_model), obs

    meas, obs = measure(ep.T0)
    L = f.interaction(meas, f.depth_true(obs), ep.cam_model)
    fd = np.empty_like(L)
    h = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        plus, minus = measure(ep.T0 @ se3.exp(d))[0].s, measure(ep.T0 @ se3.exp(-d))[0].s
        fd[..., j] = (plus - minus) / (2 * h)
    out = np.linalg.norm(L - fd, axis=1) / np.linalg.norm(fd, axis=1)
    return out if np.ndim(poses) == 3 else out[0]


def test_interaction_tends_to_central_differences_as_the_image_is_sampled_finer():
    # the gradient is estimated from the image itself, so L is exact only in the limit; with
    # central differences its error falls with the square of the sample spacing
    coarse, fine = _column_errors(48, 0.0), _column_errors(96, 0.0)
    assert np.all(coarse < 0.06) and np.all(fine < 0.02)
    assert np.all(fine < coarse / 2.5)


def test_interaction_is_within_two_percent_at_192_samples_from_wide_starts():
    # tests/test_contract.py holds the default grid to its declared tolerance near the goal;
    # finely sampled, the matrix is close from wide starts too (up to 0.3 m, 1.5 rad off)
    assert np.all(_column_errors(192, 0.0, WIDE) < 0.02)


def test_zero_error_at_goal_and_convergence_from_a_small_offset():
    at_goal = IBVSPhotometric(cam, pose0=se3.trans(0, 0, -1)).run()
    assert at_goal.status == "converged" and at_goal.steps == 0
    r = IBVSPhotometric(cam, pose0=START).run()
    assert r.status == "converged"
    assert r.summary.pose_err_t[0] < 1e-3 and r.summary.pose_err_r[0] < 1e-3
    assert r.history["s"].shape[-1] == 24 * 24


def test_constant_depth_and_kernel_width_still_converge():
    for options in ({"depth": 1.0}, {"sigma": 2.0}, {"sigma": 0.0}):
        assert IBVSPhotometric(cam, pose0=START, **options).run().status == "converged"


def test_batch_of_photometric_episodes_equals_one_by_one():
    rng = np.random.default_rng(2)
    poses = se3.trans(0, 0, -1) @ se3.exp(rng.normal(scale=0.03, size=(6, 6)))
    batch = IBVSPhotometric(cam, pose0=poses, record="none").run().summary
    for i in (0, 4):
        one = IBVSPhotometric(cam, pose0=poses[i], record="none").run().summary
        assert batch.iloc[[i]].reset_index(drop=True).equals(one)


def test_exercise_10_experiment_runs_through_the_cli(tmp_path):
    # the whole study (thousands of episodes) is `make studies`'; here a subset, every
    # expectation evaluated (tests/test_studies.py checks the claims)
    path = Path(__file__).parent.parent / "experiments" / "exercises" / "ex10_photometric.toml"
    result = CliRunner().invoke(main, ["run", str(path), "--limit", "24",
                                       "--results", str(tmp_path), "--workers", "1", "--quiet"])
    assert "24 episodes run" in result.output, result.output
    # the verdict printed and the exit code are those of the stored subset's expectations
    exp = load_experiment(path)
    runs = store.Store(tmp_path, exp.name).load_runs()
    assert len(runs) == 24
    outcomes = check(exp.expect, runs)
    held = sum(o.ok for o in outcomes)
    assert f"{held} of {len(outcomes)} expectations hold" in result.output, result.output
    assert result.exit_code == (0 if held == len(outcomes) else 1), result.output


def test_noise_goes_on_the_grey_levels_seeded_per_episode():
    # noise.sigma is in grey levels of an 8-bit image: it must change what is measured
    clean = IBVSPhotometric(cam, pose0=START, niter=15).run()
    noisy = IBVSPhotometric(cam, pose0=START, niter=15, noise=2.0, seed=3).run()
    grey = (noisy.history["s"][0] - clean.history["s"][0]) * 255
    assert 1.5 < grey.std() < 2.5 and abs(grey.mean()) < 0.3
    assert not np.array_equal(noisy.history["pose"], clean.history["pose"])
    again = IBVSPhotometric(cam, pose0=START, niter=15, noise=2.0, seed=3).run()
    other = IBVSPhotometric(cam, pose0=START, niter=15, noise=2.0, seed=4).run()
    np.testing.assert_array_equal(again.history["s"], noisy.history["s"])
    assert not np.array_equal(other.history["s"], noisy.history["s"])


def test_noisy_photometric_episodes_are_bit_identical_in_any_batch():
    rng = np.random.default_rng(4)
    poses = se3.trans(0, 0, -1) @ se3.exp(rng.normal(scale=0.03, size=(5, 6)))
    seeds = np.arange(5, dtype=np.uint64) + 7
    sigma = np.array([0.0, 1.0, 2.0, 3.0, 2.0])

    def run(rows):
        return IBVSPhotometric(cam, pose0=poses[rows], seed=seeds[rows], noise=sigma[rows],
                               niter=30, record="none").run().summary

    batch = run(slice(None))
    assert batch.iloc[[2]].reset_index(drop=True).equals(run([2]))
    assert batch.iloc[3:].reset_index(drop=True).equals(run(slice(3, None)))
