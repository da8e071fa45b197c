"""Expectations: what an experiment's results must show, checked against its runs table.

Syntax (the `[expect]` table; a metric name may be quoted or written as nested tables)::

    [expect]
    converged_fraction = { min = 0.99 }             # shortcut for fraction_status.converged
    median_steps = { max = 100 }                    # shortcut for median.steps
    "fraction_status.left_image" = { min = 1 }      # fraction of episodes with that status
    "max.retreat" = { min = 0.1 }                   # <aggregate>.<metric column>
    "median.final_enorm" = { max = 1, by = "controller.depth" }   # must hold in every group
    "p90.steps" = { max = 150, status = "converged" }             # only converged episodes
    count = { min = 10 }                            # number of episodes

    [[expect.compare]]               # the metric along a swept key's values, in a given order
    by = "controller.depth"
    metric = "median_steps"
    increasing = ["true", 1.0]       # strictly: median_steps(depth true) < median_steps(depth 1)
    # decreasing = [...] for the reverse; `order` is accepted as a synonym of `increasing`

Aggregates: mean, median, min, max, std and pNN (a percentile, p90 = the 90th). Metric columns:
`METRIC_COLUMNS`; statuses: `STATUSES`. Bounds are inclusive (`min <= value <= max`). A metric
over no episodes is NaN and fails. `by` (a key or a list of keys) must name keys swept over a finite
set of values (grid, zip or a random `choice`); `check` evaluates the metric in each group.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from vsexp.errors import Source, SpecError, VsexpError
from vsexp.spec import canonical, canonical_json, check_value, decode_cell, suggest
from vsexp.sweep import Sweep, id_text

STATUSES = ("converged", "max_iter", "diverged", "behind_camera", "left_image", "singular",
            "error")
METRIC_COLUMNS = ("steps", "final_enorm", "final_err_px", "pose_err_t", "pose_err_r",
                  "path_length", "retreat", "min_depth", "max_jcond", "first_left_image")
AGGREGATES = ("mean", "median", "min", "max", "std")
SHORTCUTS = {"converged_fraction": "fraction_status.converged", "median_steps": "median.steps"}
BOUND_FIELDS = ("min", "max", "by", "status")
COMPARE_FIELDS = ("by", "metric", "increasing", "decreasing", "order", "status")
_PERCENTILE = re.compile(r"^p(100|[1-9]?[0-9])$")


def metric_problem(name: str) -> str | None:
    """Why `name` is not a metric, or None if it is one."""
    name = SHORTCUTS.get(name, name)
    if name == "count":
        return None
    head, dot, tail = name.partition(".")
    if not dot:
        return "unknown metric" + suggest(name, (*SHORTCUTS, "count", *AGGREGATES,
                                                 "fraction_status"))
    if head == "fraction_status":
        if tail in STATUSES:
            return None
        return f"unknown status '{tail}'" + suggest(tail, STATUSES) + "; statuses: " + \
            ", ".join(STATUSES)
    if head not in AGGREGATES and not _PERCENTILE.match(head):
        return f"unknown aggregate '{head}'" + suggest(head, AGGREGATES) + \
            "; expected mean, median, min, max, std or pNN"
    if tail not in METRIC_COLUMNS:
        return f"unknown metric column '{tail}'" + suggest(tail, METRIC_COLUMNS) + \
            "; columns: " + ", ".join(METRIC_COLUMNS)
    return None


def is_metric(name: str) -> bool:
    """Whether `name` is a metric name (shortcut, count, fraction_status.S or agg.column)."""
    return metric_problem(name) is None


# --------------------------------------------------------------------------- parsing


def flatten_expect(raw: Mapping[str, Any], src: Source) -> dict[str, Any]:
    """Normalise [expect] into {"metrics": {name: table}, "compare": [tables]}."""
    out: dict[str, Any] = {"metrics": {}, "compare": []}

    def walk(table: Mapping[str, Any], prefix: str) -> None:
        for k, v in table.items():
            path = f"{prefix}.{k}" if prefix else str(k)
            if not prefix and k == "compare":
                out["compare"] = v
            elif is_metric(path):
                out["metrics"][path] = v
            elif isinstance(v, Mapping) and not set(v) <= set(BOUND_FIELDS):
                walk(v, path)
            else:
                raise src.error(f"expect.{path}", f"{metric_problem(path)}; expected a metric "
                                "such as converged_fraction, median_steps, "
                                "fraction_status.<status> or <aggregate>.<column>")

    walk(raw, "")
    return out


def apply_override(flat: dict[str, Any], key: str, value: Any, src: Source) -> None:
    """Apply one `--set expect...=value`: a whole metric table, one bound, or the compare list."""
    rest = key.removeprefix("expect.")
    head, _, last = rest.rpartition(".")
    if rest == "compare":
        flat["compare"] = value
    elif is_metric(rest):
        flat["metrics"][rest] = value
    elif last in BOUND_FIELDS and is_metric(head):
        table = flat["metrics"].setdefault(head, {})
        if not isinstance(table, dict):
            raise SpecError("--set", key, f"expect.{head} is not a table")
        table[last] = value
    else:
        problem = metric_problem(head) if last in BOUND_FIELDS and head else metric_problem(rest)
        raise SpecError("--set", key, f"{problem}; expected expect.<metric>, "
                        "expect.<metric>.<min|max|by|status> or expect.compare")


def _number(v: Any, where: str, src: Source, field: str) -> float:
    if not isinstance(v, int | float) or isinstance(v, bool) or math.isnan(v):
        raise src.error(f"{where}.{field}", f"got {v!r}; expected a number")
    return float(v)


def _status(v: Any, where: str, src: Source) -> str | None:
    if v is None or v in STATUSES:
        return v
    hint = suggest(v, STATUSES) if isinstance(v, str) else ""
    raise src.error(where, f"status = {v!r}{hint}; expected one of " + ", ".join(STATUSES))


def _group_key(v: Any, where: str, src: Source, sweep: Sweep) -> str:
    if not isinstance(v, str):
        raise src.error(where, f"by = {v!r}; expected a swept key (a string)")
    if v not in sweep.swept_keys():
        swept = ", ".join(sweep.swept_keys()) or "none"
        raise src.error(where, f"by = '{v}' is not a swept key" + suggest(v, sweep.swept_keys())
                        + f"; swept keys: {swept}")
    if sweep.values_of(v) is None:
        raise src.error(where, f"by = '{v}' is sampled from a continuous distribution; expected "
                        "a key swept over a grid, a zip or a random choice")
    return v


@dataclass(frozen=True)
class Check:
    """One bounded metric, over all episodes or in every group of `by`."""

    name: str
    min: float | None = None
    max: float | None = None
    by: tuple[str, ...] = ()
    status: str | None = None

    def bound(self) -> str:
        """The bound as text: '>= 0.99', '<= 100' or 'in [a, b]'."""
        if self.min is not None and self.max is not None:
            return f"in [{self.min:g}, {self.max:g}]"
        return f">= {self.min:g}" if self.min is not None else f"<= {self.max:g}"


@dataclass(frozen=True)
class Compare:
    """A metric that must rise (or fall) strictly along listed values of a swept key."""

    metric: str
    by: str
    values: tuple[Any, ...]
    increasing: bool = True
    status: str | None = None


@dataclass(frozen=True)
class Expect:
    """Parsed [expect]: bounded checks and comparisons. Empty when the file has none."""

    checks: tuple[Check, ...] = ()
    compares: tuple[Compare, ...] = ()

    def __len__(self) -> int:
        return len(self.checks) + len(self.compares)

    def resolved(self) -> dict[str, Any]:
        """JSON-able form."""
        return {
            "checks": [{"name": c.name, "min": c.min, "max": c.max, "by": list(c.by),
                        "status": c.status} for c in self.checks],
            "compare": [{"metric": c.metric, "by": c.by, "values": list(c.values),
                         "increasing": c.increasing, "status": c.status} for c in self.compares],
        }


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return canonical_json(a) == canonical_json(b)


def _parse_check(name: str, table: Any, src: Source, sweep: Sweep) -> Check:
    where = f"expect.{name}"
    if not isinstance(table, Mapping):
        raise src.error(where, f"got {table!r}; expected a table such as {{min = 0.9}} or "
                        "{max = 100}")
    for k in table:
        if k not in BOUND_FIELDS:
            raise src.error(f"{where}.{k}", "unknown field" + suggest(k, BOUND_FIELDS)
                            + "; expected min, max, by or status")
    lo = _number(table["min"], where, src, "min") if "min" in table else None
    hi = _number(table["max"], where, src, "max") if "max" in table else None
    if lo is None and hi is None:
        raise src.error(where, "no bound; expected min and/or max")
    if lo is not None and hi is not None and lo > hi:
        raise src.error(where, f"min {lo:g} > max {hi:g}; expected min <= max")
    by = table.get("by", ())
    by = (by,) if isinstance(by, str) else by
    if not isinstance(by, list | tuple):
        raise src.error(f"{where}.by", f"got {by!r}; expected a swept key or a list of them")
    by = tuple(_group_key(b, f"{where}.by", src, sweep) for b in by)
    return Check(name, lo, hi, by, _status(table.get("status"), f"{where}.status", src))


def _parse_compare(i: int, table: Any, src: Source, sweep: Sweep) -> Compare:
    where = f"expect.compare[{i}]"
    if not isinstance(table, Mapping):
        raise src.error(where, "expected a table [[expect.compare]] with by, metric and "
                        "increasing (or decreasing)")
    for k in table:
        if k not in COMPARE_FIELDS:
            raise src.error(f"{where}.{k}", "unknown field" + suggest(k, COMPARE_FIELDS)
                            + "; expected by, metric, increasing or decreasing, status")
    if "by" not in table or "metric" not in table:
        missing = "by" if "by" not in table else "metric"
        raise src.error(f"{where}.{missing}", "missing; a comparison needs by, metric and "
                        "increasing (or decreasing)")
    by = _group_key(table["by"], f"{where}.by", src, sweep)
    metric = table["metric"]
    if not isinstance(metric, str) or not is_metric(metric):
        problem = metric_problem(metric) if isinstance(metric, str) else f"got {metric!r}"
        raise src.error(f"{where}.metric", f"{problem}; expected a metric name")
    directions = [d for d in ("increasing", "decreasing", "order") if d in table]
    if len(directions) != 1:
        raise src.error(where, "expected exactly one of increasing = [...] or decreasing = [...]")
    d = directions[0]
    values = table[d]
    if not isinstance(values, list) or len(values) < 2:
        raise src.error(f"{where}.{d}", f"got {values!r}; expected a list of at least two values "
                        f"of {by}")
    swept = sweep.values_of(by) or []
    matched = []
    for j, v in enumerate(values):
        try:
            cv = canonical(by, check_value(by, v, src))
        except SpecError as e:
            raise src.error(f"{where}.{d}", f"value {j}: {e.message}") from None
        hit = next((s for s in swept if _same(s, cv)), None)
        if hit is None:
            raise src.error(f"{where}.{d}", f"value {v!r} is not among the swept values of {by}: "
                            + ", ".join(id_text(s) for s in swept))
        matched.append(hit)
    return Compare(metric, by, tuple(matched), d != "decreasing",
                   _status(table.get("status"), f"{where}.status", src))


def parse_expect(flat: Mapping[str, Any], src: Source, sweep: Sweep) -> Expect:
    """Validate a flattened [expect] (`flatten_expect`) against the experiment's sweep."""
    checks = tuple(_parse_check(n, t, src, sweep) for n, t in flat["metrics"].items())
    compare = flat["compare"]
    if isinstance(compare, Mapping):
        compare = [compare]
    if not isinstance(compare, list):
        raise src.error("expect.compare", "expected [[expect.compare]] tables")
    compares = tuple(_parse_compare(i, t, src, sweep) for i, t in enumerate(compare))
    return Expect(checks, compares)


