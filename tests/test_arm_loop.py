"""The arm between the law and the camera (`vsexp.control.arm`): the camera-to-joint chain
J_c by central differences of the camera pose through vsexp's forward kinematics, damped least
squares, and one step of joint-space integration reproducing the free-flying camera's motion
exp(ν); the arm in the loop (`vsexp.control.arm_law`): its episodes against the free-flying
camera's, a batch against its episodes, its statuses and its settings."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from vsexp.common.errors import SpecError
from vsexp.config.spec import load_experiment
from vsexp.control import arm as al
from vsexp.geometry import se3
from vsexp.geometry.arm_models import ARMS
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import IBVS, PBVS
from vsexp.testing import episodes
from vsexp.testing.scene import NEAR as SCENE_NEAR

rng = np.random.default_rng(2025)
B = 6


def _setup(name):
    arm = ARMS[name]
    q = arm.qn + rng.uniform(-0.3, 0.3, (B, arm.n))
    T_f_c = se3.trans(*rng.uniform(-0.05, 0.05, (3, B))) @ se3.rpy(*rng.uniform(-1, 1, (3, B)))
    return arm, q, T_f_c


@pytest.mark.parametrize("name", sorted(ARMS))
def test_the_camera_jacobian_by_central_differences_of_the_camera_pose(name):
    """Column i of J_c is the camera-frame twist log(ᴮT_C(q)⁻¹ ᴮT_C(q + h e_i)) / h, centrally."""
    arm, q, T_f_c = _setup(name)
    T, J = al.camera_jacobian(arm, q, T_f_c)
    np.testing.assert_allclose(T, al.camera_pose(arm, q, T_f_c), atol=1e-15)
    h = 1e-6
    for i in range(arm.n):
        dq = np.zeros(arm.n)
        dq[i] = h
        fd = (se3.log(se3.inv(T) @ al.camera_pose(arm, q + dq, T_f_c))
              - se3.log(se3.inv(T) @ al.camera_pose(arm, q - dq, T_f_c))) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], fd, rtol=0, atol=1e-8)


@pytest.mark.parametrize("name", sorted(ARMS))
def test_damped_least_squares(name):
    """λ = 0: J q̇ = ν exactly (the minimum-norm solution for the redundant Panda); λ > 0: the
    minimiser of |J q̇ - ν|² + λ² |q̇|², whose gradient Jᵀ(J q̇ - ν) + λ² q̇ vanishes."""
    arm, q, T_f_c = _setup(name)
    J = al.camera_jacobian(arm, q, T_f_c)[1]
    nu = rng.normal(size=(B, 6))
    qd = al.resolve(J, nu, np.zeros(B))
    np.testing.assert_allclose((J @ qd[..., None])[..., 0], nu, atol=1e-10)
    np.testing.assert_allclose(qd, (np.linalg.pinv(J) @ nu[..., None])[..., 0], atol=1e-9)
    lam = np.full(B, 0.3)
    qd = al.resolve(J, nu, lam)
    Jt = np.swapaxes(J, -1, -2)
    grad = (Jt @ ((J @ qd[..., None])[..., 0] - nu)[..., None])[..., 0] + lam[:, None] ** 2 * qd
    np.testing.assert_allclose(grad, 0, atol=1e-10)
    assert np.all(np.linalg.norm((J @ qd[..., None])[..., 0] - nu, axis=1) > 1e-3)


@pytest.mark.parametrize("name", sorted(ARMS))
def test_a_step_in_joint_space_is_the_free_flying_cameras_motion(name):
    """The flow q̇ = J_c⁺ ν by Runge-Kutta steps moves the camera by exp(ν), falling with the
    fourth power of the substep: about 1e-10 for a step's twist of a few hundredths (m, rad)
    with 4 substeps. The engine's undamped step (`integrate`: for |ν| ≤ `NU_STEP` the
    predictor q + J_c⁺ ν and Newton corrections, `newton`; above it a Runge-Kutta step per
    `NU_STEP` of |ν| and one Newton correction) puts the camera at exp(ν) to about 1e-13
    (1e-11 asserted). The six-joint Puma's joints, which the camera's pose fixes, are the exact
    flow's (256 substeps) to 1e-9. The redundant Panda's differ from the flow's by its
    self-motion, the joint motion that keeps the camera still: some 3e-3 rad for twists of
    0.05 (the predictor's second-order error, which the minimum-norm corrections leave in the
    null space: O(|ν|²)), up to 1e-5 for twists of a tenth (the Runge-Kutta path); the camera
    does not see it (|J_c Δq| is second order in Δq)."""
    from vsexp.control.arm_kernels import NU_STEP

    arm, q, T_f_c = _setup(name)
    nu = rng.uniform(-0.03, 0.03, (B, 6))
    z = np.zeros(B)
    err = []
    for s in (1, 4, 16):
        q_next = al.flow(arm, q, T_f_c, nu, z, s)
        err.append(np.abs(al.camera_motion(arm, q, q_next, T_f_c) - se3.exp(nu)).max())
    assert err[1] < 1e-9 and err[2] < 1e-11
    assert err[1] < err[0] / 100 and err[2] < err[1] / 100  # 4⁴ = 256: fourth order
    for scale, tol in ((1.0, 1e-6), (10 / 3, 1e-5)):
        big = scale * nu
        q_next = al.integrate(arm, q, T_f_c, big, z)
        assert np.abs(al.camera_motion(arm, q, q_next, T_f_c) - se3.exp(big)).max() < 1e-11
        q_flow = al.flow(arm, q, T_f_c, big, z, 256)
        off = np.abs(q_next - q_flow).max()
        fast = np.linalg.norm(big, axis=1) <= NU_STEP
        if arm.n == 6:
            assert off < 1e-9
        else:  # the Panda: its self-motion, unseen by the camera
            assert np.max(np.abs(q_next - q_flow)[~fast], initial=0.0) < tol
            assert np.max(np.abs(q_next - q_flow)[fast], initial=0.0) < 1e-2
            J = al.camera_jacobian(arm, q_flow, T_f_c)[1]
            seen = (J @ (q_next - q_flow)[..., None])[..., 0]
            assert np.abs(seen).max() < 1e-4
    assert np.linalg.norm(10 / 3 * nu, axis=1).max() > 2 * NU_STEP  # (several substeps)
    # damped, the step is the flow's, by `SUBSTEPS` Runge-Kutta steps
    lam = np.full(B, 0.1)
    np.testing.assert_array_equal(al.integrate(arm, q, T_f_c, nu, lam),
                                  al.flow(arm, q, T_f_c, nu, lam, al.SUBSTEPS))


# --- the arm in the loop (`vsexp.control.arm_law`, robot.*)

cam = CentralCamera()
GOAL = se3.trans(0, 0, -1)  # the desired camera pose of the default desired.pose
NEAR = GOAL @ se3.exp(np.array([0.08, -0.05, -0.1, 0.05, -0.06, 0.3]))


@pytest.mark.parametrize("ctor", [IBVS, PBVS], ids=["ibvs", "pbvs"])
@pytest.mark.parametrize("name", sorted(ARMS))
def test_an_arm_far_from_limits_reproduces_the_free_flying_episode(ctor, name):
    """Undamped, from the nominal configuration, every step's camera pose is the free-flying
    camera's to 1e-9 (measured: about 2e-12; the RK4 error of each step, see above, corrected
    by the closed loop rather than accumulated)."""
    free = ctor(cam, pose0=NEAR).run()
    arm = ctor(cam, pose0=NEAR, settings={"robot.arm": name}).run()
    assert free.status == arm.status == "converged" and free.steps == arm.steps
    np.testing.assert_allclose(arm.history["pose"], free.history["pose"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(arm.pose, free.pose, rtol=0, atol=1e-9)


def test_a_batch_equals_its_episodes_one_by_one():
    B = 3
    poses = NEAR @ se3.exp(np.random.default_rng(3).normal(scale=0.05, size=(B, 6)))
    damping = np.array([0.0, 0.02, 0.2])
    batch = IBVS(cam, pose0=poses, record="none",
                 settings={"robot.arm": "panda", "robot.damping": damping}).run()
    for i in range(B):
        one = IBVS(cam, pose0=poses[i], record="none",
                   settings={"robot.arm": "panda", "robot.damping": damping[i]}).run()
        assert one.status == batch.status[i] and one.steps == batch.steps[i]
        np.testing.assert_array_equal(one.pose, batch.pose[i])
    assert batch.steps[2] > batch.steps[0]  # the damped arm lags its command


def _at_joint_limit(limits: str):
    """An ArmLaw on the Puma with joint 1 a hair below its upper limit, and a step's camera
    twist that turns joint 1 forward alone."""
    from vsexp.control.arm_law import ArmLaw, ArmState, arm_params

    arm = ARMS["puma560"]
    q = arm.qn.copy()
    q[0] = arm.qlim[1, 0] - 1e-3
    p = arm_params(arm, [list(q)], np.eye(4)[None], np.zeros(1), [limits])
    J = al.camera_jacobian(arm, q[None], p.T_f_c)[1]
    law = ArmLaw(SimpleNamespace(uses_plane=False, uses_image=False), arm, p)
    law._cond_limit = np.array([1e8])
    state = ArmState(None, q[None], p=p, reached=np.ones(1, dtype=bool),
                     joint_path=np.zeros(1), min_manip=np.full(1, np.inf), max_dq=np.zeros(1))
    return law, state, 0.05 * J[:, :, 0]


def test_joint_limits_stop_the_episode_or_clamp_the_joint():
    from vsexp.control.arm_law import JOINT_LIMIT

    law, state, v = _at_joint_limit("stop")
    assert law.halted(state, v)[0] == JOINT_LIMIT
    law, state, v = _at_joint_limit("clamp")
    assert law.halted(state, v)[0] == 0
    assert state.q_next[0, 0] == ARMS["puma560"].qlim[1, 0]
    assert np.abs(state.q_next[0, 1:] - state.q[0, 1:]).max() < 1e-3  # the others barely move


def test_the_episode_statuses_of_the_arm():
    """A start at the Puma's wrist singularity (q5 = 0) ends at once as arm_singular; an arm
    started at a joint's limit ends as joint_limit where the servo drives it past."""
    q0 = list(ARMS["puma560"].qn)
    q0[4] = 0.0
    run = IBVS(cam, pose0=NEAR, settings={"robot.arm": "puma560", "robot.q0": [q0]}).run()
    assert run.status == "arm_singular" and run.steps == 0
    statuses = set()
    for end in (0, 1):
        q0 = list(ARMS["panda"].qn)
        q0[0] = ARMS["panda"].qlim[end, 0]
        statuses.add(IBVS(cam, pose0=NEAR, settings={"robot.arm": "panda",
                                                        "robot.q0": [q0]}).run().status)
    assert "joint_limit" in statuses


