"""A rig of cameras on one controlled frame (`vsexp.control.rig_ibvs`, `vsexp.geometry.rig`):
the stacked interaction matrix after each camera's adjoint, proven by central differences
through the real projection; a stereo episode is two monocular feature sets stacked by hand; a
one-camera rig at the identity is monocular IBVS; stereo triangulation recovers the true
depths; a batch of different rigs and noise is its episodes, bit for bit, in any cut; a point
behind one camera ends the episode as behind_camera, and one leaving a camera's own image as
left_image (controller.fov = "fail"); each bad input one message."""

from __future__ import annotations

import numpy as np
import pytest

from tests.runner_helpers import assert_spec_message
from vsexp.control.engine import observe
from vsexp.geometry import rig, se3, targets
from vsexp.geometry.camera import CentralCamera, point_jacobian
from vsexp.run.servo import build

cam = CentralCamera()
P_g = targets.mkgrid(2, 0.5)
T0 = se3.trans(0.3, 0.2, -2.5) @ se3.rz(0.4) @ se3.rx(0.05)
H = 1e-6


def servo(T, *, kind="ibvs", depth="true", settings=None, **options):
    options.setdefault("record", "none")
    return build(kind, cam, P_g, T, depth=depth,
                 settings={"controller.law": "rig", **(settings or {})}, **options)


def rig_features(s, T):
    """The rig law's stacked measurement s (B, m) and interaction matrix at camera poses T."""
    law, ep = s.law, s.episodes
    state = law.start(ep, lambda X: observe(ep, X, 0, False)[0])
    obs = observe(ep, T, 0, False, law.uses_plane)[0]
    law.error(state, ep, obs, 0)
    return state.meas.s, law.interaction(state, ep)


