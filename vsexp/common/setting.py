"""`Param`, one row of the parameter table (`vsexp.config.params`): its own module so that a feature
type (`vsexp.features`) can declare the rows it adds without importing the table it joins."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Param:
    """One experiment setting: its kind, default, admissible values and role in batching.

    used_by: the controller types whose episodes read the setting (None: every type, filled in
    by `vsexp.config.params`); used_when: other keys and the values they must take for it to be read
    (None: the key left unset), e.g. controller.depth0 only with controller.depth = 'estimate'.
    """

    key: str
    kind: str
    default: Any
    doc: str
    choices: tuple[str, ...] = ()
    structural: bool = False
    minimum: float | None = None
    exclusive_minimum: bool = False
    length: int | None = None
    extra: dict = field(default_factory=dict)
    used_by: tuple[str, ...] = ()
    used_when: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    maximum: float | None = None
