"""`vsexp.testing`, the importable contract, can fail: a feature type defined here, outside
the registry, with a wrong interaction-matrix column fails the named checks and only those; a
type that controls four axes on an asymmetric target passes every check its tags call for,
and fails the rank check when it claims six; a law with other physics than the compiled steps
registered for it fails the checks that compare them, and passes without them; a feature with
one fault each fails the check for it, and so does a law that runs from the goal or to
another; a new feature type gets every law's checks; an
unregistered copy of a registered type or law is servoed exactly as the assembly servoes it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vsexp.control import fused
from vsexp.control.ibvs import IBVSLaw
from vsexp.control.registry import LAWS
from vsexp.features import PointFeature, Stack
from vsexp.features.base import FeatureType
from vsexp.features.registry import FEATURES
from vsexp.testing import AXES, TARGETS, check_feature, feature_checks, law_checks
from vsexp.testing.episodes import COMPARE_STEPS
from vsexp.testing.scene import NEAR, same, servo, target_of


class WrongVz(PointFeature):
    """Point features whose interaction matrix has its vz column 5 % too large."""

    def interaction(self, meas, depth, cam):
        L = np.array(super().interaction(meas, depth, cam))
        L[..., 2] *= 1.05
        return L


BROKEN = FeatureType(name="wrong_vz", build=lambda settings, n: Stack([WrongVz(n)]),
                     min_points=(3, "three points"), default_gain=0.08, default_eterm=0.5)
# two of the target's points: they fix the translation and the turn about the optical axis
TWO_POINTS = FeatureType(name="two_points",
                         build=lambda settings, n: Stack([PointFeature(n, index=[0, 4])]),
                         min_points=(5, "points 0 and 4"), default_gain=0.08, default_eterm=0.5,
                         axes=("vx", "vy", "vz", "wz"), target="asymmetric")


def _failures(checks) -> dict[str, str]:
    failed = {}
    for check in checks:
        try:
            check()
        except AssertionError as e:
            failed[check.name] = str(e)
    return failed


def test_a_wrong_interaction_column_fails_the_matrix_checks_and_only_them():
    failed = _failures(feature_checks(BROKEN))
    assert set(failed) == {"interaction_matrix_near", "interaction_matrix_wide"}
    for name, message in failed.items():
        assert message.startswith(f"wrong_vz: check {name} failed: L differs from the central "
                                  "differences by "), message
        assert "in column vz" in message, message
    with pytest.raises(AssertionError, match="wrong_vz: check interaction_matrix_near failed"):
        check_feature(BROKEN)


class BatchBound(PointFeature):
    """Pixels shifted by a millionth of a pixel per episode in the batch: not its own."""

    def measure(self, obs, cam):
        meas = super().measure(obs, cam)
        meas.s = meas.s + 1e-6 * len(meas.s)
        return meas


class Offset(PointFeature):
    """An error that is not zero at the goal (a rounding-sized offset)."""

    def error(self, s_star, s):
        return s_star - s + 1e-12


class FarPlane(PointFeature):
    """A constant depth 1 % farther than asked."""

    def depth_constant(self, Z):
        return super().depth_constant(1.01 * np.asarray(Z, dtype=float))


class Backwards(PointFeature):
    """The pixels' error the wrong way round: the law drives away from the goal."""

    def error(self, s_star, s):
        return s - s_star


class NanLeak(PointFeature):
    """Pixels plus nothing times the batch's sum: one NaN episode poisons the others."""

    def measure(self, obs, cam):
        meas = super().measure(obs, cam)
        meas.s = meas.s + 0.0 * np.sum(meas.s)
        return meas


@pytest.mark.parametrize("cls, check", [
    (BatchBound, "batch_measures_as_its_episodes"),
    (BatchBound, "batch_is_its_episodes_and_any_cut"), (Offset, "zero_error_at_itself"),
    (FarPlane, "constant_depth_of_a_facing_plane"), (NanLeak, "nan_episode_ends_alone"),
    (Backwards, "converges_with_depth_true")])
def test_each_check_fails_for_the_fault_it_is_for(cls, check):
    kind = replace(BROKEN, name=cls.__name__.lower(),
                   build=lambda settings, n: Stack([cls(n)]))
    [found] = [c for c in feature_checks(kind) if c.name == check]
    with pytest.raises(AssertionError, match=f"{kind.name}: check {check} failed"):
        found()


