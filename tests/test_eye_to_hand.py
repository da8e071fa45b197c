"""End-point open-loop servoing (`vsexp.control.eye_to_hand`, `eye_to_hand_pbvs`, exercise
7a-d): a camera fixed in the world sees the end-effector's points and the goal. The adjoint and
the fixed camera's motion in the end-effector's frame; the eye-to-hand interaction matrix
proven by central differences of the real projection of the end-effector's points moved by
their own twist; with a perfect camera model both laws bring the end-effector to the desired
relative pose, IBVS also with a constant depth (its matrix at that depth); a batch is its
episodes, bit for bit, for any cut (noise included); the settings refused where no episode
reads them, and each bad input with one message."""

from __future__ import annotations

import numpy as np
import pytest

from vsexp.common.errors import SpecError
from vsexp.config.spec import load_experiment
from vsexp.control.engine import observe
from vsexp.control.eye_to_hand import adjoint, camera_motion, transform_twist
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import build
from vsexp.testing.scene import concat, same

cam = CentralCamera()
GOAL = targets.mkgrid(2, 0.5)
H = 1e-6
rng = np.random.default_rng(11)
# end-effector starts (world-from-end-effector) about the desired SE3(0,0,-1), turned and moved
STARTS = np.stack([se3.trans(*rng.uniform(-0.3, 0.3, 3) + np.array([0, 0, -1.5]))
                   @ se3.exp(np.r_[0, 0, 0, rng.uniform(-0.3, 0.3, 3)]) for _ in range(5)])
LAWS = {"ibvs": ("ibvs", {"controller.law": "eye_to_hand"}),
        "pbvs": ("eye_to_hand_pbvs", {})}


def _servo(which: str, starts=STARTS, **options):
    ctype, settings = LAWS[which]
    settings = {**settings, **options.pop("settings", {})}
    options.setdefault("seed", np.arange(len(starts)))
    return build(ctype, cam, GOAL, starts, settings=settings, **options)


def _first_step(servo):
    """The servo's law started on its episodes and taken through step 0's error and command,
    noise-free (its matrix formed): the law, the episodes and the law's state."""
    law, ep = servo.law, servo.episodes
    state = law.start(ep, lambda T: observe(ep, T, 0, False)[0])
    obs = observe(ep, ep.T0, 0, False)[0]
    law.error(state, ep, obs, 0)
    law.command(state, ep, obs, exact=True)
    return law, ep, state


def test_the_adjoint_carries_a_twist_from_frame_to_frame():
    X = se3.trans(0.3, -0.2, 0.5) @ se3.rpy(0.4, -0.3, 1.1)
    xi = np.array([0.1, -0.2, 0.3, 0.2, 0.1, -0.3])
    np.testing.assert_allclose(X @ se3.exp(xi) @ se3.inv(X),
                               se3.exp(transform_twist(adjoint(X[None]), xi[None])[0]),
                               atol=1e-14)


def test_the_fixed_camera_moves_in_the_end_effectors_frame_as_the_end_effector_moves():
    T_w_c = se3.trans(0.5, 0.5, -5)
    T_w_e = se3.trans(0.2, -0.1, -2) @ se3.rpy(0.3, -0.2, 0.5)
    v = np.array([0.02, -0.01, 0.05, 0.03, -0.02, 0.04])
    T = se3.inv(T_w_e) @ T_w_c  # the engine's pose: the camera in the end-effector's frame
    moved = se3.inv(T_w_e @ se3.exp(v)) @ T_w_c
    np.testing.assert_allclose(T @ camera_motion(T[None], v[None])[0], moved, atol=1e-14)


