"""The Levenberg–Marquardt-damped IBVS law (`vsexp.control.lm`), added through the law registry
alone: chosen by `controller.law = "lm"`, μ the per-episode `controller.mu`.

μ = 0 is IBVS to the last bit (the same solve), per episode in a batch of mixed μ; the same
episodes give the same results with a history kept and without; the step is the damped normal
equations' solution, and the condition number reported is that of the matrix inverted."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vsexp.common.errors import SpecError
from vsexp.config.spec import load_experiment
from vsexp.control.engine import observe, simulate
from vsexp.control.lm import LMLaw, damped, operator_apply, same_rows, shared_groups
from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera
from vsexp.geometry.linalg import norm, rowsum
from vsexp.run.batch import run_chunk
from vsexp.run.servo import IBVS, ArgumentError, IBVSLines

cam = CentralCamera()
START = se3.trans(1, 1, -3) @ se3.rz(0.6)


def _poses(B: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return START @ se3.exp(rng.normal(scale=[0.2, 0.2, 0.2, 0.05, 0.05, 0.2], size=(B, 6)))


def _lm(mu, **options):
    return {**options, "settings": {"controller.law": "lm", "controller.mu": mu}}


def _generic(servo):
    """The engine result of a servo's episodes on the generic step (what IBVS computes without
    its compiled steps, the reference for bits)."""
    return simulate(servo.law, servo.episodes, replace(servo.options, fused=False))


def _same(a, b) -> None:
    assert list(a.status) == list(b.status)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
    np.testing.assert_array_equal(a.pose, b.pose)


CASES = {
    "current_true": {},
    "current_noise": {"noise": 0.5},
    "desired_constant": {"jacobian": "desired", "depth": 2.5},
    "mean_estimate": {"jacobian": "mean", "depth": "estimate", "depth0": 1.5},
    "vmax_delta": {"vmax": 0.05, "motion": "delta"},
}


@pytest.mark.parametrize("case", CASES)
def test_mu_zero_is_ibvs_bit_for_bit_with_its_history(case):
    poses = _poses(8)
    lm = IBVS(cam, pose0=poses, seed=np.arange(8), record="full", **_lm(0.0, **CASES[case]))
    ibvs = IBVS(cam, pose0=poses, seed=np.arange(8), record="full", **CASES[case])
    assert isinstance(lm.law, LMLaw) and not isinstance(ibvs.law, LMLaw)
    a, b = simulate(lm.law, lm.episodes, lm.options), _generic(ibvs)
    _same(a, b)
    for name in a.history:  # every recorded step: features, velocity, jcond, estimates
        np.testing.assert_array_equal(a.history[name], b.history[name], err_msg=name)


@pytest.mark.parametrize("jacobian", ["current", "desired"])
def test_mu_zero_episodes_of_a_mixed_batch_are_ibvs_and_the_others_are_damped(jacobian):
    # with the desired image's Jacobian the damped episodes take the formed operator: still
    # each episode's own choice, whatever shares its batch
    B = 6
    poses, seeds = _poses(B, seed=2), np.arange(B)
    mu = np.array([0.0, 0.1, 0.0, 1.0, 0.0, 0.02])
    lm = IBVS(cam, pose0=poses, seed=seeds, noise=0.3, record="none", jacobian=jacobian,
              settings={"controller.law": "lm", "controller.mu": list(mu)}).run().engine
    ibvs = _generic(IBVS(cam, pose0=poses, seed=seeds, noise=0.3, record="none",
                         jacobian=jacobian))
    plain = mu == 0
    for name in lm.metrics:
        np.testing.assert_array_equal(lm.metrics[name][plain], ibvs.metrics[name][plain])
    assert np.all(lm.steps[~plain] != ibvs.steps[~plain])  # damping slows the approach
    for i in np.flatnonzero(~plain):  # each damped episode is itself alone
        one = IBVS(cam, pose0=poses[i], seed=seeds[i], noise=0.3, record="none",
                   jacobian=jacobian, **_lm(mu[i])).run().engine
        for name in lm.metrics:
            np.testing.assert_array_equal(lm.metrics[name][i:i + 1], one.metrics[name])


@pytest.mark.parametrize("mu", [0.01, 1.0])
@pytest.mark.parametrize("options", [{}, {"noise": 0.4, "depth": "estimate"},
                                     {"jacobian": "mean", "vmax": 0.04}])
def test_the_same_episodes_with_a_history_and_without(mu, options):
    poses = _poses(5, seed=1)
    full = IBVS(cam, pose0=poses, seed=np.arange(5), record="full", niter=300,
                **_lm(mu, **options)).run().engine
    none = IBVS(cam, pose0=poses, seed=np.arange(5), record="none", niter=300,
                **_lm(mu, **options)).run().engine
    every3 = IBVS(cam, pose0=poses, seed=np.arange(5), record=3, niter=300,
                  **_lm(mu, **options)).run().engine
    _same(full, none)
    _same(every3, none)
    last = np.flatnonzero(np.diff(np.r_[full.history["episode"], -1]) != 0)
    np.testing.assert_array_equal(full.history["step"][last], full.steps)


def test_damping_changes_the_episodes_as_the_issue_measured():
    # the chapter's start with μ = 1: slower than IBVS (89 steps, 2.52 m) and the same with a
    # history as without (issue 22 saw 89 steps without, max_iter with: the inherited trap)
    runs = [IBVS(cam, record=r, niter=400, **_lm(1.0)).run().engine for r in ("none", "full")]
    _same(*runs)
    ibvs = IBVS(cam, record="none").run().engine
    assert ibvs.steps[0] == 89 and runs[0].steps[0] > ibvs.steps[0]
    assert runs[0].path_length[0] > ibvs.path_length[0]


def test_the_step_is_the_damped_normal_equations_solution_and_its_condition_number():
    B, mu, gain = 4, np.array([0.0, 0.05, 0.5, 3.0]), 0.1
    servo = IBVS(cam, pose0=_poses(B, seed=5), gain=gain, record="none",
                 settings={"controller.law": "lm", "controller.mu": list(mu)})
    law, ep = servo.law, servo.episodes
    state = law.start(ep, lambda T: observe(ep, T, 0, False)[0])
    obs = observe(ep, ep.T0, 0, False)[0]
    law.error(state, ep, obs, 0)
    v, singular, jcond = law.command(state, ep, obs, exact=True)
    L, e = state.L, state.e
    for b in range(B):
        H = L[b].T @ L[b]
        A = H + mu[b] * np.diag(np.diag(H))
        np.testing.assert_allclose(v[b], gain * np.linalg.solve(A, L[b].T @ e[b]), rtol=1e-9)
        # the matrix inverted is A = JᵀJ, J = [L; D]: cond(J) = √cond(A) (IBVS's cond(L) at 0)
        np.testing.assert_allclose(jcond[b], np.sqrt(np.linalg.cond(A)), rtol=1e-8)
        np.testing.assert_allclose(damped(L[b:b + 1], mu[b:b + 1])[0].T
                                   @ damped(L[b:b + 1], mu[b:b + 1])[0], A, rtol=1e-12)
    assert not singular.any()
    np.testing.assert_array_equal(law.condition(state, np.ones(B, bool)), jcond)


def test_it_serves_another_feature_type_through_the_registry():
    r = IBVSLines(cam, record="none", niter=400, **_lm(0.1)).run()
    assert r.status == "converged"


def test_chosen_from_an_experiment_file_and_refused_where_it_cannot_run(tmp_path):
    spec = tmp_path / "lm.toml"
    spec.write_text('name = "lm"\n[controller]\nlaw = "lm"\nmu = 0.2\ntype = "ibvs"\n'
                    '[sweep.grid]\n"controller.mu" = [0.0, 0.2]\n')
    exp = load_experiment(spec)
    assert exp.base["controller.law"] == "lm"
    row = {**exp.base, "controller.mu": 0.2}
    runs = run_chunk([row, {**exp.base, "controller.mu": 0.0},
                      {**exp.base, "controller.law": "ibvs"}], [0, 0, 0]).runs
    alone = IBVS(cam, pose0=START, seed=0, record="none", pstar=None,
                 posef=se3.trans(0, 0, 1), **_lm(0.2)).run().summary
    assert runs.steps[0] == alone.steps[0]
    assert runs.steps[1] == runs.steps[2]  # μ = 0 is IBVS
    for text, key in [('mu = 0.1\n', "controller.mu"),  # IBVS reads no μ
                      ('law = "lm"\nmu = -1.0\n', "controller.mu"),
                      ('law = "lm"\njacobian = "second_order"\n', "controller.jacobian")]:
        bad = tmp_path / "bad.toml"
        bad.write_text(f'name = "bad"\n[controller]\n{text}')
        with pytest.raises(SpecError) as err:
            load_experiment(bad)
        assert err.value.key == key, err.value
    with pytest.raises(ArgumentError, match=r"controller\.mu"):
        IBVS(cam, **_lm(-0.5))


@pytest.mark.parametrize("m", [1, 7, 32, 33, 128, 129, 1000, 66000, 65999])
def test_the_constant_operators_product_has_the_bits_of_rowsum_for_any_batch(m):
    """The compiled M e (`lm_kernels`) sums in `rowsum`'s order (in order up to its `_LONG`
    terms, numpy's pairwise summation beyond), so an episode's step is the same in any batch."""
    rng = np.random.default_rng(m)
    M, e = rng.normal(size=(5, 6, m)), rng.normal(size=(5, m))
    v = operator_apply(M, e)
    np.testing.assert_array_equal(v, rowsum(np.moveaxis(M * e[:, None, :], 2, 0)))
    np.testing.assert_array_equal(v[2:3], operator_apply(M[2:3], e[2:3]))


@pytest.mark.parametrize("m", [7, 300, 66000])
def test_episodes_sharing_an_operator_get_the_bits_of_their_own(m):
    """M[group] e with operators shared by several episodes (`operator_product` goes through
    each operator's episodes together) is each episode's product with its own copy."""
    rng = np.random.default_rng(m)
    M, e = rng.normal(size=(3, 6, m)), rng.normal(size=(6, m))
    group = np.array([2, 0, 2, 1, 0, 2])
    np.testing.assert_array_equal(operator_apply(M, e, group), operator_apply(M[group], e))


def test_same_rows_joins_only_the_same_bits_and_groups_by_damping():
    """Equal matrices share a code; one differing in a single element, in the sign of a zero,
    or holding a NaN where another holds a number never does; (code, μ) pairs group."""
    rng = np.random.default_rng(1)
    J = rng.normal(size=(7, 40, 6))
    J[2] = J[0]
    J[3] = J[0]
    J[3, 5, 1] = np.nextafter(J[3, 5, 1], np.inf)
    J[4], J[5] = J[0], J[0]
    J[4, 0, 0], J[5, 0, 0] = 0.0, -0.0
    J[6] = J[4]
    J[6, 1, 1] = np.nan
    code = same_rows(J)
    assert code[0] == code[2]
    assert len({code[0], code[1], code[3], code[4], code[5], code[6]}) == 6
    first, group = shared_groups(code, np.array([0.1, 0.1, 0.2, 0.1, 0.1, 0.1, 0.1]))
    assert group[0] != group[2] and len(first) == 7  # the damping tells 0 and 2 apart
    first, group = shared_groups(code, np.full(7, 0.1))
    assert group[0] == group[2] and len(first) == 6 and np.all(code[first][group] == code)


@pytest.mark.parametrize("m", [33, 128, 129, 1000, 66000, 65999])
def test_a_long_norm_has_the_bits_of_rowsum_of_its_squares(m):
    """linalg.norm of long rows (compiled, `pairwise.row_sum_squares`) is numpy's sum of the
    squares, bit for bit, for one row, a batch and more axes."""
    x = np.random.default_rng(m).normal(size=(3, 2, m))
    np.testing.assert_array_equal(norm(x), np.sqrt(rowsum(np.moveaxis(x * x, -1, 0))))
    np.testing.assert_array_equal(norm(x[0, 0]), np.sqrt(np.sum(x[0, 0] * x[0, 0])))


def test_a_constant_photometric_jacobian_gives_each_episode_its_bits_in_any_batch():
    """LM on the desired image's interaction matrix (ViSP's photometric law): the damped
    operator formed once per damping, its condition number once per damping, the step one
    compiled product; episodes of mixed damping and schedules (μ = 0 among them) give in one
    batch what each gives alone, their runs and their recorded traces (the condition number
    at every recorded step, across the schedule's switch)."""
    from vsexp.config.params import defaults

    base = {**defaults(), "controller.type": "ibvs_luminance", "controller.law": "lm",
            "controller.jacobian": "desired", "controller.depth": 1.0, "controller.niter": 8,
            "render.width": 64, "render.height": 48, "render.texels": 256,
            "record.history": 2, "initial.pose": "SE3(0.03,-0.02,-1.1)*SE3.Rz(0.05)"}
    episodes = [{**base, "controller.mu": mu, "controller.mu_from": start}
                for mu, start in ((0.01, 3), (0.0, None), (1e-3, None), (0.01, 3), (0.1, 5))]
    together = run_chunk(episodes, np.arange(5))
    runs, traces = together.runs, together.traces
    assert set(runs.steps) == {8} and traces.jcond.notna().all()
    for i, e in enumerate(episodes):
        alone = run_chunk([e], [i])
        for name in ("status", "steps", "pose_err_t", "pose_err_r", "final_err_px",
                     "max_jcond"):
            assert runs[name].iloc[i] == alone.runs[name].iloc[0], (i, name)
        mine = traces[traces.episode == i].reset_index(drop=True)
        theirs = alone.traces.reset_index(drop=True)
        for name in ("step", "enorm", "jcond", "x", "y", "z", "roll", "pitch", "yaw"):
            np.testing.assert_array_equal(mine[name], theirs[name], err_msg=f"{i} {name}")
    assert runs.max_jcond.iloc[0] == runs.max_jcond.iloc[3] != runs.max_jcond.iloc[4]
