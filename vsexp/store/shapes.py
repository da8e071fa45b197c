"""Checks of the shape of what is read back (a manifest, a part's metadata, a lock): each
`Shape` raises `ShapeError`, naming the dotted path of what is wrong, when a value is not of the
shape vsexp writes."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any


class ShapeError(Exception):
    """A value read back is not of the shape vsexp writes: where (a dotted path) and what."""

    def __init__(self, where: str, what: str) -> None:
        self.where, self.what = where, what
        super().__init__(f"{where or 'the whole file'}: {what}")


Shape = Callable[[Any, str], None]
"""Checks a value found at a dotted path; raises `ShapeError` if it is not of that shape."""


def got(v: Any) -> str:
    if isinstance(v, dict):
        return "an object"
    if isinstance(v, list):
        return "a list"
    text = repr(v)  # repr escapes control characters
    return text if len(text) <= 40 else text[:37] + "..."


def kind(expected: str, ok: Callable[[Any], bool]) -> Shape:
    def check(v: Any, at: str) -> None:
        if not ok(v):
            raise ShapeError(at, f"expected {expected}, got {got(v)}")
    return check


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


STR = kind("a string", lambda v: isinstance(v, str))
INT = kind("an integer", _is_int)
COUNT = kind("a non-negative integer", lambda v: _is_int(v) and v >= 0)
POSITIVE = kind("a positive integer", lambda v: _is_int(v) and v >= 1)
BOOL = kind("true or false", lambda v: isinstance(v, bool))
NUMBER = kind("a number", lambda v: isinstance(v, int | float) and not isinstance(v, bool))
VERSION = kind("a string or an integer", lambda v: isinstance(v, str) or _is_int(v))
OBJECT = kind("an object", lambda v: isinstance(v, dict))


def optional(shape: Shape) -> Shape:
    def check(v: Any, at: str) -> None:
        if v is not None:
            shape(v, at)
    return check


def list_of(shape: Shape) -> Shape:
    def check(v: Any, at: str) -> None:
        if not isinstance(v, list):
            raise ShapeError(at, f"expected a list, got {got(v)}")
        for i, x in enumerate(v):
            shape(x, f"{at}[{i}]")
    return check


def map_of(shape: Shape, keys: re.Pattern[str] | None = None) -> Shape:
    def check(v: Any, at: str) -> None:
        if not isinstance(v, dict):
            raise ShapeError(at, f"expected an object, got {got(v)}")
        for k, x in v.items():
            if keys is not None and not keys.fullmatch(k):
                raise ShapeError(at, f"unexpected key {k!r}")
            shape(x, f"{at}.{k}" if at else k)
    return check


def record(required: dict[str, Shape], optional: dict[str, Shape] | None = None) -> Shape:
    """An object with these keys (others are allowed: later versions may add some)."""
    def check(v: Any, at: str) -> None:
        if not isinstance(v, dict):
            raise ShapeError(at, f"expected an object, got {got(v)}")
        for k, shape in required.items():
            if k not in v:
                raise ShapeError(at, f"missing key {k!r}")
            shape(v[k], f"{at}.{k}" if at else k)
        for k, shape in (optional or {}).items():
            if k in v:
                shape(v[k], f"{at}.{k}" if at else k)
    return check
