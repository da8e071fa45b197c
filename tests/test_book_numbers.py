"""The chapter's printed numbers (Sects. 15.2.1-15.2.2, Eq. 15.6) for the default camera."""

import numpy as np
import pytest
from scipy.linalg import null_space

from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera

cam = CentralCamera()
P = np.array([[1.0, 1.0, 5.0]])


def test_default_camera():
    assert float(cam.fpix) == pytest.approx(800)
    assert (float(cam.u0), float(cam.v0)) == (512, 512)


def test_projection_and_finite_differences():
    p0 = cam.project(P)[0][0]
    np.testing.assert_allclose(p0, [672, 672])
    np.testing.assert_allclose(cam.project(P, pose=se3.trans(0.1, 0, 0))[0][0], [656, 672])
    np.testing.assert_allclose((cam.project(P, pose=se3.trans(0.1, 0, 0))[0][0] - p0) / 0.1,
                               [-160, 0])
    np.testing.assert_allclose((cam.project(P, pose=se3.trans(0, 0, 0.1))[0][0] - p0) / 0.1,
                               [32.6531, 32.6531], atol=1e-4)
    np.testing.assert_allclose((cam.project(P, pose=se3.rx(0.1))[0][0] - p0) / 0.1,
                               [40.9626, 851.8791], atol=1e-4)


def test_visjac_p_printed():
    J = cam.visjac_p([672, 672], 5)
    np.testing.assert_allclose(J, [[-160, 0, 32, 32, -832, 160], [0, -160, 32, 832, -32, -160]])


def test_visjac_p_principal_point_and_null_space():
    J = cam.visjac_p([512, 512], 1)
    np.testing.assert_allclose(J[:, 0], J[:, 4])
    np.testing.assert_allclose(J[:, 0], [-800, 0])
    np.testing.assert_allclose(J[:, 1], [0, -800])
    np.testing.assert_allclose(J[:, 3], [0, 800])
    N = null_space(J)
    assert N.shape == (6, 4)
    # the printed basis spans the same space: z translation, z rotation and the two pairs
    printed = np.array([[0, 0, 1, 0, 0, 0], [0, 1, 0, 1, 0, 0], [-1, 0, 0, 0, 1, 0],
                        [0, 0, 0, 0, 0, 1]], float).T / np.array([1, np.sqrt(2), np.sqrt(2), 1])
    np.testing.assert_allclose(J @ printed, 0, atol=1e-12)
    assert np.linalg.matrix_rank(np.hstack([N, printed]), tol=1e-9) == 4


def test_column_five_tends_to_column_one_as_focal_length_grows():
    uv = [[700.0, 650.0]]
    for f, tol in [(8e-3, 0.2), (80e-3, 0.02), (800e-3, 0.002)]:
        J = CentralCamera(f=f).visjac_p(uv, 1.0)
        fp = f / 10e-6
        np.testing.assert_allclose(J[:, 4] / fp, [-1, 0], atol=tol)


def test_two_points_null_space_has_two_columns():
    J = cam.visjac_p([[600, 500], [400, 560]], [2.0, 3.0])
    assert J.shape == (4, 6)
    assert null_space(J).shape == (6, 2)


def test_flowfield_x_translation_moves_points_left():
    uv, duv = cam.flowfield([1, 0, 0, 0, 0, 0])
    assert uv.shape == duv.shape == (81, 2)
    assert np.all(duv[:, 0] < 0)
    np.testing.assert_allclose(duv[:, 1], 0, atol=1e-12)


def test_top_level_api_and_batched_projection():
    import vsexp
    from vsexp.geometry import targets

    c = vsexp.CentralCamera()
    P = targets.mkgrid(2, 0.5)
    poses = np.stack([se3.trans(0, 0, -3), se3.trans(0.1, 0, -3)])
    uv, vis = c.project(P, pose=poses)
    assert uv.shape == (2, 4, 2) and vis.all()
    np.testing.assert_allclose(uv[1], c.project(P, pose=poses[1])[0])
    uvb, _ = c.project(np.broadcast_to(P, (2, 4, 3)), pose=poses)
    np.testing.assert_array_equal(uv, uvb)
    J = c.visjac_p(uv, np.full((2, 4), 3.0))
    assert J.shape == (2, 8, 6)
    np.testing.assert_allclose(J[0], c.visjac_p(uv[0], 3.0))
    np.testing.assert_allclose(c.normalized(c.project(P, pose=poses[0])[0]),
                               P[:, :2] / 3.0, atol=1e-12)


def test_flowfield_y_rotation_resembles_x_translation_more_at_long_focal_length():
    def mismatch(f):
        c = CentralCamera(f=f)
        _, a = c.flowfield([1, 0, 0, 0, 0, 0], Z=1.0)
        _, b = c.flowfield([0, 0, 0, 0, 1, 0], Z=1.0)
        a = a / np.linalg.norm(a, axis=1, keepdims=True)
        b = b / np.linalg.norm(b, axis=1, keepdims=True)
        return np.max(np.linalg.norm(a - b, axis=1))

    assert mismatch(20e-3) < mismatch(8e-3) < mismatch(4e-3)
