"""The engine on real runs: the chapter's claims, every status, batch = one-by-one, determinism."""

import numpy as np
import pytest

from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera, to_camera
from vsexp.run.servo import IBVS, PBVS, IBVSEllipse, IBVSLines, build

cam = CentralCamera()
START = se3.trans(1, 1, -3) @ se3.rz(0.6)
HARD = se3.trans(-2.1, 0, -3) @ se3.rz(5 * np.pi / 4)


def _path_deviation(p):
    """Largest distance (px) of each point's image path from its start-to-end chord."""
    out = []
    for j in range(p.shape[1]):
        a, b = p[0, j], p[-1, j]
        d = b - a
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        out.append(np.max(np.abs((p[:, j] - a) @ n)))
    return max(out)


def _overshoot(result):
    """Largest excursion (m) of the camera position beyond its final value, any axis."""
    pos = result.history["pose"][:, :3, 3]
    fin, start = result.pose[:3, 3], START[:3, 3]
    return max(np.max((pos[:, i] - fin[i]) * np.sign(fin[i] - start[i])) for i in range(3))


def test_nominal_ibvs_converges_with_nearly_straight_feature_paths():
    r = IBVS(cam).run()
    assert r.status == "converged"
    p = r.history["p"]
    travel = np.linalg.norm(p[-1] - p[0], axis=-1).min()
    assert _path_deviation(p) < 0.05 * travel
    assert r.summary.pose_err_t[0] < 1e-2
    assert r.history["jcond"][-1] < r.history["jcond"][0]  # better conditioned as it converges


def test_depth_1_slower_and_depth_10_overshoots():
    true, z1, z10 = (IBVS(cam, depth=d).run() for d in (None, 1.0, 10.0))
    assert all(r.status == "converged" for r in (true, z1, z10))
    assert z1.steps > true.steps
    assert _overshoot(z10) > 0.1 > _overshoot(true) + 0.09
    assert _path_deviation(z1.history["p"]) > 3 * _path_deviation(true.history["p"])


def test_depth_estimator_tracks_true_depth():
    r = IBVS(cam, depth="estimate", depth0=1.0).run()
    assert r.status == "converged"
    z_est, z_true = r.history["z_est"], r.history["z_true"]
    np.testing.assert_allclose(z_est[-5:], z_true[-5:], rtol=0.05)
    assert np.all(np.isfinite(z_est)) and np.all(z_est > 0)


def test_pbvs_loses_features_and_ibvs_keeps_them():
    pbvs = PBVS(cam, pose0=HARD).run()
    ibvs = IBVS(cam, pose0=HARD).run()
    assert pbvs.summary.first_left_image[0] >= 0
    assert ibvs.status == "converged" and ibvs.summary.first_left_image[0] == -1


def test_pbvs_nominal_converges_to_desired_pose():
    r = PBVS(cam).run()
    assert r.status == "converged"
    np.testing.assert_allclose(r.pose[:3, 3], [0, 0, -1], atol=0.01)


def test_rotation_about_optical_axis_retreat_and_run_away():
    one = IBVS(cam, pose0=se3.trans(0, 0, -1) @ se3.rz(1)).run()
    assert one.status == "converged" and one.summary.retreat[0] > 0.1
    pi = IBVS(cam, pose0=se3.trans(0, 0, -1) @ se3.rz(np.pi), niter=10).run()
    z = pi.history["pose"][:, 2, 3]
    assert pi.status == "max_iter" and np.all(np.diff(z[:-1]) < 0) and z[-1] < -10
    assert IBVS(cam, pose0=se3.trans(0, 0, -1) @ se3.rz(np.pi)).run().status == "diverged"


@pytest.mark.parametrize("jac", ["current", "desired", "second_order", "mean"])
def test_every_jacobian_choice_converges(jac):
    r = IBVS(cam, jacobian=jac).run()
    assert r.status == "converged" and r.summary.pose_err_t[0] < 1e-2


