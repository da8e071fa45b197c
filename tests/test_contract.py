"""The contract every registered feature type and every control law keeps.

Runs over `vsexp.features.registry.FEATURES` (and PBVS), so a feature type gets these tests by
being registered: its interaction matrix against central differences of its own `measure`
(near the goal and from wider starts), zero error at itself, a batch measured as its episodes
one by one, a constant depth that is the true depth of a plane facing the camera, a batch of
episodes against one-by-one runs and bit identity across batch cuts, NaN safety (a NaN episode
ends alone, the others as without it), and every depth source it declares. Every feature class
of `vsexp.features` must be built by a registered type, so none escapes these tests.
"""

import importlib
import inspect
import pkgutil
from types import SimpleNamespace

import numpy as np
import pytest

import vsexp.features
from vsexp.config.params import defaults
from vsexp.control.engine import observe
from vsexp.features import EllipseFeature, LineFeature, PhotometricFeature, PointFeature, Stack
from vsexp.features.registry import FEATURES
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import build

cam = CentralCamera()
# a planar target (the circle of radius 0.3 at Z = 0 of the goal frame, 10 points: enough for
# every type's fewest points) and starts near the desired view, 1 m in front of it
TARGET = targets.circle([0, 0, 0], 0.3, 10)
STARTS = np.stack([se3.trans(0.05, -0.03, -1.2) @ se3.rpy(0.05, -0.04, 0.1),
                   se3.trans(-0.04, 0.02, -1.1) @ se3.rpy(-0.03, 0.02, -0.08),
                   se3.trans(0.02, 0.05, -1.25) @ se3.rpy(0.02, 0.03, 0.05)])
# wider starts for the interaction matrix: up to about 0.3 m off and 1.5 rad about the axis
WIDE = se3.trans(0, 0, -1.2) @ se3.exp(np.random.default_rng(7).normal(
    scale=[0.1, 0.1, 0.2, 0.15, 0.15, 0.6], size=(6, 6)))
LAWS = [*FEATURES, "pbvs"]


def _servo(law: str, starts=STARTS, **options):
    options.setdefault("niter", 60)
    options.setdefault("record", "none")
    return build(law, cam, TARGET, starts, seed=np.arange(len(starts)), **options)


def _same(a, b) -> None:
    """Two engine results, metric by metric and pose by pose, bit for bit (NaN equals NaN)."""
    assert list(a.status) == list(b.status)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
    np.testing.assert_array_equal(a.pose, b.pose)


def _concat(results) -> SimpleNamespace:
    """Engine results one after the other, as one."""
    return SimpleNamespace(
        status=np.concatenate([r.status for r in results]),
        metrics={n: np.concatenate([r.metrics[n] for r in results]) for n in results[0].metrics},
        pose=np.concatenate([r.pose for r in results]))


def _measure(servo, T):
    """What the features of `servo` measure from camera poses T (B, 4, 4) (their
    `Measurement`), and the observation."""
    ep, features = servo.episodes, servo.law.features
    obs = observe(ep, T, 0, False)[0]
    return features.measure(obs, ep.cam_model), obs


def feature_classes() -> set[type]:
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


def _classes_in(feature) -> set[type]:
    if isinstance(feature, Stack):
        return set().union(*(_classes_in(f) for f in feature.features))
    return {type(feature)}


def test_every_feature_class_is_built_by_a_registered_type():
    built = set().union(*(_classes_in(f.build(defaults(), len(TARGET)))
                          for f in FEATURES.values()))
    assert feature_classes() >= {EllipseFeature, LineFeature, PhotometricFeature, PointFeature}
    assert feature_classes() <= built


ANALYTIC = [n for n, f in FEATURES.items() if f.fd_tolerance <= 1e-3]
"""The types whose interaction matrix is exact: checked from the wide starts too (an estimated
one, photometric's, is held to its tolerance near the goal, where it is declared, and
tests/test_photometric.py shows it tending to the differences as the image is sampled finer,
from wide starts too)."""


@pytest.mark.parametrize("name,starts", [*((n, "near") for n in FEATURES),
                                         *((n, "wide") for n in ANALYTIC)])
def test_interaction_matrix_is_the_central_difference_of_its_own_measure(name, starts):
    servo = _servo(name, STARTS if starts == "near" else WIDE)
    ep, features = servo.episodes, servo.law.features
    meas, obs = _measure(servo, ep.T0)
    s = meas.s
    L = features.interaction(meas, features.depth_true(obs), ep.cam_model)
    assert s.shape == (len(ep.T0), features.size) and L.shape == (len(ep.T0), features.size, 6)
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(L))
    h = 1e-6
    fd = np.empty_like(L)
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        plus = _measure(servo, ep.T0 @ se3.exp(d))[0].s
        minus = _measure(servo, ep.T0 @ se3.exp(-d))[0].s
        fd[..., j] = features.error(plus, minus) / (2 * h)  # error: angles wrap
    scale = np.linalg.norm(fd, axis=1) if FEATURES[name].fd_tolerance > 1e-3 else \
        np.abs(fd).max(axis=(1, 2))[:, None]
    assert np.all(np.linalg.norm(L - fd, axis=1) <= FEATURES[name].fd_tolerance * scale)


