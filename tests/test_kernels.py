"""The compiled kernels against the numpy formulas they fuse, on random batches."""

import numpy as np

from vsexp.control.engine import _view
from vsexp.geometry import kernels, se3
from vsexp.geometry.camera import CentralCamera, to_camera
from vsexp.geometry.linalg import pinv, pinv_apply

rng = np.random.default_rng(3)


def test_view_points_is_the_cameras_projection():
    B, N = 64, 5
    cam = CentralCamera(f=rng.uniform(4e-3, 9e-3, B), pp=(rng.uniform(400, 600, B), 512.0))
    T = se3.trans(0, 0, -2) @ se3.exp(rng.normal(scale=0.3, size=(B, 6)))
    P = rng.normal(scale=0.5, size=(B, N, 3))
    P[:3, 0, 2] = -5.0  # a few points behind the camera
    P_c, view = _view(cam.batch(B), T, P)
    uv, visible = cam.project(P, pose=T)
    np.testing.assert_allclose(P_c, to_camera(T, P), rtol=0, atol=1e-14)
    np.testing.assert_allclose(view.uv, uv, rtol=1e-13)
    np.testing.assert_array_equal(view.all_visible, visible.all(axis=1))
    np.testing.assert_array_equal(view.zmin, P_c[..., 2].min(axis=1))
    assert not view.all_visible[:3].any() and (view.zmin[:3] < 0).all()


def test_compose_exp_is_pose_times_exponential():
    B = 200
    T = se3.exp(rng.normal(size=(B, 6)))
    v = rng.normal(size=(B, 6)) * np.logspace(-8, 0, B)[:, None]  # through the series branch
    out = np.empty_like(T)
    kernels.compose_exp(T, v, out)
    np.testing.assert_allclose(out, T @ se3.exp(v), rtol=0, atol=1e-14)
    assert kernels.SMALL_ANGLE == se3.SMALL_ANGLE  # the two switch to the series at one angle


def test_solves_match_lstsq_and_pinv():
    for m in (8, 12, 4):  # tall, taller, wide (minimum-norm)
        J = rng.normal(size=(50, m, 6))
        e = rng.normal(size=(50, m))
        x, ratio = pinv_apply(J, e)
        ref = np.stack([np.linalg.pinv(j) @ ei for j, ei in zip(J, e, strict=True)])
        np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(pinv(J)[0], np.linalg.pinv(J), rtol=1e-9, atol=1e-12)
        assert (ratio > 0).all()


def test_a_singular_system_gives_nan_and_a_non_positive_ratio_not_an_exception():
    J = rng.normal(size=(3, 8, 6))
    J[1, :, 2] = J[1, :, 0]  # rank 5
    J[2] = np.nan
    x, ratio = pinv_apply(J, rng.normal(size=(3, 8)))
    assert np.isfinite(x[0]).all() and ratio[0] > 0
    assert not ratio[1] > 1e-12 and not ratio[2] > 0
    assert np.isnan(x[2]).all()


def test_solve_of_one_episode_is_bit_identical_inside_any_batch():
    J = rng.normal(size=(300, 8, 6))
    e = rng.normal(size=(300, 8))
    x, _ = pinv_apply(J, e)
    for b in (0, 1, 255, 256, 299):  # across the kernels' tile boundary
        np.testing.assert_array_equal(pinv_apply(J[b:b + 1], e[b:b + 1])[0][0], x[b])


def _square() -> np.ndarray:
    return np.array([[-0.25, -0.25, 0], [-0.25, 0.25, 0], [0.25, 0.25, 0], [0.25, -0.25, 0.0]])


def test_a_nan_anywhere_makes_the_ratio_nan():
    J = rng.normal(size=(4, 8, 6))
    J[1, :, 3] = np.nan  # a whole column
    J[2, 5, 4] = np.nan  # one entry
    J[3, 0, 0] = np.nan  # the first diagonal entry of the Gram matrix
    x, ratio = pinv_apply(J, rng.normal(size=(4, 8)))
    assert ratio[0] > 0 and np.isfinite(x[0]).all()
    assert np.isnan(ratio[1:]).all() and np.isnan(x[1:]).all()