def _spec(tmp_path, text):
    spec = tmp_path / "a.toml"
    spec.write_text(f'name = "a"\n{text}')
    return spec


@pytest.mark.parametrize("text, key, words", [
    ("[robot]\ndamping = 0.1\n", "robot.damping", ""),
    ('[robot]\narm = "puma"\n', "robot.arm", "puma560"),
    ('[robot]\narm = "panda"\nq0 = [0, 0, 0]\n', "robot.q0", "3 joint angles given; the panda"),
    ('[robot]\narm = "puma560"\nq0 = [0, 0, 0, 0, 3, 0]\n', "robot.q0", "joint 5 at 3 rad"),
    ('[robot]\narm = "panda"\n[controller]\nlaw = "pan_tilt"\n', "robot.arm", ""),
    ('[robot]\narm = "panda"\n[controller]\nmotion = "delta"\n', "robot.arm", "'delta'"),
    ('[robot]\narm = "panda"\n[loop]\nlatency = 1\n', "robot.arm", "ideal loop"),
])
def test_bad_arm_settings_get_one_message_each(tmp_path, text, key, words):
    with pytest.raises(SpecError, match=key.replace(".", r"\.")) as info:
        load_experiment(_spec(tmp_path, text))
    assert words in str(info.value)


def test_the_arm_settings_are_sweepable(tmp_path):
    spec = _spec(tmp_path, '[robot]\narm = "panda"\n[sweep.grid]\n"robot.damping" = [0.0, 0.1]\n'
                 '"robot.limits" = ["stop", "clamp"]\n"robot.speed_limits" = ["on", "off"]\n')
    assert len(load_experiment(spec).sweep) == 8


