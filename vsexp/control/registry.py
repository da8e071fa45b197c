"""The law registry: every control law vsexp can run, one module each.

A law module of this package ends with `LAW = LawType(...)` (`control.law.LawType`), the one
record of everything about its law: the `controller.law` users write, the settings it adds to
the parameter table, its per-episode parameters, the feature types it servoes on, its
defaults, the Jacobian policies it offers, the compiled steps registered for it and how it is
built. The parameter table (`vsexp.config.params`), the validation (`config.laws`) and the
assembly (`run.assembly`) ask this registry and never name a law. Adding a law is adding one
module here (and its tests).
"""

from __future__ import annotations

import importlib
import pkgutil

from vsexp.common.discover import discover
from vsexp.control.law import LawType
from vsexp.features.base import FeatureType
from vsexp.features.registry import feature_type

# modules of this package that hold no law: the engine, the protocol, this registry, the
# compiled code (which the law modules import where they use it, not at their top; the arm
# law's fused steps too) and the
# block diagram (which imports the engine)
_NOT_LAWS = {"engine", "fused", "fused_arm", "law", "registry", "diagram"}


def _discover() -> dict[str, LawType]:
    import vsexp.control as package

    return discover(package, "LAW", LawType,
                    lambda name: name in _NOT_LAWS or name.endswith("_kernels"))


LAWS: dict[str, LawType] = _discover()
"""Every registered law by its `controller.law`, in listing order."""


def law_type(name: str) -> LawType | None:
    """The law type of a `controller.law`, or None."""
    return LAWS.get(name)


AUTO = "auto"
"""`controller.law`'s default: the law `controller.type` implies (see `resolve`)."""


def implied_law(controller_type: str) -> str:
    """The law a `controller.type` implies when `controller.law` is left at "auto": a law that
    takes no features where the type names one ("pbvs", as before there was a
    `controller.law`), else the first law (in listing order) that servoes on features."""
    if (law := LAWS.get(controller_type)) is not None and not law.features:
        return law.name
    return next(law.name for law in LAWS.values() if law.features)


def law_name(law: str | None, controller_type: str) -> str:
    """The `controller.law` an episode runs: `law`, or, left at "auto" (or unset), the law its
    `controller.type` implies (`implied_law`)."""
    return implied_law(controller_type) if law in (None, AUTO) else law


def resolve(law: str | None, controller_type: str) -> tuple[LawType, FeatureType | None]:
    """The law type and feature type of an episode's `controller.law` and `controller.type`:
    the feature type is None for a law that takes no features. Unknown names raise KeyError
    (the spec refuses them first)."""
    kind = LAWS[law_name(law, controller_type)]
    return kind, (feature_type(controller_type) if kind.features else None)


def import_all() -> None:
    """Import every module of the control layer: the compiled code that the law modules import
    only where they use it (`control.fused`, `control.pose_kernels`), so that a worker's fork
    server (`run.preload`) loads their cached kernels before the first chunk."""
    import vsexp.control as package

    for info in pkgutil.iter_modules(package.__path__):
        importlib.import_module(f"{package.__name__}.{info.name}")
