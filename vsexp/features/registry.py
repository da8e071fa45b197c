"""The feature registry: every image-feature type vsexp can servo on, one module each.

A feature module of this package ends with `FEATURE = FeatureType(...)`, the one record of
everything about its type: the `controller.type` users write, the settings it adds to the
parameter table, the fewest target points it needs, whether it needs a planar target, the
depth sources it supports, its default gain and stop threshold, and how its (stacked) features
are built from resolved settings. The parameter table (`vsexp.config.params`), the validation
(`config.laws`, `config.spec`, `run.servo`) and the assembly (`run.servo`) ask this registry
and never name a type; the contract tests (`tests/test_contract.py`) run over every entry.
Adding a feature type is adding one module here (and its tests).
"""

from __future__ import annotations

from vsexp.common.discover import discover
from vsexp.features.base import FeatureType

# modules of this package that hold no feature type
_NOT_FEATURES = {"base", "depth", "registry"}


def _discover() -> dict[str, FeatureType]:
    import vsexp.features as package

    return discover(package, "FEATURE", FeatureType, lambda name: name in _NOT_FEATURES)


FEATURES: dict[str, FeatureType] = _discover()
"""Every registered feature type by its `controller.type`, in listing order."""


def feature_type(name: str) -> FeatureType | None:
    """The feature type of a `controller.type`, or None (PBVS: no image features)."""
    return FEATURES.get(name)