def test_the_same_feature_with_its_own_matrix_passes():
    right = replace(BROKEN, name="right_vz",
                    build=lambda settings, n: Stack([PointFeature(n, normalized=False)]))
    assert "interaction_matrix_wide" in check_feature(right)


def test_a_feature_of_four_axes_on_an_asymmetric_target_passes_its_checks():
    names = check_feature(TWO_POINTS)
    assert {"rank_on_its_axes", "converges_with_depth_true",
            "converges_with_depth_constant", "interaction_matrix_wide"} <= set(names)
    # its starts moved along its four axes only, and it ends at the goal on those
    r = servo(TWO_POINTS, NEAR, niter=400).run()
    assert list(r.status) == ["converged"] * 3


def test_claiming_axes_it_does_not_control_fails_the_rank_check():
    for axes in (AXES, ("vx", "vy", "vz"), ("vx", "vy", "vz", "wx", "wz")):
        failed = _failures(feature_checks(replace(TWO_POINTS, axes=axes)))
        assert "rank_on_its_axes" in failed, axes
        assert failed["rank_on_its_axes"].startswith("two_points: check rank_on_its_axes "
                                                     "failed: L")


def test_a_bad_declaration_fails_the_declaration_check():
    for bad in (replace(TWO_POINTS, axes=("vz", "vx")), replace(TWO_POINTS, target="ring"),
                replace(TWO_POINTS, min_points=(12, "more than the target has"),
                        target=lambda n: TARGETS["asymmetric"](7)[:7]),
                replace(TWO_POINTS, needs_plane=True,
                        target=lambda n: TARGETS["asymmetric"](n) + [0, 0, 0.01] * np.arange(
                            max(n, 7))[:, None] ** 2)):
        with pytest.raises(AssertionError, match="two_points: check declaration failed"):
            next(iter(feature_checks(bad)))()


def test_the_asymmetric_target_has_no_symmetry():
    P = target_of(TWO_POINTS)[:, :2]
    assert len(P) >= 7 and np.all(TARGETS["asymmetric"](9)[:, 2] == 0)
    d = P - P.mean(axis=0)
    mu20, mu02, mu11 = (d[:, 0] ** 2).mean(), (d[:, 1] ** 2).mean(), (d[:, 0] * d[:, 1]).mean()
    mu30, mu03 = (d[:, 0] ** 3).mean(), (d[:, 1] ** 3).mean()
    # an orientation is defined (unequal principal moments) and no half-turn maps it onto itself
    assert np.hypot(mu20 - mu02, 2 * mu11) > 0.05 * (mu20 + mu02)
    assert np.hypot(mu30, mu03) > 1e-4


@pytest.mark.parametrize("name", FEATURES)
def test_an_unregistered_copy_is_servoed_as_the_registered_type(name):
    kind = FEATURES[name]
    copy = replace(kind)
    assert FEATURES.get(copy.name) is not copy  # so the copy takes the unregistered path
    for depth in kind.depth_sources:
        same(servo(copy, NEAR, depth=depth).run().engine,
             servo(kind, NEAR, depth=depth).run().engine, f"depth {depth}: ")


class HalfSpeed(IBVSLaw):
    """IBVS at half the commanded speed: other physics than point IBVS's compiled steps."""

    def command(self, state, ep, obs, exact):
        v, singular, jcond = super().command(state, ep, obs, exact)
        return 0.5 * v, singular, jcond


def _half_speed(setup):
    return HalfSpeed(setup.features, setup.settings["controller.jacobian"],
                     setup.feature.depth_source(setup.depth_mode))