# --------------------------------------------------------------------------- checking


@dataclass(frozen=True)
class Outcome:
    """The result of one expectation in one group: the measured value against its bound."""

    name: str
    group: str
    value: float | tuple[float, ...]
    bound: str
    ok: bool


def metric_value(name: str, runs: pd.DataFrame) -> float:
    """A metric (module docstring) over the rows of a runs table; NaN over no rows."""
    name = SHORTCUTS.get(name, name)
    if name == "count":
        return float(len(runs))
    if len(runs) == 0:
        return math.nan
    head, _, tail = name.partition(".")
    if head == "fraction_status":
        return float((runs["status"] == tail).mean())
    x = pd.to_numeric(runs[tail], errors="coerce").astype(float)
    if _PERCENTILE.match(head):
        return float(x.quantile(int(head[1:]) / 100))
    return float(getattr(x, head)())


def _need(runs: pd.DataFrame, columns: Sequence[str]) -> None:
    missing = [c for c in columns if c not in runs.columns]
    if missing:
        raise VsexpError(f"expectations need column(s) {', '.join(missing)}, absent from the "
                         "runs table")


def _columns_of(name: str) -> list[str]:
    name = SHORTCUTS.get(name, name)
    head, _, tail = name.partition(".")
    return [] if name == "count" else ["status"] if head == "fraction_status" else [tail]


