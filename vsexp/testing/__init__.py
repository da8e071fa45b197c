"""The contract of a feature type or a control law, importable: run it on your own module.

As scikit-learn's `check_estimator`, `check_feature(kind)` runs every check that applies to a
feature type (`features.base.FeatureType`, registered or not) and raises an AssertionError
naming the check it fails; `feature_checks(kind)` yields them one by one (`Check`: subject,
name, call) so that a test suite shows one test per check::

    @pytest.mark.parametrize("check", feature_checks(MY_FEATURE), ids=repr)
    def test_my_feature(check):
        check()

Which checks apply is read off the type's capability tags: `axes` (the velocity components it
controls), `target` (the target it needs), `depth_sources`, `fd_tolerance`.
tests/test_contract.py runs the contract over the registries.
"""

from vsexp.testing.checks import Check
from vsexp.testing.features import check_feature, feature_checks
from vsexp.testing.scene import AXES, TARGETS

__all__ = ["AXES", "TARGETS", "Check", "check_feature", "feature_checks"]
