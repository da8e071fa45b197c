"""The law registry (`vsexp.control.registry`) and the contract every registered law keeps.

Built from the registries, not from lists of names: every law (`LAWS`) over every feature type
it accepts runs the same episodes with and without its compiled steps and with and without a
kept history, and must give the same results (bit for bit, or to the `compiled_tolerance` its
`LawType` declares where compiled steps serve it). Compiled steps serve exactly the (law,
feature) pairs registered for them, never a subclass or another feature. The parameter table's
law settings, `controller.jacobian`'s choices and the rules come from the declarations, and
every stored experiment keeps the spec hash it had before `controller.law` existed.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from vsexp.config.params import JACOBIAN_CHOICES, LAW_CHOICES, PARAMS, read_by
from vsexp.config.spec import load_experiment
from vsexp.control.engine import simulate
from vsexp.control.law import LawType, compiled_stepper, singularity
from vsexp.control.registry import AUTO, LAWS, implied_law, resolve
from vsexp.features.registry import FEATURES
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import build

ROOT = Path(__file__).resolve().parents[1]
cam = CentralCamera()
# a planar target with enough points for every feature type (the circle of radius 0.3 at Z = 0,
# 10 points) and starts near the desired view 1 m in front of it, one far enough to run long
TARGET = targets.circle([0, 0, 0], 0.3, 10)
STARTS = np.stack([se3.trans(0.05, -0.03, -1.2) @ se3.rpy(0.05, -0.04, 0.1),
                   se3.trans(-0.04, 0.02, -1.1) @ se3.rpy(-0.03, 0.02, -0.08),
                   se3.trans(0.12, 0.1, -1.4) @ se3.rpy(0.1, 0.05, 0.3)])
PAIRS = [(law, feature) for law, kind in LAWS.items()
         for feature in ([f for f in FEATURES if kind.takes(f)] if kind.features else (law,))]


def _servo(law: str, feature: str, record: str, **options):
    """The pair's episodes from STARTS, with the settings the feature type's contract runs it
    with (a smaller rendered image, say)."""
    options.setdefault("niter", 40)
    extra = FEATURES[feature].contract_settings if feature in FEATURES else {}
    return build(feature, cam, TARGET, STARTS, seed=np.arange(len(STARTS)), record=record,
                 settings={"controller.law": law, **extra}, **options)


def _compare(a, b, tol: float) -> None:
    """Two engine results: statuses and step counts equal; metrics and poses bit for bit when
    tol is 0, else within rtol = atol = tol (NaN equals NaN)."""
    assert list(a.status) == list(b.status)
    np.testing.assert_array_equal(a.steps, b.steps)
    for name in a.metrics:
        if tol == 0:
            np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
        else:
            np.testing.assert_allclose(a.metrics[name], b.metrics[name], rtol=tol, atol=tol,
                                       err_msg=name)
    if tol == 0:
        np.testing.assert_array_equal(a.pose, b.pose)
    else:
        np.testing.assert_allclose(a.pose, b.pose, rtol=0, atol=tol)


@pytest.mark.parametrize("noise", [0.0, 0.4])
@pytest.mark.parametrize("law,feature", PAIRS)
def test_every_law_gives_the_same_episodes_with_and_without_compiled_steps_and_history(
        law, feature, noise):
    kind = LAWS[law]
    summary_only = _servo(law, feature, "none", noise=noise)
    kept = _servo(law, feature, "full", noise=noise)
    registered = kind.compiled_steps(feature) is not None
    # compiled steps are offered exactly where registered for this (law, feature) pair
    stepper = compiled_stepper(summary_only.law, summary_only.episodes, summary_only.options)
    assert (stepper is not None) == registered
    generic = replace(summary_only.options, fused=False)
    fast = simulate(summary_only.law, summary_only.episodes, summary_only.options)
    slow = simulate(summary_only.law, summary_only.episodes, generic)
    with_history = simulate(kept.law, kept.episodes, kept.options)
    with_history_generic = simulate(kept.law, kept.episodes, replace(kept.options, fused=False))
    assert len(with_history.history["step"]) > 0
    # the same bits wherever no compiled steps ran; the law's declared tolerance where they did
    # (the same bits without noise, as the fused steps promise)
    _compare(slow, with_history, 0.0)
    _compare(with_history, with_history_generic, 0.0)
    _compare(fast, slow, kind.compiled_tolerance if registered and noise else 0.0)


def test_compiled_steps_are_registered_for_accepted_features_alone():
    for law in LAWS.values():
        assert isinstance(law, LawType)
        assert set(law.compiled) <= (set(FEATURES) if law.features else set())
        assert 0 <= law.compiled_tolerance < 1e-6


@pytest.mark.parametrize("law", [n for n, k in LAWS.items() if k.features])
def test_a_law_is_served_by_no_compiled_steps_but_its_own(law):
    # the trap of issue 22: a law subclassing IBVSLaw inherited its fused steps and ran IBVS
    # after step 0 without a history; now the assembly binds only the law type's registration
    for feature in (f for f in FEATURES if LAWS[law].takes(f)):
        servo = _servo(law, feature, "none")
        assert (servo.law.compiled is None) == (feature not in LAWS[law].compiled)


def test_controller_law_auto_is_the_law_controller_type_implies():
    assert LAW_CHOICES[0] == AUTO == PARAMS["controller.law"].default
    assert set(LAW_CHOICES[1:]) == set(LAWS)
    for name, kind in LAWS.items():
        if not kind.features:  # "pbvs" names its law, as before controller.law
            assert implied_law(name) == name and resolve(AUTO, name) == (kind, None)
    for feature in FEATURES:
        law, ftype = resolve(AUTO, feature)
        assert law.features and ftype is FEATURES[feature]
        assert law.name == implied_law(feature) == "ibvs"


def test_the_table_takes_the_laws_settings_and_policies_from_their_declarations():
    for name, law in LAWS.items():
        kind = next(f for f in FEATURES if law.takes(f)) if law.features else name
        for p in law.settings:  # the law's alone, unless its row names the laws that share it
            row = PARAMS[p.key]
            assert row.laws == (p.laws or (name,)) and name in row.laws
            assert {other for other in LAWS if read_by(row, kind, other)} == {name} or \
                (p.laws and {o for o in LAWS if any(read_by(row, t, o) for t in row.used_by)}
                 == set(p.laws))
    assert set(JACOBIAN_CHOICES) == {p for law in LAWS.values() for p in law.jacobians}
    assert PARAMS["controller.jacobian"].choices == JACOBIAN_CHOICES
    assert set(PARAMS["controller.jacobian"].laws) == {n for n, k in LAWS.items() if k.jacobians}


def test_a_law_without_features_refuses_a_policy_and_a_law_with_them_needs_a_feature(tmp_path):
    from vsexp.common.errors import SpecError

    featureless = next(n for n, k in LAWS.items() if not k.features)
    featured = next(n for n, k in LAWS.items() if k.features)
    bad = tmp_path / "bad.toml"
    bad.write_text(f'name = "bad"\n[controller]\nlaw = "{featured}"\ntype = "{featureless}"\n')
    with pytest.raises(SpecError, match=r"controller\.law"):
        load_experiment(bad)
    ok = tmp_path / "ok.toml"
    ok.write_text(f'name = "ok"\n[controller]\nlaw = "{featureless}"\n')
    assert load_experiment(ok).base["controller.law"] == featureless
    # chosen by name, it reads no policy and no desired image points, and says so by its name
    for extra, key in [('jacobian = "mean"\n', "controller.jacobian"),
                       ('[desired]\npstar = [[312, 312], [312, 712], [712, 712], [712, 312]]\n',
                        "desired.pstar")]:
        bad.write_text(f'name = "bad"\n[controller]\nlaw = "{featureless}"\n{extra}')
        with pytest.raises(SpecError) as err:
            load_experiment(bad)
        assert err.value.key == key and f"controller.law = '{featureless}'" in err.value.message


def test_every_stored_experiment_keeps_its_spec_hash_and_group_labels():
    # computed with the code before controller.law existed (commit a58e5c2): a new setting whose
    # default keeps every file's meaning leaves the hash alone (`spec.compute_hash`), and a new
    # structural setting at its default stays out of the group labels (`params.labelled`), so
    # the stored results of these files stay theirs, resumable and comparable row for row
    from vsexp.config.sweep import expansion

    before = json.loads((Path(__file__).parent / "experiment_hashes.json").read_text())
    assert len(before) >= 30
    for path, known in before.items():
        exp = load_experiment(ROOT / path)
        assert exp.spec_hash == known["spec_hash"], path
        if "groups" in known:  # an analysis has none
            assert sorted(set(expansion(exp).groups()[0])) == known["groups"], path


def test_the_singularity_rule_every_law_applies_after_its_solve():
    """`law.singularity`: singular where the solve's indicator is not above cond_limit⁻² (NaN
    too); at step 0 (exact) also above cond_limit by the exact condition number, which is
    then jcond, and the matrix (or the function giving it) is read then alone."""
    limit = np.full(4, 1e3)
    ratio = np.array([1e-2, 1e-7, np.nan, 1e-2])
    J = np.stack([np.diag([1.0, 2.0]), np.eye(2), np.eye(2), np.diag([1.0, 1e4])])
    singular, jcond = singularity(ratio, limit, False, lambda: pytest.fail("read"))
    assert singular.tolist() == [False, True, True, False] and np.isnan(jcond).all()
    singular, jcond = singularity(ratio, limit, True, lambda: J)
    assert singular.tolist() == [False, True, True, True]
    np.testing.assert_allclose(jcond, [2.0, 1.0, 1.0, 1e4], rtol=1e-12)
    np.testing.assert_array_equal(singularity(ratio, limit, True, J)[1], jcond)


@pytest.mark.parametrize("noise", [0.0, 0.4])
@pytest.mark.parametrize("arm", ["panda", "puma560"])
def test_an_arm_gives_the_same_episodes_with_and_without_history(arm, noise):
    """`robot.arm` wraps the law (`control.arm_law`): its generic step has the arm's compiled
    step inside, and over point IBVS the arm's fused steps (`control.fused_arm`) are offered
    and agree with it to their tolerance (the same statuses and steps); a batch is the same
    bits with and without a kept history."""
    from vsexp.control.fused_arm import ARM_TOLERANCE

    settings = {"robot.arm": arm}
    summary_only = build("ibvs", cam, TARGET, STARTS, seed=np.arange(len(STARTS)),
                         record="none", niter=40, noise=noise, settings=settings)
    kept = build("ibvs", cam, TARGET, STARTS, seed=np.arange(len(STARTS)), record="full",
                 niter=40, noise=noise, settings=settings)
    assert compiled_stepper(summary_only.law, summary_only.episodes,
                            summary_only.options) is not None
    fast = simulate(summary_only.law, summary_only.episodes, summary_only.options)
    slow = simulate(summary_only.law, summary_only.episodes,
                    replace(summary_only.options, fused=False))
    with_history = simulate(kept.law, kept.episodes, kept.options)
    assert len(with_history.history["step"]) > 0 and np.all(np.isfinite(fast.metrics[
        "joint_path"]))
    _compare(fast, slow, ARM_TOLERANCE if noise else 0.0)
    _compare(slow, with_history, 0.0)