def test_a_law_registered_with_compiled_steps_of_other_physics_fails_their_checks():
    # the trap of a law that took its parent's compiled steps: without a history every step
    # after step 0 runs the parent's physics; the contract compares the two and names it
    trap = replace(LAWS["ibvs"], name="half_speed", build=_half_speed)
    assert trap.compiled  # point IBVS's compiled steps, registered for the point features
    # the checks on the features those steps serve (on any other the trap is a law of its own
    # without compiled steps, whose checks it keeps: test_contract runs those for every law)
    served = [c for c in law_checks(trap)
              if c.name.partition("[")[2].split("-")[0] in {"", *trap.compiled}]
    failed = _failures(served)
    # every variant on the point features, each policy and depth source: both comparing checks
    def compares_on_points(name: str) -> bool:
        check, _, variant = name.partition("[")
        return check in COMPARE_STEPS and variant.startswith("ibvs-")

    comparing = {c.name for c in law_checks(trap) if compares_on_points(c.name)}
    assert len(comparing) == 2 * len(trap.jacobians) * len(FEATURES["ibvs"].depth_sources)
    # the compiled steps run only with the depth sources they have code for (the inverse-depth
    # filter has none: the generic step runs it, so the trap's physics is never replaced there)
    compiled_modes = {mode for mode, cls in FEATURES["ibvs"].depth_sources.items()
                      if cls in fused.DEPTHS}
    assert "filtered" in FEATURES["ibvs"].depth_sources and "filtered" not in compiled_modes

    def compiled_runs(name: str) -> bool:
        mode = name.partition("depth_")[2].rstrip("]") or "true"
        return mode in compiled_modes

    assert set(failed) == {name for name in comparing if compiled_runs(name)}
    assert failed and all(compiled_runs(name) for name in failed)
    assert all(m.startswith("half_speed: check ") for m in failed.values())
    assert "compiled against generic step, noise 0.0: " in \
        failed["compiled_steps_change_nothing[ibvs-current]"]
    # without them it keeps those checks (and the rest of the contract, which it kept before)
    for check in law_checks(replace(trap, compiled={})):
        if compares_on_points(check.name):
            check()


class Reverse(IBVSLaw):
    """IBVS commanding the opposite velocity: it runs from the goal."""

    def command(self, state, ep, obs, exact):
        v, singular, jcond = super().command(state, ep, obs, exact)
        return -v, singular, jcond


class ElsewhereGoal(IBVSLaw):
    """IBVS towards the desired pixels moved 200 px along u: it converges, somewhere else."""

    def error(self, state, ep, obs, k):
        from vsexp.geometry.linalg import norm

        state.meas = self.features.measure(obs, ep.cam_model)
        goal = ep.feature_params.s_star.s.copy()
        goal[:, 0::2] += 200.0
        state.e = self.features.error(goal, state.meas.s)
        return norm(state.e)


@pytest.mark.parametrize("cls", [Reverse, ElsewhereGoal])
def test_a_law_that_does_not_reach_the_goal_fails_its_convergence_check(cls):
    def build(setup):
        return cls(setup.features, setup.settings["controller.jacobian"],
                   setup.feature.depth_source(setup.depth_mode))

    law = replace(LAWS["ibvs"], name=cls.__name__.lower(), build=build, compiled={})
    [check] = [c for c in law_checks(law) if c.name == "converges[ibvs-current]"]
    with pytest.raises(AssertionError, match=f"{law.name}: check converges.ibvs-current. failed"):
        check()


def test_a_law_declaring_what_does_not_exist_fails_its_declaration():
    ibvs = LAWS["ibvs"]
    for bad in (replace(ibvs, compiled={"no_such_type": ibvs.compiled["ibvs"]}),
                replace(ibvs, jacobians={}), replace(ibvs, compiled_tolerance=-1.0),
                replace(ibvs, depth_modes=("sonar",)), replace(ibvs, axes=("wz", "vz")),
                replace(ibvs, feature_types=("no_such_type",)), replace(ibvs, feature_types=())):
        with pytest.raises(AssertionError, match="ibvs: check declaration failed"):
            next(iter(law_checks(bad)))()


@pytest.mark.parametrize("name", LAWS)
def test_an_unregistered_copy_of_a_law_is_servoed_as_the_registered_law(name):
    law = LAWS[name]
    kind = FEATURES["ibvs"] if law.features else None
    for jacobian in list(law.jacobians) or ["current"]:
        same(servo(kind, NEAR, law=replace(law), jacobian=jacobian).run().engine,
             servo(kind, NEAR, law=law, jacobian=jacobian).run().engine, f"{jacobian}: ")


def test_a_new_feature_type_gets_the_law_checks_of_every_law_on_features():
    # the law contract takes its feature types from the registry: one more (here passed in, as
    # registering it would) is checked under every law that servoes on any feature type, and
    # not under a law that names the types it takes (`LawType.feature_types`)
    registry = {**FEATURES, "two_points": TWO_POINTS}
    for law in LAWS.values():
        mine = [c for c in law_checks(law, registry) if "[two_points-" in c.name]
        assert len(mine) == (5 if law.features and law.feature_types is None else 0), law.name
        for check in mine:
            check()
    points_only = replace(LAWS["ibvs"], name="points_only", feature_types=("ibvs",),
                          compiled={})
    tags = {c.name.partition("[")[2].partition("-")[0] for c in law_checks(points_only)}
    assert tags == {"", "ibvs"}  # the declaration, and the point features alone
