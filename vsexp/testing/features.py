"""The contract of a feature type (`features.base.FeatureType`), check by check.

Every check runs the type's own features in the scene of `vsexp.testing.scene`, on the target
its `target` tag asks for, and can fail: the interaction matrix against central differences of
the type's own measurement (near the goal, and from wider starts when the matrix is analytic),
zero error at itself, a batch measured as its episodes, a constant depth that is the true depth
of a plane facing the camera, the rank of the matrix on the axes it declares, the servo checks
of `vsexp.testing.episodes`, and convergence from near starts, moved along its axes, with every
depth source it declares.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import partial

import numpy as np

from vsexp.features.base import FeatureType
from vsexp.geometry import se3, targets
from vsexp.testing import episodes
from vsexp.testing.checks import Check, run_all
from vsexp.testing.scene import (
    AXES,
    NEAR,
    TARGETS,
    WIDE,
    implied,
    measure,
    servo,
    starts_on,
    target_of,
)

ANALYTIC = 1e-3
"""An fd_tolerance at most this declares an analytic interaction matrix (held to it from wide
starts too); above it the matrix is an estimate, held to its tolerance near the goal."""
RANK_TOL = 1e-6
"""A singular value below this fraction of the largest counts as zero (the rank check)."""


def declaration(kind: FeatureType) -> None:
    """The record is well formed: known axes in twist order, the true depth among its sources,
    a target with its fewest points (planar if it needs a plane), a tolerance in (0, 1)."""
    assert kind.axes and len(set(kind.axes)) == len(kind.axes) and \
        list(kind.axes) == [a for a in AXES if a in kind.axes], \
        f"axes {kind.axes!r}: expected distinct names of {AXES}, in that order"
    assert "true" in kind.depth_sources, f"depth sources {list(kind.depth_sources)} lack 'true'"
    assert (isinstance(kind.target, str) and kind.target in TARGETS) or callable(kind.target), \
        f"target {kind.target!r}: expected a name of {list(TARGETS)} or a function"
    P = target_of(kind)
    assert P.ndim == 2 and P.shape[1] == 3 and len(P) >= kind.min_points[0], \
        f"target of shape {P.shape}; expected (N >= {kind.min_points[0]}, 3)"
    assert not kind.needs_plane or targets.is_planar(P), "it needs a plane; its target is not"
    assert 0 < kind.fd_tolerance < 1, f"fd_tolerance {kind.fd_tolerance}"
    assert kind.default_gain > 0 and kind.default_eterm >= 0, "default gain or threshold"


def _interaction(s_servo, T):
    """The type's features, measurement and interaction matrix at camera poses T."""
    ep, features = s_servo.episodes, s_servo.law.features
    measured, obs = measure(s_servo, T)
    return features, measured, features.interaction(measured, features.depth_true(obs),
                                                    ep.cam_model)


def interaction_matrix(kind: FeatureType, starts: np.ndarray) -> None:
    """L (B, m, 6) is the central difference (h = 1e-6, through the type's own `error`, so
    angles wrap) of its measurement s under a camera twist, within `fd_tolerance` relative, per
    column: of the largest difference of the episode (analytic), or of the column's norm."""
    s_servo = servo(kind, starts)
    features, measured, L = _interaction(s_servo, starts)
    s = measured.s
    B = len(starts)
    assert s.shape == (B, features.size), f"s of shape {s.shape}; expected {(B, features.size)}"
    assert L.shape == (B, features.size, 6), f"L of shape {L.shape}"
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(L)), "s or L not finite"
    h = 1e-6
    fd = np.empty_like(L)
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        plus = measure(s_servo, starts @ se3.exp(d))[0].s
        minus = measure(s_servo, starts @ se3.exp(-d))[0].s
        fd[..., j] = features.error(plus, minus) / (2 * h)
    scale = np.linalg.norm(fd, axis=1) if kind.fd_tolerance > ANALYTIC else \
        np.abs(fd).max(axis=(1, 2))[:, None]
    off = np.linalg.norm(L - fd, axis=1) / np.where(scale > 0, scale, 1)
    worst = np.unravel_index(np.argmax(off), off.shape)
    assert np.all(off <= kind.fd_tolerance), (
        f"L differs from the central differences by {off[worst]:.3g} (allowed "
        f"{kind.fd_tolerance:g}) in column {AXES[worst[1]]} of episode {worst[0]}")


def zero_error_at_itself(kind: FeatureType) -> None:
    """error(s, s) is exactly zero."""
    s = measure(servo(kind, WIDE), WIDE)[0].s
    e = servo(kind, WIDE[:1]).law.features.error(s, s)
    assert np.all(e == 0), f"error(s, s) = {e[e != 0][:4]} ..., not zero"