def test_lines_and_ellipse_converge_to_desired_pose():
    for servo in (IBVSLines(cam), IBVSEllipse(cam)):
        r = servo.run()
        assert r.status == "converged"
        assert r.summary.pose_err_t[0] < 1e-2 and r.summary.pose_err_r[0] < 1e-2


def test_velocity_limit_and_delta_motion():
    r = IBVS(cam, vmax=0.02).run()
    assert r.status == "converged"
    assert np.linalg.norm(r.history["vel"], axis=1).max() <= 0.02 + 1e-12
    d = IBVS(cam, motion="delta").run()
    assert d.status == "converged" and abs(d.steps - IBVS(cam).run().steps) <= 3


def test_calibration_error_moves_pbvs_final_pose_but_not_ibvs():
    model = CentralCamera(f=8.8e-3, pp=(530, 500))
    good, bad = IBVS(cam).run(), IBVS(cam, model=model).run()
    # IBVS servoes to p* as measured by the true camera: same final pose, another path
    assert bad.status == "converged" and bad.summary.pose_err_t[0] < 1e-2
    assert bad.steps != good.steps
    good, bad = PBVS(cam).run(), PBVS(cam, model=model).run()
    assert bad.status == "converged"
    assert bad.summary.pose_err_t[0] > 10 * good.summary.pose_err_t[0] + 0.05


STATUS_CASES = [
    ({}, "converged"),
    ({"niter": 5}, "max_iter"),
    ({"pose0": se3.trans(0, 0, -1) @ se3.rz(np.pi)}, "diverged"),
    ({"pose0": se3.trans(0, 0, 1)}, "behind_camera"),
    ({"pose0": HARD, "fov": "fail", "law": "pbvs"}, "left_image"),
    ({"cond_limit": 50.0}, "singular"),
    ({"P": np.array([[-0.3, 0, 0], [-0.1, 0, 0], [0.1, 0, 0.0], [0.3, 0, 0]]),
      "pstar": [[272, 512], [432, 512], [592, 512], [752, 512]]}, "singular"),
    ({"P": np.array([[0.2, -0.1, 0.3]]), "pstar": [[60, 960]], "pose0": se3.trans(0, 0, -2),
      "settings": {"controller.law": "pan_tilt", "pantilt.pan_limit": 0.1}}, "joint_limit"),
    # the Puma's wrist singularity (q5 = 0) at the start
    ({"settings": {"robot.arm": "puma560", "robot.q0": [[0, 0.785, -3.14, 0, 0, 0]]}},
     "arm_singular"),
    # a start the Panda cannot reach from its base at the goal: the camera 3 m away
    ({"pose0": se3.trans(0, 0, -4), "settings": {"robot.arm": "panda"}}, "unreachable"),
    # a disc of the rendered target off the image at the start (tests/test_discs.py: the rest)
    ({"law": "ibvs_discs", "pose0": se3.trans(-0.5, 0, -1),
      "settings": {"render.width": 256, "render.height": 256}}, "lost_feature"),
]


def test_the_status_cases_cover_exactly_the_engine_statuses():
    from vsexp.common.metrics import ENGINE_STATUSES

    assert {s for _, s in STATUS_CASES} == set(ENGINE_STATUSES) - {"running"}


@pytest.mark.parametrize("case, status", STATUS_CASES)
def test_every_status_on_a_case_built_for_it(case, status):
    case = dict(case)
    law = case.pop("law", "ibvs")
    if law == "ibvs_discs":  # a feature type of its own: the generic constructor
        P = targets.mkgrid(2, 0.5)
        r = build(law, cam, P, case.pop("pose0"), **case).run()
        assert r.status == status
        return
    ctor = PBVS if law == "pbvs" else IBVS
    assert ctor(cam, **case).run().status == status