@pytest.mark.parametrize("name", FEATURES)
def test_zero_error_at_itself_and_a_batch_measures_as_its_episodes(name):
    servo = _servo(name, WIDE)
    features, cam_model = servo.law.features, servo.episodes.cam_model
    meas, obs = _measure(servo, WIDE)
    s = meas.s
    np.testing.assert_array_equal(features.error(s, s), 0)
    L = features.interaction(meas, features.depth_true(obs), cam_model)
    for i in range(len(WIDE)):
        one = _servo(name, WIDE[i:i + 1])
        m1, o1 = _measure(one, WIDE[i:i + 1])
        np.testing.assert_allclose(m1.s, s[i:i + 1], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(
            one.law.features.interaction(m1, one.law.features.depth_true(o1),
                                         one.episodes.cam_model),
            L[i:i + 1], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", FEATURES)
def test_constant_depth_is_the_true_depth_of_a_plane_facing_the_camera(name):
    # the target lies in the plane Z = 0 of the world: seen from 1.2 m straight ahead (and from
    # a camera moved within its own plane), a constant depth of 1.2 m is the truth
    assert np.all(TARGET[:, 2] == 0)
    T = np.stack([se3.trans(0, 0, -1.2), se3.trans(0.1, -0.05, -1.2)])
    servo = _servo(name, T)
    features = servo.law.features
    want = features.depth_true(_measure(servo, T)[1])
    got = features.depth_constant(np.full((2, 1), 1.2))
    assert len(want) == len(got) == len(features.features)  # one per stacked feature
    for w, g in zip(want, got, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("law", LAWS)
def test_a_batch_is_its_episodes_one_by_one_and_any_cut_of_it(law):
    whole = _servo(law).run().engine
    _same(whole, _concat([_servo(law, STARTS[i:i + 1]).run().engine for i in range(3)]))
    _same(whole, _concat([_servo(law, STARTS[:2]).run().engine,
                          _servo(law, STARTS[2:]).run().engine]))


@pytest.mark.parametrize("law", LAWS)
def test_a_nan_episode_ends_alone(law):
    starts = STARTS.copy()
    starts[1, 0, 3] = np.nan
    broken = _servo(law, starts).run().engine
    assert broken.status_names[1] != "converged"
    _same(_concat([_servo(law, STARTS[:1]).run().engine, _servo(law, STARTS[2:]).run().engine]),
          _concat([_servo(law, starts[:1]).run().engine, _servo(law, starts[2:]).run().engine]))
    for name in broken.metrics:  # the NaN episode changes no other episode's numbers
        np.testing.assert_array_equal(broken.metrics[name][[0, 2]],
                                      _servo(law).run().engine.metrics[name][[0, 2]])


DEPTH_VALUES = {"true": "true", "constant": 1.1, "estimate": "estimate"}


@pytest.mark.parametrize("name,mode", [(n, m) for n, f in FEATURES.items()
                                       for m in f.depth_sources])
def test_every_declared_depth_source_servoes_to_the_goal(name, mode):
    r = _servo(name, depth=DEPTH_VALUES[mode], niter=400).run()
    assert list(r.status) == ["converged"] * len(STARTS)
    assert np.all(r.summary.pose_err_t < 0.01)


def test_a_chunk_is_batched_by_every_structural_setting():
    # every structural setting, each feature type's own among them, splits a chunk into engine
    # batches: a new type's structural settings are honoured by being registered
    from vsexp.config.params import STRUCTURAL_KEYS, defaults
    from vsexp.run.batch import _structure, run_chunk

    own = {p.key for f in FEATURES.values() for p in f.settings if p.structural}
    assert own and own <= set(STRUCTURAL_KEYS)
    e = defaults()
    for key in STRUCTURAL_KEYS:
        assert _structure({**e, key: object()}) != _structure(e), key
    # target.points is one of them: two point lists of different lengths in one chunk
    square = targets.mkgrid(2, 0.5).tolist()
    e4 = {**e, "target.type": "points", "target.points": square}
    e5 = {**e4, "target.points": [*square, [0.0, 0.0, 0.0]]}
    runs = run_chunk([e4, e5], [0, 1]).runs
    assert list(runs.status) == ["converged", "converged"]
    assert [len(u) for u in runs.star_u] == [4, 5]
    np.testing.assert_array_equal(runs.final_err_px[1], run_chunk([e5], [1]).runs.final_err_px[0])


def test_line_angle_error_wraps():
    f = LineFeature(targets.line_pairs(3))
    a = np.array([[np.pi - 0.01, 0.2, 0, 0, 0, 0]])
    b = np.array([[-np.pi + 0.01, 0.2, 0, 0, 0, 0]])
    np.testing.assert_allclose(f.error(a, b)[0, 0], -0.02, atol=1e-12)


def test_transform_plane_keeps_its_points_on_it():
    P_b = targets.circle([0.1, -0.2, 3], 0.5, 7)
    T_a_b = se3.exp(np.random.default_rng(7).normal(size=(5, 6)))
    plane_a = targets.transform_plane(targets.plane_of(P_b), T_a_b)
    P_a = P_b @ np.swapaxes(T_a_b[:, :3, :3], -1, -2) + T_a_b[:, None, :3, 3]
    np.testing.assert_allclose(np.einsum("bni,bi->bn", P_a, plane_a[:, :3]) + plane_a[:, 3:],
                               0, atol=1e-12)
