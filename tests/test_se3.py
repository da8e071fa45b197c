"""Batched SE(3): twist order, exp/log, inverse, interpolation, the toolbox's delta."""

import numpy as np

from vsexp.geometry import se3

rng = np.random.default_rng(3)


def test_twist_order_is_v_then_omega():
    T = se3.exp([1.0, 2.0, 3.0, 0, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(se3.exp([0, 0, 0, 0, 0, 0.5]), se3.rz(0.5), atol=1e-15)


def test_exp_log_round_trip_and_inverse():
    tw = rng.normal(size=(50, 6))
    tw[:5, 3:] *= 1e-9  # near-zero rotation
    T = se3.exp(tw)
    np.testing.assert_allclose(se3.log(T), tw, atol=1e-9)
    np.testing.assert_allclose(se3.inv(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)


def test_exp_matches_matrix_exponential():
    from scipy.linalg import expm

    tw = rng.normal(size=6)
    X = np.zeros((4, 4))
    X[:3, :3] = se3.skew(tw[3:])
    X[:3, 3] = tw[:3]
    np.testing.assert_allclose(se3.exp(tw), expm(X), atol=1e-12)


def test_interp_is_fraction_of_motion():
    T = se3.trans(1, -2, 3) @ se3.rpy(0.3, -0.2, 0.9)
    np.testing.assert_allclose(se3.interp(T, 1.0), T, atol=1e-12)
    np.testing.assert_allclose(se3.interp(T, 0.0), np.eye(4), atol=1e-12)
    half = se3.interp(T, 0.5)
    np.testing.assert_allclose(half[:3, :3] @ half[:3, :3], T[:3, :3], atol=1e-12)
    np.testing.assert_allclose(half[:3, 3], [0.5, -1, 1.5])


def test_delta_is_first_order_and_orthonormal():
    v = np.array([1e-3, -2e-3, 5e-4, 1e-3, 2e-3, -1e-3])
    D = se3.delta(v)
    np.testing.assert_allclose(D[:3, :3].T @ D[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(D, se3.exp(v), atol=1e-5)


def test_rpy_and_xyzrpy_round_trip():
    x = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    T = se3.from_xyzrpy(x)
    np.testing.assert_allclose(T[:3, :3], (se3.rz(0.6) @ se3.ry(-0.5) @ se3.rx(0.4))[:3, :3],
                               atol=1e-15)
    np.testing.assert_allclose(se3.to_xyzrpy(T), x, atol=1e-12)
