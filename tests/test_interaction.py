"""Every interaction matrix against central differences of its own measurement, and the
generic feature contract: shapes, zero error at the goal, a batch of 7 equals 7 runs of 1.

The cases cover every feature type the package defines (found in `vsexp.features`, so a new
type without a case fails `test_every_feature_type_has_a_case`)."""

import importlib
import inspect
import pkgutil

import numpy as np
import pytest

import vsexp.features
from vsexp.features import (
    EllipseFeature,
    LineFeature,
    Observation,
    PhotometricFeature,
    PointFeature,
    Stack,
)
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera, to_camera

cam = CentralCamera()
rng = np.random.default_rng(7)


def _observe(T_w_c, P_w, plane_w):
    """What a camera at T_w_c (B, 4, 4) sees of the target P_w (N, 3), whose goal frame is the
    world frame (photometric features render its texture through the true camera, `obs.cam`,
batched as the engine batches it; the tests use it as the controller's model too)."""
    P_c = to_camera(T_w_c, np.broadcast_to(P_w, (len(T_w_c), *P_w.shape)))
    uv, _ = cam.project_camera(P_c)
    T_c_w = se3.inv(T_w_c)
    return Observation(uv, P_c, targets.transform_plane(plane_w, T_c_w), T_c_w,
                       cam.batch(len(T_w_c)))


def feature_types() -> set[type]:
    """Every feature class of `vsexp.features`: the classes of its modules that measure and
    have an interaction matrix, except in `base` (the contract and `Stack`, which combines)."""
    found = set()
    for info in pkgutil.iter_modules(vsexp.features.__path__):
        if info.name == "base":
            continue
        module = importlib.import_module(f"vsexp.features.{info.name}")
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == module.__name__ and all(
                    callable(getattr(cls, m, None)) for m in ("measure", "interaction", "error")):
                found.add(cls)
    return found


EXACT = 1e-6
"""Analytic matrices: central differences with h = 1e-6 agree to 1e-6 of the largest entry."""
PHOTOMETRIC_COLUMN = 0.02
"""The photometric matrix uses the image gradient estimated from the samples themselves, so it is
exact only as they are refined: at 192 x 192 samples with plain central differences, each column
is within 2% of the finite differences here (1.4% measured; 4.2% at 96 x 96: test_photometric
shows the error falling with the square of the spacing)."""

CASES = {
    "points": (lambda: PointFeature(4), targets.mkgrid(2, 0.5, se3.trans(0, 0, 3)), EXACT),
    "points_normalized": (lambda: PointFeature(4, normalized=True),
                          targets.mkgrid(2, 0.5, se3.trans(0, 0, 3)), EXACT),
    "lines": (lambda: LineFeature(targets.line_pairs(3)), targets.circle([0, 0, 3], 0.5, 3),
              EXACT),
    "ellipse": (lambda: EllipseFeature(10), targets.circle([0, 0, 3], 0.5, 10), EXACT),
    "ellipse+point": (lambda: Stack([EllipseFeature(10), PointFeature(10, [0], normalized=True)]),
                      targets.circle([0, 0, 3], 0.5, 10), EXACT),
    "photometric": (lambda: PhotometricFeature(192, sigma=0.0),
                    targets.mkgrid(2, 0.5, se3.trans(0, 0, 1.5)), PHOTOMETRIC_COLUMN),
}


def _types_in(feature) -> set[type]:
    if isinstance(feature, Stack):
        return set().union(*(_types_in(f) for f in feature.features))
    return {type(feature)}


def test_every_feature_type_has_a_case():
    made = set().union(*(_types_in(make()) for make, _, _ in CASES.values()))
    assert feature_types() >= {EllipseFeature, LineFeature, PhotometricFeature, PointFeature}
    assert feature_types() <= made


@pytest.mark.parametrize("name", CASES)
def test_interaction_matches_central_differences(name):
    make, P_w, tol = CASES[name]
    f = make()
    plane_w = targets.plane_of(P_w)
    T = se3.exp(rng.normal(scale=[0.3, 0.3, 0.5, 0.2, 0.2, 0.6], size=(6, 6)))
    obs = _observe(T, P_w, plane_w)
    s = f.measure(obs, obs.cam)
    L = f.interaction(s, f.depth_true(obs), obs.cam)
    assert s.shape == (6, f.size) and L.shape == (6, f.size, 6)
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(L))
    h = 1e-6
    fd = np.empty_like(L)
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        plus = f.measure(_observe(T @ se3.exp(d), P_w, plane_w), obs.cam)
        minus = f.measure(_observe(T @ se3.exp(-d), P_w, plane_w), obs.cam)
        fd[..., j] = f.error(plus, minus) / (2 * h)
    if tol == EXACT:
        scale = np.abs(L).max()
        np.testing.assert_allclose(L, fd, atol=EXACT * scale)
    else:  # each column (one velocity component) as a whole, relative to its own size
        column = np.linalg.norm(L - fd, axis=1) / np.linalg.norm(fd, axis=1)
        assert np.all(column < tol), column


@pytest.mark.parametrize("name", CASES)
def test_zero_error_at_goal_and_batch_equals_singles(name):
    make, P_w, _ = CASES[name]
    f = make()
    plane_w = targets.plane_of(P_w)
    T = se3.exp(rng.normal(scale=0.2, size=(7, 6)))
    obs = _observe(T, P_w, plane_w)
    s = f.measure(obs, obs.cam)
    np.testing.assert_array_equal(f.error(s, s), 0)
    L = f.interaction(s, f.depth_true(obs), obs.cam)
    for i in range(7):
        o1 = _observe(T[i : i + 1], P_w, plane_w)
        s1 = f.measure(o1, o1.cam)
        np.testing.assert_allclose(s1, s[i : i + 1], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(f.interaction(s1, f.depth_true(o1), o1.cam), L[i : i + 1],
                                   rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", CASES)
def test_constant_depth_is_the_true_depth_of_a_plane_facing_the_camera(name):
    # every case's target lies in a plane Z = const of the world: seen from the origin (and
    # from a camera moved within that plane), a constant depth Z is the truth
    make, P_w, _ = CASES[name]
    f = make()
    Z = P_w[0, 2]
    assert np.all(P_w[:, 2] == Z)
    T = np.stack([np.eye(4), se3.trans(0.1, -0.05, 0)])
    obs = _observe(T, P_w, targets.plane_of(P_w))
    want, got = f.depth_true(obs), f.depth_constant(np.full((2, 1), Z))
    if not isinstance(want, list):  # a Stack gives one per feature
        want, got = [want], [got]
    for w, g in zip(want, got, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-15)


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
