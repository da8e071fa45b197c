"""Plain values as vsexp writes and compares them: JSON-safe copies, and equality of parameter
values with a tolerance. Depends on numpy alone, so any layer may use it."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

SAME_RTOL = 1e-9
SAME_ATOL = 1e-12
"""Numbers are the same value within SAME_RTOL relative (plus SAME_ATOL absolute): far above
the round-off of a value that went through text, a sweep's arithmetic or a Parquet column, far
below any difference between two settings a user would sweep."""


def unset(value: Any) -> bool:
    """Whether a table cell holds no value: None, or the NaN a float column stores for it."""
    return value is None or (isinstance(value, float) and math.isnan(value))


def plain(v: Any) -> Any:
    """`v` with numpy scalars and arrays turned into Python values, tuples into lists and
    mapping keys into strings."""
    np = sys.modules.get("numpy")  # not imported yet: `v` holds no numpy value (`ls` needs none)
    if np is not None and isinstance(v, np.ndarray):
        return v.tolist()
    if np is not None and isinstance(v, np.generic):
        return v.item()
    if isinstance(v, list | tuple):
        return [plain(x) for x in v]
    if isinstance(v, Mapping):
        return {str(a): plain(b) for a, b in v.items()}
    return v


def jsonable(v: Any) -> Any:
    """`v` made safe for strict JSON: `plain`, and non-finite floats as strings ('inf')."""
    v = plain(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, list):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {a: jsonable(b) for a, b in v.items()}
    return v


NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}
"""How `jsonable` writes the non-finite floats, and the floats they stand for."""


def from_jsonable(v: Any) -> Any:
    """The inverse of `jsonable` for a parameter value: 'inf', '-inf' and 'nan' (in lists too)
    back to floats. No setting takes those texts as a string, so where a value stands for a
    setting, the text is always the float."""
    if isinstance(v, str):
        return NON_FINITE.get(v, v)
    if isinstance(v, list):
        return [from_jsonable(x) for x in v]
    return v


def _numbers(v: Any) -> np.ndarray | None:
    """`v` as a float array if it is a number or a (nested) list of numbers, else None."""
    import numpy as np

    v = plain(v)
    flat = [v]
    while any(isinstance(x, list) for x in flat):
        flat = [y for x in flat for y in (x if isinstance(x, list) else [x])]
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in flat):
        return None
    try:
        return np.asarray(v, dtype=float)
    except ValueError:  # ragged
        return None


def same_value(a: Any, b: Any) -> bool:
    """Whether two parameter values are the same: numerically (`SAME_RTOL`, `SAME_ATOL`) if both
    are numbers or lists of numbers of one shape (1 and 1.0 alike), else as canonical JSON
    (sorted keys), so a value read back from the store equals the value written."""
    import numpy as np

    x, y = _numbers(a), _numbers(b)
    if x is not None and y is not None:
        return x.shape == y.shape and bool(np.allclose(x, y, rtol=SAME_RTOL, atol=SAME_ATOL))
    return canonical_json(a) == canonical_json(b)


def canonical_json(obj: Any) -> str:
    """Deterministic JSON text (sorted keys, no spaces) for hashing."""
    return json.dumps(jsonable(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def counted(n: int, noun: str) -> str:
    """'1 chunk', '6 chunks': a count and its noun, plural but for one."""
    return f"{n} {noun}" + ("" if n == 1 else "s")