def _matches(key: str, cells: pd.Series, value: Any) -> np.ndarray:
    """Rows whose stored cell for `key` decodes to `value`."""
    if pd.api.types.is_numeric_dtype(cells):
        if not isinstance(value, int | float):
            return np.zeros(len(cells), dtype=bool)
        return np.isclose(cells.to_numpy(dtype=float), float(value), rtol=1e-9, atol=1e-12)
    decoded = {c: _same(decode_cell(key, c), value) for c in cells.unique()}
    return cells.map(decoded).to_numpy(dtype=bool)


def _within(c: Check, v: float) -> bool:
    return (not math.isnan(v) and (c.min is None or v >= c.min)
            and (c.max is None or v <= c.max))


def check(expect: Expect, runs: pd.DataFrame) -> list[Outcome]:
    """Evaluate every expectation on a runs table; one Outcome per check and group."""
    out: list[Outcome] = []
    for c in expect.checks:
        _need(runs, ["status", *_columns_of(c.name), *c.by] if c.status else
              [*_columns_of(c.name), *c.by])
        rows = runs[runs["status"] == c.status] if c.status else runs
        name = c.name + (f" [status={c.status}]" if c.status else "")
        if not c.by:
            v = metric_value(c.name, rows)
            out.append(Outcome(name, "", v, c.bound(), _within(c, v)))
            continue
        for values, part in runs.groupby(list(c.by), sort=True, dropna=False):
            values = values if isinstance(values, tuple) else (values,)
            label = ",".join(f"{k}={id_text(decode_cell(k, x))}"
                             for k, x in zip(c.by, values, strict=True))
            sub = part[part["status"] == c.status] if c.status else part
            v = metric_value(c.name, sub)
            out.append(Outcome(name, label, v, c.bound(), _within(c, v)))
    for c in expect.compares:
        _need(runs, ["status", *_columns_of(c.metric), c.by] if c.status else
              [*_columns_of(c.metric), c.by])
        rows = runs[runs["status"] == c.status] if c.status else runs
        vals = tuple(metric_value(c.metric, rows[_matches(c.by, rows[c.by], v)])
                     for v in c.values)
        a = np.array(vals)
        steps = np.diff(a) if c.increasing else -np.diff(a)
        ok = bool(np.all(steps > 0)) and not np.isnan(a).any()
        sign = " < " if c.increasing else " > "
        name = f"{c.metric} along {c.by}" + (f" [status={c.status}]" if c.status else "")
        out.append(Outcome(name, sign.join(id_text(v) for v in c.values), vals,
                           "increasing" if c.increasing else "decreasing", ok))
    return out


def _num(v: float) -> str:
    return "nan" if math.isnan(v) else f"{v:.4g}"


def format_outcomes(outcomes: Sequence[Outcome]) -> str:
    """Text table of outcomes, one line each, then a summary line."""
    lines = []
    for o in outcomes:
        value = ("(" + ", ".join(_num(v) for v in o.value) + ")" if isinstance(o.value, tuple)
                 else _num(o.value))
        where = f" [{o.group}]" if o.group else ""
        lines.append(f"{'ok  ' if o.ok else 'FAIL'}  {o.name}{where} = {value}  (expected "
                     f"{o.bound})")
    failed = sum(not o.ok for o in outcomes)
    lines.append(f"{len(outcomes) - failed} of {len(outcomes)} expectations hold"
                 + (f", {failed} failed" if failed else ""))
    return "\n".join(lines)