# --- the start solved by inverse kinematics, the arm's metrics, its joint speed limits

@pytest.mark.parametrize("name", sorted(ARMS))
def test_inverse_kinematics_reaches_a_reachable_pose_bit_identically_in_any_batch(name):
    """`solve` from qn puts the camera at ᴮT_C(q*) of joints q* up to 0.5 rad from qn, to
    1e-10, and each episode's answer is the same bits alone as in the batch."""
    arm = ARMS[name]
    g = np.random.default_rng(11)
    q_true = arm.qn + g.uniform(-0.5, 0.5, (B, arm.n))
    T_f_c = se3.trans(0, 0, 0.05)[None].repeat(B, axis=0)
    target = al.camera_pose(arm, q_true, T_f_c)
    qn = np.broadcast_to(arm.qn, (B, arm.n))
    q, ok = al.solve(arm, target, T_f_c, qn)
    assert ok.all()
    np.testing.assert_allclose(al.camera_pose(arm, q, T_f_c), target, rtol=0, atol=1e-10)
    for i in (0, B - 1):
        one, ok_one = al.solve(arm, target[i:i + 1], T_f_c[i:i + 1], qn[i:i + 1])
        np.testing.assert_array_equal(one[0], q[i])
        assert ok_one[0]
    # a pose 3 m from the base is beyond either arm's reach
    far = target @ se3.trans(0, 0, -3.0)
    assert not al.solve(arm, far, T_f_c, qn)[1].any()