def test_batch_equals_one_by_one_with_per_episode_parameters():
    rng = np.random.default_rng(0)
    B = 7
    poses = START @ se3.exp(rng.normal(scale=0.1, size=(B, 6)))
    gains = rng.uniform(0.05, 0.15, B)
    depths = rng.uniform(2, 5, B)
    noise = rng.uniform(0, 1, B)
    seeds = np.arange(B, dtype=np.uint64) + 11
    niter = np.array([200, 50, 200, 200, 30, 200, 200])
    batch = IBVS(cam, pose0=poses, gain=gains, depth=depths, noise=noise, seed=seeds,
                 niter=niter).run()
    for i in range(B):
        one = IBVS(cam, pose0=poses[i], gain=gains[i], depth=depths[i], noise=noise[i],
                   seed=seeds[i], niter=niter[i]).run()
        assert one.status == batch.status[i] and one.steps == batch.steps[i]
        np.testing.assert_allclose(one.pose, batch.pose[i], rtol=0, atol=1e-12)
        k = one.history["p"].shape[0]
        np.testing.assert_allclose(one.history["p"], batch.history["p"][i, :k], atol=1e-9)


def test_determinism_and_noise_depends_on_seed():
    a = IBVS(cam, noise=0.5, seed=3).run()
    b = IBVS(cam, noise=0.5, seed=3).run()
    c = IBVS(cam, noise=0.5, seed=4).run()
    np.testing.assert_array_equal(a.history["p"], b.history["p"])
    assert not np.array_equal(a.history["p"][:5], c.history["p"][:5])


def test_ellipse_needs_five_dof_without_point():
    # a circle's ellipse has rank 5 at most: its interaction matrix alone cannot fix 6 dof
    from vsexp.features import EllipseFeature, Observation

    P = targets.circle([0, 0, 3], 0.5, 10)
    T = se3.trans(0.2, -0.1, 0) @ se3.rpy(0.1, 0.2, 0)
    P_c = to_camera(T[None], P[None])
    obs = Observation(cam.project_camera(P_c)[0], P_c,
                      targets.transform_plane(targets.plane_of(P), se3.inv(T[None])))
    f = EllipseFeature(10)
    L = f.interaction(f.measure(obs, cam), f.depth_true(obs), cam)
    assert np.linalg.matrix_rank(L[0], tol=1e-8) == 5


def test_failing_episodes_never_stop_the_batch():
    # behind the camera, a degenerate ellipse view, wild noise: each ends with a status, and the
    # good episode in the same batch still converges as it does alone
    poses = np.stack([START, se3.trans(0, 0, 1), se3.trans(0, 0, -0.01), se3.trans(50, 0, -3)])
    for ctor in (IBVS, PBVS, IBVSLines, IBVSEllipse):
        r = ctor(cam, pose0=poses, record="none").run()
        assert r.status[0] == "converged"
        assert r.steps[0] == ctor(cam, pose0=poses[0], record="none").run().steps
    noisy = PBVS(cam, pose0=poses, noise=50.0).run()
    assert set(noisy.status) <= {"max_iter", "behind_camera", "diverged", "singular"}
    # the target starts behind the camera of episode 1, which ends there at step 0; with 50 px
    # of noise the pose estimate never settles below eterm, so the good episode and episode 2
    # (1 cm from the target) run to niter (and each as it does alone); episode 3, 50 m aside,
    # wanders where round-off amplified by the PnP re-solves takes it, never converging
    assert [noisy.status[i] for i in (0, 1, 2)] == ["max_iter", "behind_camera", "max_iter"]
    assert [noisy.steps[i] for i in (0, 1, 2)] == [200, 0, 200]
    assert [PBVS(cam, pose0=p, noise=50.0).run().status for p in poses] == list(noisy.status)
    assert IBVSEllipse(cam, pose0=se3.trans(0, 0, 1)).run().status == "singular"  # rank 3 + 2


BATCH_CASES = {
    "ibvs": (IBVS, {}),
    "ibvs_estimate": (IBVS, {"depth": "estimate"}),
    "ibvs_second_order": (IBVS, {"jacobian": "second_order", "depth": 2.0}),
    "ibvs_mean_delta_vmax": (IBVS, {"jacobian": "mean", "motion": "delta", "vmax": 0.05}),
    "ibvs_desired": (IBVS, {"jacobian": "desired"}),
    "pbvs": (PBVS, {}),
    "pbvs_delta_gain_above_1": (PBVS, {"motion": "delta", "gain": 1.2}),
    "pbvs_gain_0.9": (PBVS, {"gain": 0.9}),
    "pbvs_gain_1_noisy_refits": (PBVS, {"gain": 1.0, "noise": 30.0}),
    "lines": (IBVSLines, {}),
    "ellipse": (IBVSEllipse, {}),
}


