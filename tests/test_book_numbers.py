"""The chapter's printed numbers (seed/README.md) for the default camera."""

import numpy as np
import pytest
from scipy.linalg import null_space

from vsexp import se3
from vsexp.camera import CentralCamera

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
