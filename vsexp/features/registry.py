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

import importlib
import pkgutil

from vsexp.features.base import FeatureType

# modules of this package that hold no feature type
_NOT_FEATURES = {"base", "depth", "registry"}


def _discover() -> dict[str, FeatureType]:
    import vsexp.features as package

    found = []
    for info in pkgutil.iter_modules(package.__path__):
        if info.name in _NOT_FEATURES:
            continue
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        if isinstance(getattr(module, "FEATURE", None), FeatureType):
            found.append(module.FEATURE)
    found.sort(key=lambda f: (f.rank, f.name))
    return {f.name: f for f in found}


FEATURES: dict[str, FeatureType] = _discover()
"""Every registered feature type by its `controller.type`, in listing order."""


def feature_type(name: str) -> FeatureType | None:
    """The feature type of a `controller.type`, or None (PBVS: no image features)."""
    return FEATURES.get(name)