def test_the_start_is_the_initial_pose_from_the_base_at_the_goal():
    """robot.q0 unset: the base T_w_b = T_w_goal ᴮT_C(qn)⁻¹ (the arm nominal at the goal),
    and the start's joints put the camera at initial.pose from that base."""
    from vsexp.control.arm_law import arm_params, start_joints

    arm = ARMS["panda"]
    T_f_c = se3.trans(0, 0, 0.03)[None]
    p = arm_params(arm, [None], T_f_c, np.zeros(1), ["stop"])
    q0, reached = start_joints(arm, p, NEAR[None], GOAL[None])
    T_w_b = GOAL @ se3.inv(al.camera_pose(arm, arm.qn[None], T_f_c)[0])
    assert reached[0]
    np.testing.assert_allclose(T_w_b @ al.camera_pose(arm, q0, T_f_c)[0], NEAR, atol=1e-10)
    assert np.abs(q0[0] - arm.qn).max() > 0.05  # the joints moved from the nominal ones


def _hand_metrics(arm, run, T_f_c, period=1.0):
    """The arm's metrics integrated by hand from the recorded commands: the joints from the
    start's inverse kinematics through `control.arm.integrate`, step by step."""
    from vsexp.geometry.arm_kinematics import jacob0, manipulability

    qn = arm.qn[None]
    T_w_b = GOAL @ se3.inv(al.camera_pose(arm, qn, T_f_c)[0])
    q = al.solve(arm, (se3.inv(T_w_b) @ NEAR)[None], T_f_c, qn)[0]
    path, manip, speed = 0.0, [], 0.0
    for v in run.history["vel"]:
        manip.append(manipulability(jacob0(arm, q))[0])
        if np.any(v != 0):
            q_next = al.integrate(arm, q, T_f_c, v[None], np.zeros(1))
            path += float(np.linalg.norm(q_next - q))
            speed = max(speed, float(np.abs(q_next - q).max()) / period)
            q = q_next
    return path, min(manip), speed