def batch_measures_as_its_episodes(kind: FeatureType) -> None:
    """s and L of a batch are each episode's alone (to rounding: 1e-12 and 1e-9 relative)."""
    _, measured, L = _interaction(servo(kind, WIDE), WIDE)
    s = measured.s
    for i in range(len(WIDE)):
        _, m1, L1 = _interaction(servo(kind, WIDE[i:i + 1]), WIDE[i:i + 1])
        np.testing.assert_allclose(m1.s, s[i:i + 1], rtol=1e-12, atol=1e-14,
                                   err_msg=f"s of episode {i} alone")
        np.testing.assert_allclose(L1, L[i:i + 1], rtol=1e-9, atol=1e-12,
                                   err_msg=f"L of episode {i} alone")


def constant_depth_of_a_facing_plane(kind: FeatureType) -> None:
    """Seen from 1.2 m straight ahead (and from a camera moved within its own plane), the
    constant depth 1.2 m is the true depth of the planar target, feature by feature."""
    T = np.stack([se3.trans(0, 0, -1.2), se3.trans(0.1, -0.05, -1.2)])
    s_servo = servo(kind, T)
    features = s_servo.law.features
    want = features.depth_true(measure(s_servo, T)[1])
    got = features.depth_constant(np.full(s_servo.episodes.P_w.shape[:2], 1.2))  # (B, N)
    assert len(want) == len(got) == len(features.features), "one depth per stacked feature"
    for w, g in zip(want, got, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-15)


def rank_on_its_axes(kind: FeatureType) -> None:
    """From the near starts, L has the rank of the axes it controls, and its columns of those
    axes are independent: it controls them, and no others. (Not at the goal itself, where a
    feature may be singular: the ellipse of a circle seen head-on fixes four axes there.)"""
    *_, L = _interaction(servo(kind, NEAR), NEAR)
    sv = np.linalg.svd(L, compute_uv=False)
    rank = np.sum(sv > RANK_TOL * sv[:, :1], axis=1)
    assert np.all(rank == len(kind.axes)), \
        f"L has rank {rank.tolist()} at the near starts; its axes {kind.axes} are {len(kind.axes)}"
    own = np.linalg.svd(L[..., np.isin(AXES, kind.axes)], compute_uv=False)
    assert np.all(own[:, -1] > RANK_TOL * own[:, 0]), \
        f"L's columns {kind.axes} are dependent at the near starts"


def converges(kind: FeatureType, depth: str) -> None:
    """From the near starts moved along its axes, with this depth source, every episode
    converges within 400 steps; controlling all six axes, within 1 cm of the goal."""
    r = servo(kind, starts_on(kind.axes), depth=depth, niter=400).run()
    assert list(r.status) == ["converged"] * len(r.status), f"statuses {list(r.status)}"
    if tuple(kind.axes) == AXES:
        err = r.summary.pose_err_t.to_numpy()
        assert np.all(err < 0.01), f"final position errors {err} m; expected < 0.01 m"


def feature_checks(kind: FeatureType) -> Iterator[Check]:
    """Every check of the contract that applies to `kind`, in order (generate_only)."""
    def check(name, fn, *args):
        return Check(kind.name, name, partial(fn, *args))

    yield check("declaration", declaration, kind)
    yield check("interaction_matrix_near", interaction_matrix, kind, NEAR)
    if kind.fd_tolerance <= ANALYTIC:
        yield check("interaction_matrix_wide", interaction_matrix, kind, WIDE)
    yield check("zero_error_at_itself", zero_error_at_itself, kind)
    yield check("batch_measures_as_its_episodes", batch_measures_as_its_episodes, kind)
    try:
        planar = targets.is_planar(target_of(kind))
    except Exception:  # a bad target tag: the declaration check names it, this one fails too
        planar = True
    if planar:
        yield check("constant_depth_of_a_facing_plane", constant_depth_of_a_facing_plane, kind)
    yield check("rank_on_its_axes", rank_on_its_axes, kind)
    make = partial(servo, kind)
    tolerance = (implied(kind, None).compiled_tolerance,)  # of the law it implies
    for name, fn in episodes.CHECKS.items():
        yield check(name, fn, make, NEAR, *(tolerance if name in episodes.COMPARE_STEPS else ()))
    for mode in kind.depth_sources:
        yield check(f"converges_with_depth_{mode}", converges, kind, mode)


def check_feature(kind: FeatureType) -> list[str]:
    """Run every check of `feature_checks(kind)`; raise AssertionError naming the first that
    fails. Returns the names of the checks passed."""
    return run_all(feature_checks(kind))