@pytest.mark.parametrize("case", BATCH_CASES)
def test_results_are_bit_identical_whatever_else_shares_the_batch(case):
    # an episode's numbers must not depend on the chunk it runs in: numpy's reductions and
    # matmul change their summation with the array's shape, and the compiled kernels work in
    # tiles of 256 episodes, so B = 300 is cut across both
    ctor, options = BATCH_CASES[case]
    rng = np.random.default_rng(5)
    B = 300
    base = START if ctor in (IBVS, PBVS) else se3.trans(0.5, 0.4, -1) @ se3.rz(0.4)
    poses = base @ se3.exp(rng.normal(scale=0.05, size=(B, 6)))
    seeds = np.arange(B, dtype=np.uint64)

    def run(rows):
        return ctor(cam, pose0=poses[rows], seed=seeds[rows], record="none",
                    **{"noise": 0.2, **options}).run().summary

    batch = run(slice(None))
    for i in range(0, B, 60):
        part = run(slice(i, i + 60))
        assert batch.iloc[i : i + 60].reset_index(drop=True).equals(part), \
            f"episodes {i}..{i + 59} differ when run in another batch"
    for i in (0, 7, 255, 256, 299):
        assert batch.iloc[[i]].reset_index(drop=True).equals(run([i])), f"episode {i} differs"


def test_pbvs_velocity_is_the_log_of_its_motion_for_any_gain():
    # pbvs_motion reuses the remaining motion's rotation vector; past a turn of pi (gain > 1)
    # the motion's own rotation vector is the folded one
    from vsexp.control.pbvs import pbvs_motion

    angles = np.array([0.3, 1.0, 2.5, 3.0, 2.5, 0.0])
    gains = np.array([0.05, 1.0, 1.5, 1.2, 1.0, 0.5])
    T_c_g = se3.trans(0.1, -0.2, 1.5) @ se3.angle_axis(angles, [0.2, -0.5, 1.0])
    motion, xi, v = pbvs_motion(T_c_g, np.broadcast_to(se3.trans(0, 0, 1), (6, 4, 4)), gains)
    np.testing.assert_allclose(v, se3.log(motion), rtol=0, atol=1e-12)
    np.testing.assert_allclose(xi, se3.log(T_c_g @ se3.inv(se3.trans(0, 0, 1))), atol=1e-15)


def test_vmax_limits_pbvs_too():
    free = PBVS(cam).run()
    slow = PBVS(cam, vmax=0.02).run()
    assert np.linalg.norm(free.history["vel"], axis=1).max() > 0.02
    assert np.linalg.norm(slow.history["vel"], axis=1).max() <= 0.02 + 1e-12
    assert slow.steps > free.steps


# --------------------------------------------------------------------------- PBVS estimation


@pytest.mark.parametrize("gain", [0.5, 0.9, 1.0])
def test_pbvs_converges_for_any_gain_in_0_1(gain):
    # the chapter's lambda is any fraction in (0, 1]; lambda = 1 moves all the way at once
    r = PBVS(cam, gain=gain).run()
    assert r.status == "converged"
    np.testing.assert_allclose(r.pose[:3, 3], [0, 0, -1], atol=0.01)
    if gain == 1.0:
        assert r.steps <= 2