@pytest.mark.parametrize("ctor", [IBVS, PBVS], ids=["ibvs", "pbvs"])
def test_the_arm_metrics_are_the_hand_integrated_joint_path(ctor):
    """joint_path, min_manipulability and max_joint_speed of a real episode are those of the
    joints integrated by hand from its recorded commands (the manipulability by the flange's
    J0 here, the engine's by the camera's: equal); NaN for the free-flying camera."""
    arm = ARMS["panda"]
    run = ctor(cam, pose0=NEAR, niter=12, settings={"robot.arm": "panda",
                                                     "loop.period": 0.5}).run()
    row = run.summary.iloc[0]
    path, manip, speed = _hand_metrics(arm, run, np.eye(4)[None], period=0.5)
    assert path > 0.05
    np.testing.assert_allclose([row.joint_path, row.min_manipulability, row.max_joint_speed],
                               [path, manip, speed], rtol=1e-9)
    free = ctor(cam, pose0=NEAR, niter=12).run().summary.iloc[0]
    assert np.isnan([free.joint_path, free.min_manipulability, free.max_joint_speed]).all()


def test_speed_limits_scale_the_whole_joint_step():
    """speed_scale keeps the step's direction and brings its largest |Δq_i| / dq_max_i to 1;
    in the loop at 0.02 s per step the Panda's joint speeds stay within qd_max (rad/s) with
    robot.speed_limits = "on" and exceed it with "off", and the limited episode is slower."""
    from vsexp.control.arm_law import speed_scale

    dq = np.array([[0.3, -0.1, 0.05], [0.01, 0.0, 0.0]])
    lim = np.array([[0.1, 1.0, 1.0], [1.0, 1.0, 1.0]])
    s = speed_scale(dq, lim)
    assert s[0] == pytest.approx(1 / 3) and s[1] == 1.0
    np.testing.assert_allclose(np.max(np.abs(s[:, None] * dq) / lim, axis=1), [1.0, 0.01])
    start = GOAL @ se3.rz(1.2)
    on, off = (IBVS(cam, pose0=start, settings={"robot.arm": "panda", "loop.period": 0.02,
                                                "robot.speed_limits": m}).run()
               for m in ("on", "off"))
    qd_7 = ARMS["panda"].qd_max[6]  # joint 7 turns the camera about its axis: the fastest
    assert on.summary.max_joint_speed[0] == pytest.approx(qd_7, rel=1e-12)  # and it binds
    assert off.summary.max_joint_speed[0] > 2 * qd_7
    assert on.status == off.status == "converged" and on.steps > off.steps


def test_an_unreachable_start_ends_at_once_and_the_period_is_read_with_an_arm(tmp_path):
    run = IBVS(cam, pose0=GOAL @ se3.trans(0, 0, -3), settings={"robot.arm": "panda"}).run()
    assert run.status == "unreachable" and run.steps == 0
    assert len(load_experiment(_spec(tmp_path, '[robot]\narm = "panda"\n[loop]\n'
                                     'period = 0.01\n')).sweep) == 1
    with pytest.raises(SpecError, match=r"loop\.period"):
        load_experiment(_spec(tmp_path, "[loop]\nperiod = 0.01\n"))


