"""The contract of a feature type or a control law, importable: run it on your own module.

As scikit-learn's `check_estimator`, `check_feature(kind)` runs every check that applies to a
feature type (`features.base.FeatureType`, registered or not) and `check_law(law)` every check
of a control law (`control.law.LawType`), raising an AssertionError naming the check that
fails; `feature_checks(kind)` and `law_checks(law)` yield them one by one (`Check`: subject,
name, call) so that a test suite shows one test per check::

    @pytest.mark.parametrize("check", feature_checks(MY_FEATURE), ids=repr)
    def test_my_feature(check):
        check()

Which checks apply is read off the capability tags: a feature type's `axes` (the velocity
components it controls), `target` (the target it needs), `depth_sources` and `fd_tolerance`; a
law's `axes`, `target`, `jacobians`, `compiled` steps and `compiled_tolerance`.
tests/test_contract.py runs the contract over the registries.
"""

from vsexp.testing.checks import Check
from vsexp.testing.features import check_feature, feature_checks
from vsexp.testing.laws import check_law, law_checks
from vsexp.testing.scene import AXES, TARGETS

__all__ = ["AXES", "TARGETS", "Check", "check_feature", "check_law", "feature_checks",
           "law_checks"]