def test_pbvs_tracking_recovers_from_a_stale_estimate():
    # the step-0 estimate used as the prediction at the goal view: Gauss-Newton alone wanders
    # off, so the residual check solves afresh (solvePnP from scratch is exact)
    from vsexp.control.pbvs import solvepnp, track_pose

    P_g = targets.mkgrid(2, 0.5)[None]
    T_goal, T_start = se3.trans(0, 0, -1)[None], START[None]
    uv_start = cam.project(P_g, pose=T_start)[0]
    uv_goal = cam.project(P_g, pose=T_goal)[0]
    stale = solvepnp(P_g, uv_start, cam.K[None])
    model = cam.batch(1)
    T = track_pose(stale, P_g, uv_goal, model, np.zeros(1))
    np.testing.assert_allclose(T[0], se3.inv(T_goal[0]), atol=1e-9)


def test_pbvs_traces_hold_the_estimated_camera_pose():
    exact = PBVS(cam).run()
    np.testing.assert_allclose(exact.history["pose_est"], exact.history["pose"], atol=1e-6)
    noisy = PBVS(cam, noise=1.0, niter=40).run()
    t_err = np.linalg.norm(noisy.history["pose_est"][:, :3, 3] - noisy.history["pose"][:, :3, 3],
                           axis=1)
    assert np.all(t_err > 0) and t_err.max() < 0.3  # the estimation error, visible and small
    frame = noisy.to_dataframe()
    est = ["est_x", "est_y", "est_z", "est_roll", "est_pitch", "est_yaw"]
    true = ["x", "y", "z", "roll", "pitch", "yaw"]
    err = frame[est].to_numpy() - frame[true].to_numpy()
    np.testing.assert_allclose(np.abs(err[:, :3]).max(axis=1),
                               np.abs(noisy.history["pose_est"][:, :3, 3]
                                      - noisy.history["pose"][:, :3, 3]).max(axis=1))
    assert IBVS(cam, niter=3).run().to_dataframe()[est].isna().all().all()


def test_pbvs_estimated_pose_reaches_the_trace_store(tmp_path):
    from click.testing import CliRunner

    from vsexp.cli import main
    from vsexp.store.store import load

    path = tmp_path / "pbvs_est.toml"
    path.write_text('name = "pbvs_est"\n[controller]\ntype = "pbvs"\nniter = 20\n'
                    '[noise]\nsigma = 0.5\n[record]\nhistory = "full"\n')
    out = CliRunner().invoke(main, ["run", str(path), "--results", str(tmp_path / "r"),
                                    "--workers", "1", "--quiet"])
    assert out.exit_code == 0, out.output
    _, traces = load("pbvs_est", results=tmp_path / "r")
    gap = (traces["est_x"] - traces["x"]).abs()
    assert len(traces) == 21 and gap.notna().all() and 0 < gap.max() < 0.2


# --------------------------------------------------------------------------- final errors


def _err_at(pose, P_w, uv_star):
    return np.max(np.linalg.norm(cam.project(P_w, pose=pose)[0] - uv_star, axis=-1))


def test_final_err_px_is_the_true_projection_at_the_final_pose():
    P_w = targets.mkgrid(2, 0.5)
    uv_star = 512 + 200 * np.array([[-1, -1], [-1, 1], [1, 1], [1, -1]])
    # an episode that ends after a last big move (diverged), and one under heavy noise
    for r in (IBVS(cam, pose0=se3.trans(0, 0, -1) @ se3.rz(np.pi), diverge_limit=20.0).run(),
              IBVS(cam, noise=3.0, niter=30).run()):
        assert r.summary.final_err_px[0] == pytest.approx(_err_at(r.pose, P_w, uv_star),
                                                          rel=1e-9)
    assert r.summary.final_enorm[0] > 3.0  # the measured error: noise included


# --------------------------------------------------------------------------- warnings


@pytest.mark.parametrize("ctor, options, status", [
    (IBVS, {"noise": 1e300}, "diverged"),
    (IBVS, {"motion": "delta", "gain": 1e300, "diverge_limit": np.inf}, "diverged"),
    (PBVS, {"gain": 1e300, "diverge_limit": np.inf}, "singular"),
    (IBVSEllipse, {"model": CentralCamera(f=1e-300)}, "diverged"),
])
def test_extreme_values_end_with_a_status_and_no_warning(ctor, options, status):
    import warnings

    before = np.geterr()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ctor(cam, **options).run().status == status
    assert np.geterr() == before  # silenced for the run alone