def test_a_half_turn_of_the_camera_is_solved_the_way_round_the_limits_allow():
    """A half turn about the optical axis from the Panda's nominal pose: the iteration may
    turn joint 7 past its limit (qn's π/4 + π, the others barely moving), and a full turn
    back brings it within."""
    arm = ARMS["panda"]
    T_f_c = np.eye(4)[None]
    qn = arm.qn[None]
    target = al.camera_pose(arm, qn, T_f_c) @ se3.rz(np.pi)
    q, ok = al.solve(arm, target, T_f_c, qn)
    assert ok[0]
    np.testing.assert_allclose(al.camera_pose(arm, q, T_f_c), target, atol=1e-10)
    assert q[0, 6] < -1.5  # joint 7 went (mostly) the other way round, from π/4


@pytest.mark.parametrize("check", sorted(episodes.CHECKS))
@pytest.mark.parametrize("ctor", [IBVS, PBVS], ids=["ibvs", "pbvs"])
def test_the_servo_contract_holds_over_the_arm(check, ctor):
    """The contract's episode checks (`vsexp.testing.episodes`: a batch is its episodes and
    any cut of it bit for bit, a NaN episode ends alone, a history and the generic step change
    nothing) with a Panda carrying the camera from the contract's near starts."""
    def make(starts, record="none", niter=60, noise=0.0):
        return ctor(cam, pose0=starts, record=record, niter=niter, noise=noise,
                    seed=np.arange(len(starts)), settings={"robot.arm": "panda"})

    fn = episodes.CHECKS[check]
    fn(make, SCENE_NEAR, *((0.0,) if check in episodes.COMPARE_STEPS else ()))


@pytest.mark.parametrize("name", sorted(ARMS))
def test_the_compiled_arm_step_is_the_numpy_chain(name):
    """`arm_kernels.arm_step` against `control.arm` (the reference): the camera Jacobian, the
    integrated joints, the camera's motion and the manipulability to rounding, undamped and
    damped, without speed limits or joint limits in the way."""
    from vsexp.control import arm_kernels
    from vsexp.geometry.arm_kinematics import manipulability

    arm, q, T_f_c = _setup(name)
    nu = rng.uniform(-0.03, 0.03, (B, 6))
    damping = np.r_[np.zeros(B // 2), np.full(B - B // 2, 0.1)]
    lo, hi = np.full(arm.n, -10.0), np.full(arm.n, 10.0)
    q_next, over, J = np.empty((B, arm.n)), np.empty(B, dtype=bool), np.empty((B, 6, arm.n))
    manip, cond2, D = np.empty(B), np.empty((B, 2)), np.empty((B, 4, 4))
    arm_kernels.arm_step(arm.links, arm.offset, q, np.ascontiguousarray(T_f_c), nu, damping,
                         np.full((B, arm.n), np.inf), lo, hi, np.zeros(B, dtype=bool),
                         al.SUBSTEPS, q_next, over, J, manip, cond2, D)
    np.testing.assert_allclose(J, al.camera_jacobian(arm, q, T_f_c)[1], rtol=0, atol=1e-13)
    ref = al.integrate(arm, q, T_f_c, nu, damping)
    np.testing.assert_allclose(q_next, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(D, al.camera_motion(arm, q, ref, T_f_c), rtol=0, atol=1e-12)
    np.testing.assert_allclose(manip, manipulability(J), rtol=1e-10)
    # the bounds on cond(J_c)²: max diag(J Jᵀ) max diag((J Jᵀ)⁻¹) ≤ cond² ≤ tr(J Jᵀ) tr((J Jᵀ)⁻¹)
    cond = np.linalg.cond(J)
    A = J @ np.swapaxes(J, -1, -2)
    Ai = np.linalg.inv(A)
    tr = np.trace(A, axis1=1, axis2=2) * np.trace(Ai, axis1=1, axis2=2)
    diag = np.diagonal(A, axis1=1, axis2=2).max(1) * np.diagonal(Ai, axis1=1, axis2=2).max(1)
    np.testing.assert_allclose(cond2, np.stack([diag, tr], axis=1), rtol=1e-9)
    assert np.all((cond2[:, 0] <= cond ** 2 * (1 + 1e-9)) & (cond ** 2 <= cond2[:, 1]))
    assert not over.any()
