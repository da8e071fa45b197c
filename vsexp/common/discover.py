"""Registries by discovery: the records that the modules of a package declare (the feature
types' `FEATURE`, the laws' `LAW`), found by importing every module of the package."""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from types import ModuleType
from typing import Any


def discover(package: ModuleType, attribute: str, kind: type,
             skip: Callable[[str], bool]) -> dict[str, Any]:
    """Every module of `package` but those `skip(name)` refuses, imported; the records of type
    `kind` they hold under `attribute`, by their `name`, ordered by (`rank`, `name`)."""
    found = []
    for info in pkgutil.iter_modules(package.__path__):
        if skip(info.name):
            continue
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        if isinstance(record := getattr(module, attribute, None), kind):
            found.append(record)
    found.sort(key=lambda r: (r.rank, r.name))
    return {r.name: r for r in found}