def test_view_points_zmin_is_nan_for_a_nan_point():
    cam = CentralCamera().batch(2)
    P = np.broadcast_to(_square(), (2, 4, 3)).copy()
    P[1, 2, 0] = np.nan
    _, view = _view(cam, np.broadcast_to(se3.trans(0, 0, -2), (2, 4, 4)).copy(), P)
    assert view.zmin[0] == 2.0 and np.isnan(view.zmin[1])
    assert view.all_visible[0] and not view.all_visible[1]


def test_kernels_are_bit_identical_across_their_tile_boundary():
    B = 600  # tiles of 256
    T = se3.trans(0, 0, -2) @ se3.exp(rng.normal(scale=0.2, size=(B, 6)))
    v = rng.normal(scale=0.1, size=(B, 6))
    P = rng.normal(scale=0.3, size=(B, 5, 3))
    cam = CentralCamera().batch(B)
    out = np.empty_like(T)
    kernels.compose_exp(T, v, out)
    P_c, view = _view(cam, T, P)
    J = rng.normal(size=(B, 4, 6))  # wide: the minimum-norm branch
    Jp = pinv(J)[0]
    for b in (0, 255, 256, 511, 512, 599):
        one = np.empty((1, 4, 4))
        kernels.compose_exp(T[b:b + 1], v[b:b + 1], one)
        np.testing.assert_array_equal(one[0], out[b])
        P_c1, view1 = _view(cam.take(np.array([b])), T[b:b + 1], P[b:b + 1])
        np.testing.assert_array_equal(P_c1[0], P_c[b])
        np.testing.assert_array_equal(view1.uv[0], view.uv[b])
        np.testing.assert_array_equal(pinv(J[b:b + 1])[0][0], Jp[b])


def _angles(n: int) -> np.ndarray:
    """(yaw, pitch, roll) rows: uniform over turns, tiny, large, and edge values (signed zeros,
    gimbal lock, a half turn)."""
    rng = np.random.default_rng(5)
    edges = [[0, 0, 0], [-0.0, 0, 0], [0, -0.0, 0], [0, 0, -0.0], [-0.0, -0.0, -0.0],
             [np.pi, 0, 0], [0, np.pi / 2, 0], [0.3, -np.pi / 2, -0.2], [1e-300, 0, -1e-300],
             [0, 0, -0.5], [0, -0.5, 0], [-0.5, 0, 0], [1e6, -1e6, 3e5]]
    return np.concatenate([rng.uniform(-np.pi, np.pi, (n, 3)), rng.normal(scale=1e-4, size=(n, 3)),
                           rng.uniform(-100, 100, (n, 3)), edges])


def test_rpy_matrices_are_scipys_bit_for_bit():
    from scipy.spatial.transform import Rotation

    angles = _angles(100_000)
    out = np.empty((len(angles), 3, 3))
    kernels.rpy_matrices(angles, out)
    expected = Rotation.from_euler("ZYX", angles).as_matrix()
    assert np.array_equal(out.view(np.uint64), expected.view(np.uint64))


def test_rpy_is_the_same_bits_composed_by_scipy_or_by_the_kernel(monkeypatch):
    roll, pitch, yaw = _angles(1000).T[::-1]
    by_scipy = se3.rpy(roll, pitch, yaw)
    monkeypatch.setattr(se3, "COMPILED_RPY_FROM", 1)
    by_kernel = se3.rpy(roll, pitch, yaw)
    assert np.array_equal(by_scipy.view(np.uint64), by_kernel.view(np.uint64))
    assert np.array_equal(se3.rpy(0.1, 0.2, 0.3), se3.rpy([0.1], [0.2], [0.3])[0])
