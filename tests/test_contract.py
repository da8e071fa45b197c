"""The contract every registered feature type and control law keeps, from the registries.

One test per check of `vsexp.testing` for every entry of `vsexp.features.registry.FEATURES`
(`feature_checks`) and of `vsexp.control.registry.LAWS` (`law_checks`: each law with the
feature types and Jacobian policies of its variants), so a feature type or a law gets them by
being registered, with the checks its capability tags call for. Beside them, what holds of the
registry as a whole: every feature class is built by a registered type (none escapes the
contract), and every structural setting, each type's own among them, splits a chunk into
engine batches.
"""

import importlib
import inspect
import pkgutil

import numpy as np
import pytest

import vsexp.features
from vsexp.config.params import defaults
from vsexp.control.registry import LAWS
from vsexp.features import EllipseFeature, LineFeature, PhotometricFeature, PointFeature, Stack
from vsexp.features.registry import FEATURES
from vsexp.geometry import se3, targets
from vsexp.testing import feature_checks, law_checks

FEATURE_CHECKS = [c for kind in FEATURES.values() for c in feature_checks(kind)]


@pytest.mark.parametrize("check", FEATURE_CHECKS,
                         ids=[f"{c.subject}-{c.name}" for c in FEATURE_CHECKS])
def test_feature_type_keeps_the_contract(check):
    check()


LAW_CHECKS = [c for law in LAWS.values() for c in law_checks(law)]


@pytest.mark.parametrize("check", LAW_CHECKS, ids=[f"{c.subject}-{c.name}" for c in LAW_CHECKS])
def test_law_keeps_the_contract(check):
    check()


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
    built = set().union(*(_classes_in(f.build(defaults(), 10)) for f in FEATURES.values()))
    assert feature_classes() >= {EllipseFeature, LineFeature, PhotometricFeature, PointFeature}
    assert feature_classes() <= built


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