@pytest.mark.parametrize("error", ["SE3()", "SE3(0.05,-0.02,0.1)*SE3.RPY(0.02,-0.03,0.05)"])
def test_the_eye_to_hand_interaction_matrix_through_the_real_projection(error):
    """L_eth = -L_p Ad(C_T_E) by central differences of the fixed camera's projection of the
    end-effector's points as the end-effector moves by exp(±h e_i) in its own frame: with an
    extrinsics error the law's matrix is that of the camera where its model puts it."""
    _, ep, state = _first_step(_servo("ibvs", settings={"eyetohand.camera_error": error}))
    p = ep.law_params
    for b in range(len(STARTS)):
        T_w_e = p.T_w_c[b] @ se3.inv(ep.T0[b])
        np.testing.assert_allclose(T_w_e, STARTS[b], atol=1e-12)
        L = state.L[b]
        fd = np.empty_like(L)
        for i in range(6):
            d = np.zeros(6)
            d[i] = H
            plus, minus = (cam.project(p.P_e[b], pose=se3.inv(T_w_e @ se3.exp(s * d))
                                       @ p.T_w_c_model[b])[0] for s in (1, -1))
            fd[:, i] = ((plus - minus) / (2 * H)).ravel()
        if error == "SE3()":  # the model's camera is the true one: the law's own matrix
            np.testing.assert_allclose(L, fd, rtol=1e-6, atol=1e-4)
        else:  # the law's adjoint is the model camera's, its L_p the true image's
            assert not np.allclose(L, fd, rtol=1e-3, atol=1e-2)


def test_the_desired_image_is_the_end_effectors_points_at_the_desired_relative_pose():
    ep = _servo("ibvs").episodes
    law = _servo("ibvs").law
    state = law.start(ep, lambda T: observe(ep, T, 0, False)[0])
    np.testing.assert_allclose(state.s_star.reshape(ep.uv_star.shape), ep.uv_star, atol=1e-6)


@pytest.mark.parametrize("which", LAWS)
def test_with_a_perfect_camera_model_the_end_effector_reaches_the_desired_relative_pose(which):
    eterm = {"ibvs": 1e-9, "pbvs": 1e-10}[which]
    r = _servo(which, niter=3000, eterm=eterm).run()
    assert list(r.status) == ["converged"] * len(STARTS)
    s = r.summary
    # (the rotation angle's floor: an arccos near 1 resolves about 1e-8 rad)
    assert s.pose_err_t.max() < 1e-8 and s.pose_err_r.max() < 1e-7
    assert s.final_err_px.max() < 1e-6
    # the engine's final pose is the fixed camera in the end-effector's frame
    ep = _servo(which).episodes
    T_w_e = ep.law_params.T_w_c @ se3.inv(r.engine.pose)
    T_w_ed = se3.inv(ep.law_params.T_e_g)  # the goal is the world's origin
    np.testing.assert_allclose(T_w_e, T_w_ed, atol=1e-8)


def test_ibvs_with_a_constant_depth_inverts_the_matrix_at_that_depth_and_converges():
    """controller.depth = a number, as for eye-in-hand IBVS: the law's matrix is L_eth with
    every end-effector point at that depth (central differences at the true depths differ),
    and the end-effector still reaches the desired relative pose (the camera ~4 m away)."""
    from vsexp.control.eye_to_hand import eye_to_hand_jacobian

    law, ep, state = _first_step(_servo("ibvs", depth=3.0))
    p = ep.law_params
    N = p.P_e.shape[1]
    at_3m = law.features.depth_constant(np.full(len(STARTS), 3.0))
    L_p = law.features.interaction(state.meas, at_3m, ep.cam_model)
    T_c_e = se3.inv(p.T_w_c) @ p.T_w_c @ se3.inv(ep.T0)
    np.testing.assert_array_equal(state.L, eye_to_hand_jacobian(L_p, T_c_e))
    t_state = _first_step(_servo("ibvs"))[2]
    assert not np.allclose(state.L, t_state.L, rtol=1e-2)  # the depths the true law reads
    r = _servo("ibvs", depth=3.0, niter=3000, eterm=1e-9).run()
    assert list(r.status) == ["converged"] * len(STARTS)
    assert r.summary.pose_err_t.max() < 1e-8 and r.summary.pose_err_r.max() < 1e-7
    # one depth per end-effector point and episode
    per_point = _servo("ibvs", depth=np.full((len(STARTS), N), 3.0), niter=50).run().engine
    same(_servo("ibvs", depth=3.0, niter=50).run().engine, per_point, "a list of one depth: ")


