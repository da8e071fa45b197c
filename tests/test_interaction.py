"""Every interaction matrix against central differences of its own measurement, and the
generic feature contract: shapes, zero error at the goal, a batch of 7 equals 7 runs of 1."""

import numpy as np
import pytest

from vsexp import se3, targets
from vsexp.camera import CentralCamera, to_camera
from vsexp.features import EllipseFeature, LineFeature, Observation, PointFeature, Stack

cam = CentralCamera()
rng = np.random.default_rng(7)


def _observe(T_w_c, P_w, plane_w):
    P_c = to_camera(T_w_c, np.broadcast_to(P_w, (len(T_w_c), *P_w.shape)))
    uv, _ = cam.project_camera(P_c)
    return Observation(uv, P_c, targets.transform_plane(plane_w, se3.inv(T_w_c)))


CASES = {
    "points": (lambda: PointFeature(4), targets.mkgrid(2, 0.5, se3.trans(0, 0, 3))),
    "points_normalized": (lambda: PointFeature(4, normalized=True),
                          targets.mkgrid(2, 0.5, se3.trans(0, 0, 3))),
    "lines": (lambda: LineFeature(targets.line_pairs(3)), targets.circle([0, 0, 3], 0.5, 3)),
    "ellipse": (lambda: EllipseFeature(10), targets.circle([0, 0, 3], 0.5, 10)),
    "ellipse+point": (lambda: Stack([EllipseFeature(10), PointFeature(10, [0], normalized=True)]),
                      targets.circle([0, 0, 3], 0.5, 10)),
}


@pytest.mark.parametrize("name", CASES)
def test_interaction_matches_central_differences(name):
    make, P_w = CASES[name]
    f = make()
    plane_w = targets.plane_of(P_w)
    T = se3.exp(rng.normal(scale=[0.3, 0.3, 0.5, 0.2, 0.2, 0.6], size=(6, 6)))
    obs = _observe(T, P_w, plane_w)
    s = f.measure(obs, cam)
    L = f.interaction(s, f.depth_true(obs), cam)
    assert s.shape == (6, f.size) and L.shape == (6, f.size, 6)
    h = 1e-6
    fd = np.empty_like(L)
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        plus = f.measure(_observe(T @ se3.exp(d), P_w, plane_w), cam)
        minus = f.measure(_observe(T @ se3.exp(-d), P_w, plane_w), cam)
        fd[..., j] = f.error(plus, minus) / (2 * h)
    scale = np.abs(L).max()
    np.testing.assert_allclose(L, fd, atol=1e-6 * scale)


@pytest.mark.parametrize("name", CASES)
def test_zero_error_at_goal_and_batch_equals_singles(name):
    make, P_w = CASES[name]
    f = make()
    plane_w = targets.plane_of(P_w)
    T = se3.exp(rng.normal(scale=0.2, size=(7, 6)))
    obs = _observe(T, P_w, plane_w)
    s = f.measure(obs, cam)
    np.testing.assert_array_equal(f.error(s, s), 0)
    L = f.interaction(s, f.depth_true(obs), cam)
    for i in range(7):
        o1 = _observe(T[i : i + 1], P_w, plane_w)
        s1 = f.measure(o1, cam)
        np.testing.assert_allclose(s1, s[i : i + 1], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(f.interaction(s1, f.depth_true(o1), cam), L[i : i + 1],
                                   rtol=1e-9, atol=1e-12)


def test_line_angle_error_wraps():
    f = LineFeature(targets.line_pairs(3))
    a = np.array([[np.pi - 0.01, 0.2, 0, 0, 0, 0]])
    b = np.array([[-np.pi + 0.01, 0.2, 0, 0, 0, 0]])
    np.testing.assert_allclose(f.error(a, b)[0, 0], -0.02, atol=1e-12)


def test_transform_plane_keeps_its_points_on_it():
    P_b = targets.circle([0.1, -0.2, 3], 0.5, 7)
    T_a_b = se3.exp(rng.normal(size=(5, 6)))
    plane_a = targets.transform_plane(targets.plane_of(P_b), T_a_b)
    P_a = P_b @ np.swapaxes(T_a_b[:, :3, :3], -1, -2) + T_a_b[:, None, :3, 3]
    np.testing.assert_allclose(np.einsum("bni,bi->bn", P_a, plane_a[:, :3]) + plane_a[:, 3:],
                               0, atol=1e-12)