RIGS = [{"rig.baseline": 0.2}, {"rig.baseline": 0.5, "rig.vergence": 0.3},
        {"rig.layout": "mounts",
         "rig.mounts": [[[0.1, -0.05, 0.02, 0.1, -0.2, 0.3], [-0.2, 0.1, -0.1, -0.05, 0.15, -1.0],
                         [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]],
         "rig.f": [[6e-3, 8e-3, 12e-3]], "rig.width": [[640, 1024, 800]],
         "rig.height": [[480, 1024, 600]]}]


@pytest.mark.parametrize("kind", ["ibvs", "ibvs_lines", "ibvs_normalized", "ibvs_points_lines"])
@pytest.mark.parametrize("settings", RIGS, ids=["stereo", "verged", "three"])
def test_the_rig_stack_after_the_adjoint_by_central_differences(kind, settings):
    """Column j of the stacked matrix is the rate of the rig's features along the rig's twist
    e_j (the engine moves the rig frame T by T exp(ν)), measured through the law's own
    measurement of each camera's view."""
    s = servo(T0, kind=kind, settings=settings)
    _, L = rig_features(s, T0[None])
    cols = []
    for j in range(6):
        e = np.zeros(6)
        e[j] = H
        plus = rig_features(s, (T0 @ se3.exp(e))[None])[0]
        minus = rig_features(s, (T0 @ se3.exp(-e))[None])[0]
        cols.append((plus - minus) / (2 * H))
    fd = np.stack(cols, axis=-1)
    scale = np.max(np.abs(fd), axis=1, keepdims=True)
    np.testing.assert_allclose(L / scale, fd / scale, atol=1e-6)


def _by_hand(T, mounts, fpix, u0, v0):
    """Each camera's pixels (C, N, 2), depths (C, N) and its own point matrix (C, 2N, 6) at
    rig pose T, through `CentralCamera.project` at the camera's world pose T · ʳT_c."""
    out = []
    for M, f, a, b in zip(mounts, fpix, u0, v0, strict=True):
        c = CentralCamera(f * cam.rho, cam.rho, (2 * a, 2 * b))
        Tc = T @ M
        uv = c.project(P_g, pose=Tc)[0]
        Z = (P_g - Tc[:3, 3]) @ Tc[:3, 2]
        out.append((uv, Z, point_jacobian(uv[None], 1.0 / Z[None], f, a, b)[0]))
    return out


def _adjoint_inverse(M):
    R, t = M[:3, :3], M[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R.T
    A[:3, 3:] = -R.T @ se3.skew(t)
    return A


def test_the_point_stack_is_each_cameras_point_matrix_through_its_adjoint():
    """The same matrix from each camera's own projection and Eq. 15.6 (numpy's products)."""
    s = servo(T0, settings=RIGS[2])
    p = s.episodes.law_params
    _, L = rig_features(s, T0[None])
    hand = [Lc @ _adjoint_inverse(M) for M, (_, _, Lc) in
            zip(p.mounts[0], _by_hand(T0, p.mounts[0], p.fpix[0], p.u0[0], p.v0[0]),
                strict=True)]
    np.testing.assert_allclose(L[0], np.concatenate(hand), rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("settings", RIGS[1:], ids=["verged", "three"])
def test_a_rig_episode_is_its_cameras_monocular_features_stacked_by_hand(settings):
    """Forty steps of the rig law against a loop written out here: each camera's pixels from
    its own projection at T · ʳT_c, its point matrix (Eq. 15.6) times Ad(ʳT_c⁻¹), stacked;
    v = λ J⁺ (s* − s) with numpy's pseudo-inverse, T ← T exp(v)."""
    K, gain = 40, 0.1
    s = servo(T0, settings=settings, gain=gain, niter=K, eterm=0.0, record="full")
    r = s.run()
    p, ep = s.episodes.law_params, s.episodes
    mounts = p.mounts[0]
    Tg = ep.T_w_goal[0]
    s_star = np.concatenate([uv.ravel() for uv, _, _ in
                             _by_hand(Tg, mounts, p.fpix[0], p.u0[0], p.v0[0])])
    T, vels = T0.copy(), []
    for _ in range(K):
        views = _by_hand(T, mounts, p.fpix[0], p.u0[0], p.v0[0])
        J = np.concatenate([Lc @ _adjoint_inverse(M) for M, (_, _, Lc) in
                            zip(mounts, views, strict=True)])
        e = s_star - np.concatenate([uv.ravel() for uv, _, _ in views])
        v = gain * np.linalg.pinv(J) @ e
        vels.append(v)
        T = T @ se3.exp(v)
    np.testing.assert_allclose(np.asarray(r.engine.history["vel"])[:K], np.array(vels),
                               rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(r.engine.pose[0], T, atol=1e-10)


def test_a_one_camera_rig_at_the_identity_is_monocular_ibvs():
    one = {"rig.layout": "mounts", "rig.mounts": [[[0, 0, 0, 0, 0, 0]]]}
    rig_run = servo(T0, settings=one, noise=0.0).run().engine
    mono = build("ibvs", cam, P_g, T0, record="none").run().engine
    assert list(rig_run.status) == list(mono.status) == [1]
    np.testing.assert_array_equal(rig_run.steps, mono.steps)
    np.testing.assert_allclose(rig_run.pose, mono.pose, atol=1e-12)


def test_stereo_triangulation_recovers_the_true_depths_and_noise_spreads_them():
    P = np.array([[0.3, -0.2, 2.0], [-0.5, 0.4, 3.5], [0.0, 0.0, 1.2]])[None]
    mounts = rig.stereo_mounts(np.array([0.3]), np.array([0.2]))
    fpix, u0, v0 = (np.full((1, 2), x) for x in (800.0, 512.0, 512.0))
    uv = np.stack([rig.project(rig.to_camera(P, mounts[:, c]), fpix[:, c], u0[:, c], v0[:, c])
                   for c in range(2)], axis=1)
    np.testing.assert_allclose(rig.triangulate(uv, mounts, fpix, u0, v0), P, atol=1e-12)
    noisy = uv + np.random.default_rng(0).normal(0, 0.5, uv.shape)
    err = np.abs(rig.triangulate(noisy, mounts, fpix, u0, v0)[..., 2] - P[..., 2])
    assert np.all(err > 0) and np.all(err < 0.2), err  # depth error grows as Z² / (f b)


def test_a_noise_free_stereo_episode_has_the_true_depths():
    r = servo(T0, depth="stereo").run()
    assert r.summary.status.tolist() == ["converged"]
    assert r.summary.depth_err.iloc[0] < 1e-12


def test_a_batch_of_rigs_and_noise_is_its_episodes_in_any_cut():
    """Different baselines, vergences and seeds per episode under noise, with the stereo depth:
    each episode's numbers are its own, one by one and in two cuts, bit for bit."""
    B = 5
    starts = np.stack([se3.trans(0.1 * i, -0.05 * i, -2.5) @ se3.rz(0.1 * i) for i in range(B)])
    base = np.linspace(0.1, 0.6, B)
    verg = np.linspace(0.0, 0.3, B)

    def run(rows):
        return servo(starts[rows], depth="stereo", noise=0.5, seed=np.arange(B)[rows],
                     niter=60, settings={"rig.baseline": base[rows].tolist(),
                                         "rig.vergence": verg[rows].tolist()}).run().engine

    whole = run(np.arange(B))
    parts = [run(np.array([i])) for i in range(B)]
    cut = [run(np.arange(3)), run(np.arange(3, B))]
    for pieces in (parts, cut):
        for name, values in whole.metrics.items():
            np.testing.assert_array_equal(values, np.concatenate([p.metrics[name] for p in pieces]),
                                          err_msg=name)
        np.testing.assert_array_equal(whole.pose, np.concatenate([p.pose for p in pieces]))
        np.testing.assert_array_equal(whole.status, np.concatenate([p.status for p in pieces]))


def test_a_point_behind_a_rig_camera_ends_the_episode_as_behind_camera():
    """A start where one camera of the rig (1 m to the side, turned 0.6 rad outward) has a
    target point behind it, while the rig's reference camera faces the target, ends there."""
    r = servo(se3.trans(0, 0, -1.0) @ se3.ry(0.8),
              settings={"rig.layout": "mounts",
                        "rig.mounts": [[[0, 0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0.6, 0]]]},
              niter=5).run()
    assert r.summary.status.tolist() == ["behind_camera"]
    assert r.summary.steps.tolist() == [0]


def test_a_point_leaving_one_rig_cameras_image_ends_the_episode_as_left_image():
    """controller.fov = "fail": the rig's second camera (0.4 m to the side) loses a target
    point on the way in, by its own image size (rig.width, rig.height), while the reference
    camera sees them all; the episode ends as left_image at that step, as for one camera. With
    "ignore", or that camera's image 76 px wider, it converges."""
    def run(fov, width, record="none"):
        return servo(T0, fov=fov, record=record, niter=200, settings={
            "rig.layout": "mounts", "rig.mounts": [[[0, 0, 0, 0, 0, 0], [0.4, 0, 0, 0, 0, 0]]],
            "rig.width": [[1024, width]], "rig.height": [[1024, 1024]]})

    free = run("ignore", 1024, "full")
    r = free.run()
    assert r.summary.status.tolist() == ["converged"]
    p, T, first = free.episodes.law_params, T0, None
    for k, v in enumerate(np.asarray(r.engine.history["vel"])):  # the path, step by step
        P = (free.episodes.P_w[0] - T[:3, 3]) @ T[:3, :3]
        assert np.all(np.abs(cam.project(P, pose=np.eye(4))[0] - 512) < 512)  # the reference
        uv = rig.project(rig.to_camera(P[None], p.mounts[:, 1]), p.fpix[:, 1], p.u0[:, 1],
                         p.v0[:, 1])[0]
        if first is None and not np.all((uv >= 0) & (uv <= [p.width[0, 1], p.height[0, 1]])):
            first = k
        T = T @ se3.exp(v)
    assert first is not None and 0 < first < r.summary.steps.iloc[0]
    failed = run("fail", 1024).run().summary
    assert failed.status.tolist() == ["left_image"] and failed.steps.tolist() == [first]
    assert run("fail", 1100).run().summary.status.tolist() == ["converged"]


HEADER = """name = "bad_rig"
[controller]
law = "rig"
"""


@pytest.mark.parametrize("text,message", [
    ('[rig]\nlayout = "mounts"\nmounts = []\n',
     "rig.mounts: got []; expected one [x, y, z, roll, pitch, yaw] row per camera (a rig has "
     "at least one camera)"),
    ('[rig]\nlayout = "mounts"\n',
     "rig.mounts: a rig without cameras; expected one [x, y, z, roll, pitch, yaw] row per "
     "camera"),
    ('[rig]\nlayout = "mounts"\nmounts = [[0, 0, 0, 0, 3.14159, 0], [0.1, 0, 0, 0, 3.1, 0]]\n',
     "rig.mounts: camera 0 of the rig sees goal point 0 behind it at the desired pose"),
    ('[rig]\nlayout = "mounts"\nmounts = [[0, 0, 0, 0, 0, 0]]\nf = [8e-3, 8e-3]\n',
     "rig.f: 2 values given; the rig has 1 cameras (rig.mounts), expected one each"),
])
def test_each_bad_rig_is_one_message(tmp_path, text, message):
    assert_spec_message(tmp_path, HEADER + text, message)


def test_stereo_depth_needs_two_cameras_and_points(tmp_path):
    one = '[rig]\nlayout = "mounts"\nmounts = [[0, 0, 0, 0, 0, 0]]\n'
    assert_spec_message(tmp_path, HEADER.replace('law = "rig"', 'law = "rig"\ndepth = "stereo"')
                        + one, "controller.depth: 'stereo' triangulates from two cameras or "
                        "more; the rig (rig.mounts) has 1")
    assert_spec_message(tmp_path, HEADER.replace('law = "rig"', 'law = "rig"\ndepth = "stereo"\n'
                                                 'type = "ibvs_lines"'),
                        "'stereo' triangulates the target points: it serves controller.type "
                        "= 'ibvs' or 'ibvs_normalized', not 'ibvs_lines'")
    assert_spec_message(tmp_path, 'name = "x"\n[controller]\ndepth = "stereo"\n',
                        "controller.depth: depth = 'stereo' is triangulated by a rig of cameras: "
                        "it needs controller.law = 'rig'")


def test_rig_settings_are_refused_where_no_episode_reads_them(tmp_path):
    assert_spec_message(tmp_path, 'name = "x"\n[rig]\nbaseline = 0.3\n', "rig.baseline")
    assert_spec_message(tmp_path, HEADER + '[rig]\nlayout = "mounts"\nmounts = [[0,0,0,0,0,0]]\n'
                        'baseline = 0.3\n', "rig.baseline")


def test_the_baseline_and_vergence_sweep(tmp_path):
    from vsexp.config.spec import load_experiment

    path = tmp_path / "exp.toml"
    path.write_text(HEADER + '[sweep.grid]\n"rig.baseline" = [0.1, 0.4]\n'
                    '"rig.vergence" = [0.0, 0.2]\n')
    exp = load_experiment(path)
    assert set(exp.sweep.grid) == {"rig.baseline", "rig.vergence"}


def test_a_swept_vergence_that_turns_a_camera_away_is_blamed_on_the_sweep(tmp_path):
    assert_spec_message(tmp_path, HEADER + '[sweep.grid]\n"rig.vergence" = [0.0, 3.0]\n',
                        "sweep.grid.rig.vergence: camera 0 of the rig sees goal point 0 behind it "
                        "at the desired pose")