@pytest.mark.parametrize("which", LAWS)
def test_a_wrong_focal_length_moves_where_the_end_effector_stops(which):
    r = _servo(which, niter=3000, eterm=1e-6 if which == "ibvs" else 1e-7,
               settings={"model.f": 8.4e-3}).run()
    assert list(r.status) == ["converged"] * len(STARTS)
    assert r.summary.pose_err_t.min() > 1e-3


@pytest.mark.parametrize("which", LAWS)
def test_a_batch_is_its_episodes_for_any_cut_with_noise(which):
    """Each episode its own seed (its noise on the end-effector's and the goal's images)."""
    seeds = np.arange(len(STARTS)) + 40

    def run(rows):
        return _servo(which, STARTS[rows], noise=0.3, niter=80, seed=seeds[rows]).run().engine

    whole = run(slice(None))
    assert len(set(whole.final_enorm)) == len(STARTS)
    same(whole, concat([run(slice(i, i + 1)) for i in range(len(STARTS))]), "one by one: ")
    same(whole, concat([run(slice(0, 3)), run(slice(3, None))]), "cut in two: ")


def _refused(tmp_path, text: str, key: str, words: str = "") -> None:
    spec = tmp_path / "e.toml"
    spec.write_text(f'name = "e"\n{text}')
    with pytest.raises(SpecError, match=key.replace(".", r"\.")) as e:
        load_experiment(spec)
    assert words in str(e.value) and "\n" not in e.value.message


def test_the_settings_are_refused_where_no_episode_reads_them(tmp_path):
    _refused(tmp_path, '[eyetohand]\ncamera = "SE3(0,0,-5)"\n', "eyetohand.camera", "not used")
    _refused(tmp_path, '[controller]\ntype = "eye_to_hand_pbvs"\n[eyetohand]\n'
             'camera_error = "SE3(0.01,0,0)"\n', "eyetohand.camera_error", "not used")
    spec = tmp_path / "ok.toml"
    spec.write_text('name = "ok"\n[controller]\nlaw = "eye_to_hand"\n[sweep.grid]\n'
                    '"eyetohand.camera" = ["SE3(0.5,0.5,-5)", "SE3(0.3,0.5,-5)"]\n'
                    '"eyetohand.camera_error" = ["SE3()", "SE3.Rx(0.01)"]\n')
    assert len(load_experiment(spec).sweep) == 4


def test_bad_input_gets_one_message_each(tmp_path):
    law = '[controller]\nlaw = "eye_to_hand"\n'
    _refused(tmp_path, law + '[eyetohand]\ncamera = "SE3(0,0,1)"\n', "initial.pose",
             "behind the fixed camera")
    _refused(tmp_path, law + '[eyetohand]\npoints = [[0,0,0],[0.1,0,0],[0,0.1,0]]\n',
             "eyetohand.points", "at least 4")
    _refused(tmp_path, law + '[eyetohand]\npoints = [[0,0,0],[0.1,0,0],[0,0.1,0],[0,0,0.1]]\n',
             "eyetohand.points", "planar or at least 6")
    _refused(tmp_path, law + 'motion = "delta"\n', "controller.motion", "exponential")
    _refused(tmp_path, law + 'depth = [3.0, 3.0, 3.0, 3.0, 3.0]\n', "controller.depth",
             "one per end-effector point")
    _refused(tmp_path, law + '[loop]\nlatency = 1\n', "controller.law", "ideal loop")
    _refused(tmp_path, '[controller]\ntype = "eye_to_hand_pbvs"\n[robot]\narm = "panda"\n',
             "robot.arm", "not used")


def test_the_python_api_refuses_what_the_spec_refuses():
    from vsexp.run.servo import ArgumentError

    with pytest.raises(ArgumentError, match="ideal loop"):
        _servo("pbvs", settings={"loop.latency": 1})
