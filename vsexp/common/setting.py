"""`Param`, one row of the parameter table (`vsexp.config.params`) or one setting of an analysis
(`vsexp.analysis`): its own module so that a feature type (`vsexp.features`) can declare the
rows it adds without importing the table it joins.

`check_number` is the check of one number against a Param's kind and bounds that the analyses
run on their settings; `spec.check_value` checks an experiment key's numbers the same way (the
same values pass and fail: tests/test_analysis.py pins the two together)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from vsexp.common.errors import Source

INT64 = (-(2**63), 2**63 - 1)
"""The integers a Parquet int64 column holds: an int setting beyond them is refused."""


@dataclass(frozen=True)
class Param:
    """One setting: its kind, default, admissible values and role in batching.

    used_by: the controller types whose episodes read the setting (None: every type, filled in
    by `vsexp.config.params`): the feature types (`controller.type`), and the laws that take
    no features by their own names ("pbvs"); laws: the control laws (`controller.law`) whose
    episodes read it (empty: every law whose controller types read it); used_when: other keys
    and the values they must take for it to be read
    (None: the key left unset), e.g. controller.depth0 only with controller.depth = 'estimate';
    used_when_by: such conditions for one controller type's episodes alone, {type: {key:
    values}} (the image formation's rows: moments_region reads them only with region.source =
    'image', the image feature types always).
    An analysis's settings (kinds "float", "int", "floats", "ints", "vectors") use key, kind,
    default, doc, the bounds (for every number of a list alike), length (of each vector) and
    max_length (the most items of a list).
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
    laws: tuple[str, ...] = ()
    used_when: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    maximum: float | None = None
    max_length: int = 100
    used_when_by: dict[str, dict[str, tuple[Any, ...]]] = field(default_factory=dict)


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def check_number(p: Param, x: Any, key: str, src: Source, shown: Any = None) -> float | int:
    """Number `x` of setting `p` (kind "float" or "int", or one item of a list of them) checked
    as an experiment key's number is checked: an int kind takes integers (2.0 as 2) within
    int64, a float kind finite numbers (+inf where `p.extra["allow_inf"]`), both within the
    bounds. Returns it as int or float; raises SpecError naming `key`, quoting `shown` (the
    value as written, default `x`)."""
    shown = x if shown is None else shown
    if p.kind in ("int", "ints"):
        if isinstance(x, float) and x.is_integer():
            x = int(x)
        if not isinstance(x, int) or isinstance(x, bool):
            raise src.error(key, f"got {shown!r}; expected {_want(p)}")
        if not INT64[0] <= x <= INT64[1]:
            raise src.error(key, f"got {shown!r}; expected an integer <= {INT64[1]} (int64)")
    elif not _is_number(x) or math.isnan(x) or (
            math.isinf(x) and not (x > 0 and p.extra.get("allow_inf"))):
        raise src.error(key, f"got {shown!r}; expected {_want(p)}")
    low = p.minimum is not None and (x <= p.minimum if p.exclusive_minimum else x < p.minimum)
    if low or (p.maximum is not None and x > p.maximum):
        bounds = []
        if p.minimum is not None:
            bounds.append(f"> {p.minimum:g}" if p.exclusive_minimum else f">= {p.minimum:g}")
        if p.maximum is not None:
            bounds.append(f"<= {p.maximum:g}")
        raise src.error(key, f"got {x!r}; expected {' and '.join(bounds)}")
    return x if p.kind in ("int", "ints") else float(x)


def _want(p: Param) -> str:
    return {"float": "a number", "int": "an integer", "floats": "a list of numbers",
            "ints": "a list of integers"}[p.kind]


def check_setting(p: Param, value: Any, key: str, src: Source) -> Any:
    """`value` of analysis setting `p` checked against its kind and bounds: a number
    (`check_number`), a list of 1 to `p.max_length` numbers, or ("vectors") of lists of
    `p.length` numbers. SpecError names `key`."""
    if p.kind == "vectors":
        if not isinstance(value, list) or not value or len(value) > p.max_length:
            raise src.error(key, f"got {value!r}; expected a list of 1 to {p.max_length} "
                            f"lists of {p.length} numbers")
        one = Param(p.key, "floats", None, p.doc, minimum=p.minimum, maximum=p.maximum,
                    exclusive_minimum=p.exclusive_minimum)
        out = []
        for i, x in enumerate(value):
            if not isinstance(x, list) or len(x) != p.length:
                raise src.error(key, f"item {i}: got {x!r}; expected a list of {p.length} "
                                "numbers")
            out.append(check_setting(one, x, key, src))
        return out
    if p.kind in ("float", "int"):
        return check_number(p, value, key, src)
    if not isinstance(value, list) or not value or len(value) > p.max_length:
        raise src.error(key, f"got {value!r}; expected {_want(p)} (1 to {p.max_length} of "
                        "them)")
    return [check_number(p, x, key, src, shown=value) for x in value]