def test_max_jcond_is_that_of_the_matrix_the_law_inverts():
    """For jacobian = "mean" the law inverts (L + L*)/2: at a rotation of pi/2 about the optical
    axis the 2x2 square's points are relabelled and that mean has rank 5 (the centred, symmetric
    square's singularity: experiments/exercises/chaumette_rotation.toml; the mean is Malis's 2004
    choice, not Chaumette's 1998), while the current Jacobian alone is well conditioned. The
    summary reports the mean's condition."""
    pstar = [[312, 312], [312, 712], [712, 712], [712, 312]]
    pose0 = se3.trans(0, 0, -1) @ se3.rz(np.pi / 2)
    mean = IBVS(cam, pose0=pose0, pstar=pstar, jacobian="mean").run()
    current = IBVS(cam, pose0=pose0, pstar=pstar, jacobian="current").run()
    assert mean.status == "singular" and mean.summary["max_jcond"].iloc[0] > 1e12
    assert current.status == "converged" and current.summary["max_jcond"].iloc[0] < 1e3


def test_pbvs_tracking_keeps_a_finite_estimate_over_a_failed_refit():
    """Where the refined estimate's residual is finite but the fresh PnP solution puts a point
    behind its camera (a NaN residual), the refined estimate is kept (the better of the two)."""
    from vsexp.control import pbvs

    B = 400
    rng = np.random.default_rng(0)
    P_g = np.broadcast_to(targets.mkgrid(2, 0.5), (B, 4, 3)).copy()
    T_true = np.broadcast_to(se3.trans(0, 0, 1), (B, 4, 4)).copy()
    uv0, _ = cam.project(targets.mkgrid(2, 0.5), pose=se3.inv(se3.trans(0, 0, 1)))
    uv = np.asarray(uv0, dtype=float)[None] + rng.normal(0, 200, (B, 4, 2))  # wild measurements
    refined, residual = pbvs.refine_pose(T_true, P_g, uv, cam)
    fresh = pbvs.reprojection_rms(pbvs.solvepnp(P_g, uv, np.broadcast_to(cam.K, (B, 3, 3))),
                                  P_g, uv, cam)
    case = np.isfinite(residual) & np.isnan(fresh)
    assert case.sum() > 10  # the situation arises
    out = pbvs.track_pose(T_true, P_g, uv, CentralCamera(np.full(B, 8e-3)), np.zeros(B))
    np.testing.assert_array_equal(out[case], refined[case])
    kept = pbvs.reprojection_rms(out, P_g, uv, cam)
    assert np.all(np.isfinite(kept[np.isfinite(residual) | np.isfinite(fresh)]))


def test_history_sorts_blocks_and_pending_rows_by_episode_then_step(monkeypatch):
    """`History.arrays` puts every row (joined blocks and rows still pending, of any shape) at
    its (episode, step) place, each column as recorded."""
    from vsexp.control import engine

    monkeypatch.setattr(engine, "HISTORY_BLOCK_ROWS", 5)
    rng = np.random.default_rng(3)
    h, rows = engine.History(), []
    for k in range(7):
        idx = np.sort(rng.choice(6, size=int(rng.integers(1, 5)), replace=False))
        s, n = rng.normal(size=(len(idx), 3, 2)), rng.integers(0, 9, len(idx))
        h.add(idx, k, s=s, n=n)
        rows += [(i, k, s[j], n[j]) for j, i in enumerate(idx)]
    assert h.blocks and h.pending  # both kinds of rows
    out = h.arrays()
    rows.sort(key=lambda r: (r[0], r[1]))
    np.testing.assert_array_equal(out["episode"], [r[0] for r in rows])
    np.testing.assert_array_equal(out["step"], [r[1] for r in rows])
    np.testing.assert_array_equal(out["s"], np.stack([r[2] for r in rows]))
    np.testing.assert_array_equal(out["n"], [r[3] for r in rows])
    assert out["n"].dtype == np.int64 and h.arrays() == {}
