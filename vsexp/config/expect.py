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
    converged_fraction = [                          # a list: several bounds on one metric
        { min = 0.99, where = { "controller.gain" = [0.04, 0.08] } },   # only these episodes
        { max = 0.01, where = { "controller.gain" = 2.5 } },
    ]
    "max.pose_err_t" = { max = 0.01, claim = "IBVS ends at the desired pose" }
    "fraction.pose_err_t" = { above = 0.1, min = 0.3, status = "converged" }  # a share of rows

    [[expect.compare]]               # the metric along a swept key's values, in a given order
    by = "controller.depth"
    metric = "median_steps"
    increasing = ["true", 1.0]       # strictly: median_steps(depth true) < median_steps(depth 1)
    # decreasing = [...] for the reverse; `order` is accepted as a synonym of `increasing`
    claim = "an underestimated depth slows convergence"

Aggregates: mean, median, min, max, std, pNN (a percentile, p90 = the 90th) and fraction (the
share of the episodes whose column exceeds the bound's `above`, such as the converged episodes
that end at a wrong pose: NaN cells count as not above). Metric columns:
`METRIC_COLUMNS`; statuses: `STATUSES`. Bounds are inclusive (`min <= value <= max`). A metric
over no episodes is NaN and fails. `by` (a key or a list of keys) must name keys swept over a finite
set of values (grid, zip or a random `choice`); `check` evaluates the metric in each group.

`where` (on a bound or a comparison) keeps only the episodes whose swept keys take the listed
values (a value or a list of values per key; keys swept over a finite set, as for `by`; a list
always lists values, so a list-valued setting such as a diagonal gain is wrapped: [[...]]).
`claim` (optional, on a bound or a comparison) says in words what the expectation stands for.
It may hold no digit: the numbers come from the stored results, never from the prose, so a claim
cannot go stale when a result changes. `sentences` renders each expectation's outcome as one
sentence: the claim, the measured value(s) per group, the bound, and whether it holds.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from vsexp.common.errors import Source, SpecError, VsexpError
from vsexp.common.metrics import BY_NAME, NAMES, STATUSES
from vsexp.common.values import canonical_json, from_jsonable, same_value
from vsexp.store.columns import group_rows, is_missing

if TYPE_CHECKING:
    from vsexp.config.sweep import Sweep
    from vsexp.store.manifest import Manifest

METRIC_COLUMNS = NAMES
AGGREGATES = ("mean", "median", "min", "max", "std")
SHORTCUTS = {"converged_fraction": "fraction_status.converged", "median_steps": "median.steps"}
BOUND_FIELDS = ("min", "max", "above", "by", "status", "where", "claim")
COMPARE_FIELDS = ("by", "metric", "above", "increasing", "decreasing", "order", "status", "where",
                  "claim")
FRACTION = "fraction"  # the aggregate that counts the cells above a threshold (`above`)
_PERCENTILE = re.compile(r"^p(100|[1-9]?[0-9])$")


def _suggest(word: str, candidates: Sequence[str]) -> str:
    """A did-you-mean for an error message (`keys.suggest`). `vsexp.config.keys` loads the
    parameters and the feature registry: imported where a message, a parameter value or a group
    label needs it, so that checking ungrouped expectations (`vsexp check`) does without it."""
    from vsexp.config.keys import suggest

    return suggest(word, candidates)


def metric_problem(name: str, columns: Sequence[str] = METRIC_COLUMNS) -> str | None:
    """Why `name` is not a metric over the metric `columns`, or None if it is one."""
    name = SHORTCUTS.get(name, name)
    if name == "count":
        return None
    head, dot, tail = name.partition(".")
    if not dot:
        return "unknown metric" + _suggest(name, (*SHORTCUTS, "count", *AGGREGATES,
                                                 "fraction_status"))
    if head == "fraction_status":
        if tail in STATUSES:
            return None
        return f"unknown status '{tail}'" + _suggest(tail, STATUSES) + "; statuses: " + \
            ", ".join(STATUSES)
    if head not in (*AGGREGATES, FRACTION) and not _PERCENTILE.match(head):
        return f"unknown aggregate '{head}'" + _suggest(head, (*AGGREGATES, FRACTION)) + \
            "; expected mean, median, min, max, std, pNN or fraction"
    if tail not in columns:
        return f"unknown metric column '{tail}'" + _suggest(tail, columns) + \
            "; columns: " + ", ".join(columns)
    return None


def is_metric(name: str, columns: Sequence[str] = METRIC_COLUMNS) -> bool:
    """Whether `name` is a metric name (shortcut, count, fraction_status.S or agg.column)."""
    return metric_problem(name, columns) is None


# --------------------------------------------------------------------------- parsing


def flatten_expect(raw: Mapping[str, Any], src: Source,
                   columns: Sequence[str] = METRIC_COLUMNS) -> dict[str, Any]:
    """Normalise [expect] into {"metrics": {name: table}, "compare": [tables]}; `columns`
    are the metric columns of the table checked (the runs', or an analysis's)."""
    out: dict[str, Any] = {"metrics": {}, "compare": []}

    def walk(table: Mapping[str, Any], prefix: str) -> None:
        for k, v in table.items():
            path = f"{prefix}.{k}" if prefix else str(k)
            if not prefix and k == "compare":
                out["compare"] = v
            elif is_metric(path, columns):
                out["metrics"][path] = v
            elif isinstance(v, Mapping) and not set(v) <= set(BOUND_FIELDS):
                walk(v, path)
            else:
                raise src.error(f"expect.{path}", f"{metric_problem(path, columns)}; expected "
                                "a metric such as converged_fraction, median_steps, "
                                "fraction_status.<status> or <aggregate>.<column>")

    walk(raw, "")
    return out


def apply_override(flat: dict[str, Any], key: str, value: Any, src: Source,
                   columns: Sequence[str] = METRIC_COLUMNS) -> None:
    """Apply one `--set expect...=value`: a whole metric table, one bound, or the compare list."""
    rest = key.removeprefix("expect.")
    head, _, last = rest.rpartition(".")
    if rest == "compare":
        flat["compare"] = value
    elif is_metric(rest, columns):
        flat["metrics"][rest] = value
    elif last in BOUND_FIELDS and is_metric(head, columns):
        table = flat["metrics"].setdefault(head, {})
        if not isinstance(table, dict):
            raise SpecError("--set", key, f"expect.{head} is not a table")
        table[last] = value
    else:
        problem = (metric_problem(head, columns) if last in BOUND_FIELDS and head
                   else metric_problem(rest, columns))
        raise SpecError("--set", key, f"{problem}; expected expect.<metric>, "
                        "expect.<metric>.<min|max|by|status> or expect.compare")


def _number(v: Any, where: str, src: Source, field: str) -> float:
    if not isinstance(v, int | float) or isinstance(v, bool) or math.isnan(v):
        raise src.error(f"{where}.{field}", f"got {v!r}; expected a number")
    return float(v)


def _status(v: Any, where: str, src: Source) -> str | None:
    if v is None or v in STATUSES:
        return v
    hint = _suggest(v, STATUSES) if isinstance(v, str) else ""
    raise src.error(where, f"status = {v!r}{hint}; expected one of " + ", ".join(STATUSES))


def _group_key(v: Any, where: str, src: Source, sweep: Sweep) -> str:
    if not isinstance(v, str):
        raise src.error(where, f"by = {v!r}; expected a swept key (a string)")
    if v not in sweep.swept_keys():
        swept = ", ".join(sweep.swept_keys()) or "none"
        raise src.error(where, f"by = '{v}' is not a swept key" + _suggest(v, sweep.swept_keys())
                        + f"; swept keys: {swept}")
    if sweep.values_of(v) is None:
        raise src.error(where, f"by = '{v}' is sampled from a continuous distribution; expected "
                        "a key swept over a grid, a zip or a random choice")
    return v


def _swept_value(key: str, v: Any, j: int, where: str, src: Source, sweep: Sweep) -> Any:
    """The swept value of `key` that `v` (as written in the file) names."""
    from vsexp.config.keys import KEYS, canonical, check_value, id_text

    try:  # a parameter's value as the sweep stores it; an analysis's axes hold plain numbers
        cv = canonical(key, check_value(key, v, src)) if key in KEYS else v
    except SpecError as e:
        raise src.error(where, f"value {j}: {e.message}") from None
    swept = sweep.values_of(key) or []  # the very value first: 1e-300 is not 0, though close
    hit = next((s for s in swept if canonical_json(s) == canonical_json(cv)), None)
    hit = next((s for s in swept if same_value(s, cv)), None) if hit is None else hit
    if hit is None:
        raise src.error(where, f"value {v!r} is not among the swept values of {key}: "
                        + ", ".join(id_text(s) for s in swept))
    return hit


def _where(v: Any, where: str, src: Source, sweep: Sweep) -> tuple[tuple[str, tuple], ...]:
    """`where = {key = value or [values]}` as ((key, (swept values...)), ...), keys sorted."""
    if v is None:
        return ()
    if not isinstance(v, Mapping) or not v:
        raise src.error(f"{where}.where", f"got {v!r}; expected a table of swept keys and their "
                        'values, such as { "controller.gain" = [0.04, 0.08] }')
    flat: dict[str, Any] = {}

    def walk(table: Mapping[str, Any], prefix: str) -> None:
        for k, x in table.items():
            path = f"{prefix}.{k}" if prefix else str(k)
            if isinstance(x, Mapping) and path not in sweep.swept_keys():
                walk(x, path)
            else:
                flat[path] = x

    walk(v, "")
    out = []
    for key in sorted(flat):
        here = f"{where}.where.{key}"
        _group_key(key, here, src, sweep)
        values = flat[key] if isinstance(flat[key], list) else [flat[key]]
        if not values:
            raise src.error(here, "got []; expected a value or a list of values")
        out.append((key, tuple(_swept_value(key, x, j, here, src, sweep)
                               for j, x in enumerate(values))))
    return tuple(out)


def where_text(where: Sequence[tuple[str, tuple]]) -> str:
    """'controller.gain=1' or 'controller.gain=1.5 or 2, noise.sigma=0'."""
    if not where:
        return ""
    from vsexp.config.keys import id_text

    return ", ".join(f"{k}=" + " or ".join(id_text(x) for x in vs) for k, vs in where)


def _claim(v: Any, where: str, src: Source) -> str:
    """A claim's text: a non-empty string holding no digit (results come from the runs)."""
    if v is None:
        return ""
    if not isinstance(v, str) or not v.strip():
        raise src.error(f"{where}.claim", f"got {v!r}; expected a sentence in words")
    number = next((w for w in v.split() if any(ch.isdigit() for ch in w)), None)
    if number:
        raise src.error(f"{where}.claim", f"holds the number {number!r}; a claim must "
                        "not hard-code a result (the sentence states the measured value and the "
                        "bound itself): say it in words and put the number in min/max")
    return " ".join(v.split())


@dataclass(frozen=True)
class Check:
    """One bounded metric, over all episodes or in every group of `by`."""

    name: str
    min: float | None = None
    max: float | None = None
    by: tuple[str, ...] = ()
    status: str | None = None
    claim: str = ""
    where: tuple[tuple[str, tuple], ...] = ()
    above: float | None = None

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
    claim: str = ""
    where: tuple[tuple[str, tuple], ...] = ()
    above: float | None = None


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
                        "status": c.status, "where": {k: list(v) for k, v in c.where},
                        "claim": c.claim, **_above_field(c.above)} for c in self.checks],
            "compare": [{"metric": c.metric, "by": c.by, "values": list(c.values),
                         "increasing": c.increasing, "status": c.status,
                         "where": {k: list(v) for k, v in c.where}, "claim": c.claim,
                         **_above_field(c.above)}
                        for c in self.compares],
        }


def _above_field(above: float | None) -> dict[str, float]:
    """`above` in the resolved form only where it is set, so that the resolved form (and the
    spec hash made from it) of an [expect] without a fraction stays what it was."""
    return {} if above is None else {"above": above}


# --------------------------------------------------------------------------- the one parser
#
# An [expect] comes in two forms of one schema: as the experiment file writes it (`_Written`:
# a table per metric, checked against the sweep, errors a `SpecError` naming the file's key) and
# as a manifest records it (`_Stored`: `Expect.resolved`, not trusted, errors naming the
# manifest). `_read` reads either into an `Expect` through the same record readers
# (`_read_check`, `_read_compare`); a form supplies only how it spells and checks each field.


class _Written:
    """[expect] as written in an experiment file (flattened by `flatten_expect`), checked
    against the sweep (or an analysis's axes) and metric `columns`."""

    def __init__(self, flat: Mapping[str, Any], src: Source, sweep: Sweep,
                 columns: Sequence[str]) -> None:
        self.flat, self.src, self.sweep, self.columns = flat, src, sweep, columns

    def fail(self, at: str, what: str) -> Exception:
        return self.src.error(at, what)

    def checks(self) -> list[tuple[str, Any, str]]:
        """(metric name, its table, where) of every bound, in the file's order."""
        for n, ts in self.flat["metrics"].items():
            if isinstance(ts, list) and not ts:
                raise self.fail(f"expect.{n}", "empty list; expected a bound such as "
                                "{min = 0.9} or a list of them")
        return [(n, t, f"expect.{n}[{i}]" if isinstance(ts, list) else f"expect.{n}")
                for n, ts in self.flat["metrics"].items()
                for i, t in enumerate(ts if isinstance(ts, list) else [ts])]

    def compares(self) -> list[tuple[Any, str]]:
        compare = self.flat["compare"]
        if isinstance(compare, Mapping):
            compare = [compare]
        if not isinstance(compare, list):
            raise self.fail("expect.compare", "expected [[expect.compare]] tables")
        return [(t, f"expect.compare[{i}]") for i, t in enumerate(compare)]

    def check_fields(self, table: Any, at: str) -> None:
        if not isinstance(table, Mapping):
            raise self.fail(at, f"got {table!r}; expected a table such as {{min = 0.9}} or "
                            "{max = 100}")
        for k in table:
            if k not in BOUND_FIELDS:
                raise self.fail(f"{at}.{k}", "unknown field" + _suggest(k, BOUND_FIELDS)
                                + "; expected min, max, above, by, status, where or claim")

    def compare_fields(self, table: Any, at: str) -> None:
        if not isinstance(table, Mapping):
            raise self.fail(at, "expected a table [[expect.compare]] with by, metric and "
                            "increasing (or decreasing)")
        for k in table:
            if k not in COMPARE_FIELDS:
                raise self.fail(f"{at}.{k}", "unknown field" + _suggest(k, COMPARE_FIELDS)
                                + "; expected by, metric, above, increasing or decreasing, "
                                "status, where, claim")
        if "by" not in table or "metric" not in table:
            missing = "by" if "by" not in table else "metric"
            raise self.fail(f"{at}.{missing}", "missing; a comparison needs by, metric and "
                            "increasing (or decreasing)")

    def number(self, table: Mapping[str, Any], field: str, at: str) -> float | None:
        return _number(table[field], at, self.src, field) if field in table else None

    def group_keys(self, table: Mapping[str, Any], at: str) -> tuple[str, ...]:
        by = table.get("by", ())
        by = (by,) if isinstance(by, str) else by
        if not isinstance(by, list | tuple):
            raise self.fail(f"{at}.by", f"got {by!r}; expected a swept key or a list of them")
        return tuple(_group_key(b, f"{at}.by", self.src, self.sweep) for b in by)

    def group_key(self, table: Mapping[str, Any], at: str) -> str:
        return _group_key(table["by"], f"{at}.by", self.src, self.sweep)

    def metric(self, table: Mapping[str, Any], at: str) -> str:
        metric = table["metric"]
        if not isinstance(metric, str) or not is_metric(metric, self.columns):
            problem = (metric_problem(metric, self.columns) if isinstance(metric, str)
                       else f"got {metric!r}")
            raise self.fail(f"{at}.metric", f"{problem}; expected a metric name")
        return metric

    def order(self, table: Mapping[str, Any], at: str, by: str) -> tuple[tuple[Any, ...], bool]:
        """The compared values of `by`, matched to its swept values, and whether increasing."""
        directions = [d for d in ("increasing", "decreasing", "order") if d in table]
        if len(directions) != 1:
            raise self.fail(at, "expected exactly one of increasing = [...] or "
                            "decreasing = [...]")
        d = directions[0]
        values = table[d]
        if not isinstance(values, list) or len(values) < 2:
            raise self.fail(f"{at}.{d}", f"got {values!r}; expected a list of at least two "
                            f"values of {by}")
        return tuple(_swept_value(by, v, j, f"{at}.{d}", self.src, self.sweep)
                     for j, v in enumerate(values)), d != "decreasing"

    def status(self, table: Mapping[str, Any], at: str) -> str | None:
        return _status(table.get("status"), f"{at}.status", self.src)

    def claim(self, table: Mapping[str, Any], at: str) -> str:
        return _claim(table.get("claim"), at, self.src)

    def where(self, table: Mapping[str, Any], at: str) -> tuple[tuple[str, tuple], ...]:
        return _where(table.get("where"), at, self.src, self.sweep)

    def above(self, name: str, table: Mapping[str, Any], at: str) -> float | None:
        """The threshold of a `fraction` metric: required there, refused elsewhere."""
        fraction = SHORTCUTS.get(name, name).partition(".")[0] == FRACTION
        if fraction and "above" not in table:
            raise self.fail(f"{at}.above", f"missing; {name} counts the episodes whose column "
                            "exceeds a threshold: give it as above = <number>")
        if not fraction and "above" in table:
            raise self.fail(f"{at}.above", f"only a fraction metric takes a threshold; {name} "
                            "is not one (write fraction.<column>)")
        return _number(table["above"], at, self.src, "above") if fraction else None


class _MalformedError(Exception):
    """A stored [expect] form that `from_resolved` cannot read: where, and what is wrong."""

    def __init__(self, at: str, what: str) -> None:
        super().__init__(f"{at}: {what}")


class _Stored:
    """[expect] as a manifest records it (`Expect.resolved`): every field present, values as
    JSON keeps them (a non-finite bound as text), keys and values not checked against a sweep
    (the run checked them), nothing trusted."""

    CHECK = ("name", "min", "max", "by", "status", "where", "claim")
    COMPARE = ("metric", "by", "values", "increasing", "status", "where", "claim")

    def __init__(self, data: Any) -> None:
        self.data = data

    def fail(self, at: str, what: str) -> Exception:
        return _MalformedError(at, what)

    def _lists(self) -> dict[str, Any]:
        table = self._fields(self.data, "expect", ("checks", "compare"))
        if not isinstance(table["checks"], list) or not isinstance(table["compare"], list):
            raise self.fail("expect", "expected lists 'checks' and 'compare'")
        return table

    def checks(self) -> list[tuple[str, Any, str]]:
        out = []
        for i, c in enumerate(self._lists()["checks"]):
            at = f"expect.checks[{i}]"
            c = self._fields(c, at, self.CHECK)
            out.append((self._metric(c["name"], f"{at}.name"), c, at))
        return out

    def compares(self) -> list[tuple[Any, str]]:
        return [(c, f"expect.compare[{i}]") for i, c in enumerate(self._lists()["compare"])]

    def _fields(self, table: Any, at: str, required: Sequence[str]) -> dict[str, Any]:
        if not isinstance(table, dict):
            raise self.fail(at, f"got {table!r}; expected an object")
        missing = [k for k in required if k not in table]
        if missing:
            raise self.fail(at, f"missing key {missing[0]!r}")
        return table

    def check_fields(self, table: Any, at: str) -> None:
        pass  # read with the check's name (`checks`)

    def compare_fields(self, table: Any, at: str) -> None:
        self._fields(table, at, self.COMPARE)

    def number(self, table: Mapping[str, Any], field: str, at: str) -> float | None:
        """A bound as `resolved` wrote it: a number, None, or a non-finite one as text."""
        v = table.get(field)
        if v is None:
            return None
        if isinstance(v, str) and v in ("inf", "-inf"):
            return float(v)
        if not isinstance(v, int | float) or isinstance(v, bool) or math.isnan(v):
            raise self.fail(f"{at}.{field}", f"got {v!r}; expected a number or null")
        return float(v)

    def _text(self, v: Any, at: str, allowed: Sequence[str] | None = None) -> str:
        if not isinstance(v, str) or (allowed is not None and v not in allowed):
            expected = "a string" if allowed is None else "one of " + ", ".join(allowed)
            raise self.fail(at, f"got {v!r}; expected {expected}")
        return v

    def _metric(self, v: Any, at: str) -> str:
        """A metric name (its column is checked against the table by `check`)."""
        name = self._text(v, at)
        problem = metric_problem(name, (SHORTCUTS.get(name, name).partition(".")[2],))
        if problem:
            raise self.fail(at, f"{problem}; expected a metric name")
        return name

    def group_keys(self, table: Mapping[str, Any], at: str) -> tuple[str, ...]:
        by = table["by"]
        if not isinstance(by, list) or not all(isinstance(b, str) for b in by):
            raise self.fail(f"{at}.by", f"got {by!r}; expected a list of strings")
        return tuple(by)

    def group_key(self, table: Mapping[str, Any], at: str) -> str:
        return self._text(table["by"], f"{at}.by")

    def metric(self, table: Mapping[str, Any], at: str) -> str:
        return self._metric(table["metric"], f"{at}.metric")

    def order(self, table: Mapping[str, Any], at: str, by: str) -> tuple[tuple[Any, ...], bool]:
        values, increasing = table["values"], table["increasing"]
        if not isinstance(values, list) or len(values) < 2:
            raise self.fail(f"{at}.values", f"got {values!r}; expected a list of at least two "
                            "values")
        if not isinstance(increasing, bool):
            raise self.fail(f"{at}.increasing", f"got {increasing!r}; expected true or false")
        return tuple(from_jsonable(x) for x in values), increasing

    def status(self, table: Mapping[str, Any], at: str) -> str | None:
        v = table["status"]
        return None if v is None else self._text(v, f"{at}.status", STATUSES)

    def claim(self, table: Mapping[str, Any], at: str) -> str:
        return self._text(table["claim"], f"{at}.claim")

    def where(self, table: Mapping[str, Any], at: str) -> tuple[tuple[str, tuple], ...]:
        v = table["where"]
        if not isinstance(v, dict) or not all(isinstance(x, list) and x for x in v.values()):
            raise self.fail(f"{at}.where", f"got {v!r}; expected an object of non-empty lists")
        return tuple((k, tuple(from_jsonable(x) for x in v[k])) for k in sorted(v))

    def above(self, name: str, table: Mapping[str, Any], at: str) -> float | None:
        return self.number(table, "above", at)


_Form = _Written | _Stored


def _read_check(name: str, table: Any, at: str, form: _Form) -> Check:
    """One bound on metric `name` (its table at `at`), in either form."""
    form.check_fields(table, at)
    lo, hi = form.number(table, "min", at), form.number(table, "max", at)
    if lo is None and hi is None:
        raise form.fail(at, "no bound; expected min and/or max")
    if lo is not None and hi is not None and lo > hi:
        raise form.fail(at, f"min {lo:g} > max {hi:g}; expected min <= max")
    by = form.group_keys(table, at)
    return Check(name, lo, hi, by, form.status(table, at), form.claim(table, at),
                 form.where(table, at), form.above(name, table, at))


def _read_compare(table: Any, at: str, form: _Form) -> Compare:
    """One comparison (its table at `at`), in either form."""
    form.compare_fields(table, at)
    by = form.group_key(table, at)
    metric = form.metric(table, at)
    values, increasing = form.order(table, at, by)
    return Compare(metric, by, values, increasing, form.status(table, at),
                   form.claim(table, at), form.where(table, at),
                   form.above(metric, table, at))


def _read(form: _Form) -> Expect:
    checks = tuple(_read_check(name, table, at, form) for name, table, at in form.checks())
    return Expect(checks, tuple(_read_compare(t, at, form) for t, at in form.compares()))


def parse_expect(flat: Mapping[str, Any], src: Source, sweep: Sweep,
                 columns: Sequence[str] = METRIC_COLUMNS) -> Expect:
    """Validate a flattened [expect] (`flatten_expect`) against the experiment's sweep (or an
    analysis's axes: anything with `swept_keys` and `values_of`) and metric `columns`."""
    return _read(_Written(flat, src, sweep, columns))


def from_resolved(data: Any, where: str) -> Expect:
    """The `Expect` whose `Expect.resolved` form is `data`: the expectations a manifest records,
    as the experiment was run with them (its file and every --set applied). What is read back is
    not trusted: a malformed form is a `VsexpError` naming `where` and the key."""
    try:
        return _read(_Stored(data))
    except _MalformedError as e:
        raise VsexpError(f"{where}: not a valid manifest ({e}); run the experiment again with "
                         "--force to recompute it") from None


# --------------------------------------------------------------------------- checking


@dataclass(frozen=True)
class Outcome:
    """The result of one expectation in one group: the measured value against its bound.

    `expectation` numbers the expectation within its [expect] table (checks, then comparisons),
    so the outcomes of one expectation's groups can be told apart from the next one's; `metric`
    and `status` are the expectation's own (`name` adds the filters for display); `labels`
    name a comparison's values, one `key=value` per entry of `value`; `where` the episodes the
    expectation was restricted to (`where_text`), empty for all, and `where_keys` their keys;
    `by` the keys that split a bound into groups.
    """

    name: str
    group: str
    value: float | tuple[float, ...]
    bound: str
    ok: bool
    claim: str = ""
    metric: str = ""
    status: str | None = None
    expectation: int = 0
    labels: tuple[str, ...] = ()
    where: str = ""
    where_keys: tuple[str, ...] = ()
    by: tuple[str, ...] = ()
    above: float | None = None


class _Rows:
    """Some rows (`index`) of a runs table (`vsexp.store.columns.Columns`, a DataFrame, any
    table whose `runs[name]` is a column): each column read once as a numpy array."""

    def __init__(self, runs: Any, index: np.ndarray | None = None,
                 cache: dict[str, np.ndarray] | None = None) -> None:
        self.runs = runs
        self.index = np.arange(len(runs)) if index is None else index
        self._cache = {} if cache is None else cache

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._cache:
            self._cache[name] = np.asarray(self.runs[name])
        return self._cache[name][self.index]

    def take(self, keep: np.ndarray) -> _Rows:
        """The rows where the boolean `keep` (one per row here) holds."""
        return _Rows(self.runs, self.index[keep], self._cache)


def _numeric(x: np.ndarray) -> np.ndarray:
    """A column as floats; a cell that is not a number (or numeric text) is NaN (as pandas'
    `to_numeric(errors="coerce")`)."""
    if x.dtype.kind in "biuf":
        return x.astype(float)

    def number(c: Any) -> float:
        if is_missing(c) or isinstance(c, bool):
            return math.nan
        try:
            return float(c)
        except (TypeError, ValueError):
            return math.nan

    return np.array([number(c) for c in x.tolist()], dtype=float)


def _aggregate(head: str, x: np.ndarray) -> float:
    """mean, median, min, max, std or pNN of the non-NaN values of `x` (NaN over none), each
    computed as pandas' Series method does."""
    valid = ~np.isnan(x)
    count = int(valid.sum())
    if count == 0 or (head == "std" and count < 2):
        return math.nan
    if _PERCENTILE.match(head):
        return float(np.quantile(x[valid], int(head[1:]) / 100))
    if head == "median":
        return float(np.nanmedian(x[valid]))
    if head in ("min", "max"):
        return float(getattr(x[valid], head)())
    filled = np.where(valid, x, 0.0)
    mean = filled.sum() / count
    if head == "mean":
        return float(mean)
    square = np.where(valid, (mean - filled) ** 2, 0.0)  # two passes, as pandas' nanvar
    return float(np.sqrt(square.sum() / (count - 1)))


def metric_value(name: str, runs: Any, above: float | None = None) -> float:
    """A metric (module docstring) over the rows of a runs table; NaN over no rows. `above`:
    the threshold of a `fraction` metric."""
    rows = runs if isinstance(runs, _Rows) else _Rows(runs)
    name = SHORTCUTS.get(name, name)
    if name == "count":
        return float(len(rows))
    if len(rows) == 0:
        return math.nan
    head, _, tail = name.partition(".")
    if head == "fraction_status":
        return float((rows["status"] == tail).mean())
    x = _numeric(rows[tail])
    if head == FRACTION:
        with np.errstate(invalid="ignore"):
            return float((x > above).mean())
    return _aggregate(head, x)


def _need(runs: Any, columns: Sequence[str]) -> None:
    missing = [c for c in columns if c not in runs.columns]
    if missing:
        raise VsexpError(f"expectations need column(s) {', '.join(missing)}, absent from the "
                         "runs table")


def _columns_of(name: str) -> list[str]:
    name = SHORTCUTS.get(name, name)
    head, _, tail = name.partition(".")
    return [] if name == "count" else ["status"] if head == "fraction_status" else [tail]


def _matches(key: str, cells: np.ndarray, value: Any) -> np.ndarray:
    """Rows whose stored cell for `key` decodes to `value`. A number matches exactly: `value` is
    the swept value itself (`_swept_value` found it), and Parquet and the manifest's JSON keep
    every float exact, so two swept values however close (0 and 1e-300) stay apart."""
    if cells.dtype.kind in "biufc":
        if not isinstance(value, int | float):
            return np.zeros(len(cells), dtype=bool)
        return cells.astype(float) == float(value)
    from vsexp.config.keys import KEYS, decode_cell

    decoded: dict[Any, bool] = {}

    def same(c: Any) -> bool:
        if c not in decoded:  # analysis: its cells as they are
            decoded[c] = same_value(decode_cell(key, c) if key in KEYS else c, value)
        return decoded[c]

    return np.array([same(c) for c in cells.tolist()], dtype=bool)


def _restrict(rows: _Rows, where: Sequence[tuple[str, tuple]]) -> _Rows:
    """The rows whose every `where` key takes one of its listed values."""
    keep = np.ones(len(rows), dtype=bool)
    for key, values in where:
        hit = np.zeros(len(rows), dtype=bool)
        for v in values:
            hit |= _matches(key, rows[key], v)
        keep &= hit
    return rows.take(keep)


def where_mask(where: Sequence[tuple[str, tuple]], runs: Any) -> np.ndarray:
    """Boolean (rows,) of the runs an expectation's `where` keeps (all for an empty one)."""
    keep = np.zeros(len(runs), dtype=bool)
    keep[_restrict(_Rows(runs), where).index] = True
    return keep


def _threshold(above: float | None) -> str:
    """How a fraction's threshold shows in an outcome's name: 'fraction.pose_err_t>0.1'."""
    return "" if above is None else f">{above:g}"


def _within(c: Check, v: float) -> bool:
    return (not math.isnan(v) and (c.min is None or v >= c.min)
            and (c.max is None or v <= c.max))


def check(expect: Expect, runs: Any) -> list[Outcome]:
    """Evaluate every expectation on a runs table (`vsexp.store.columns.Columns` or a
    DataFrame); one Outcome per check and group (groups sorted by value, missing last)."""
    table = _Rows(runs)
    out: list[Outcome] = []
    for i, c in enumerate(expect.checks):
        kept = where_text(c.where)
        tag = {"claim": c.claim, "metric": c.name, "status": c.status, "expectation": i,
               "where": kept, "where_keys": tuple(k for k, _ in c.where), "by": c.by,
               "above": c.above}
        _need(runs, [*(["status"] if c.status else []), *_columns_of(c.name), *c.by,
                     *(k for k, _ in c.where)])
        chosen = _restrict(table, c.where)
        rows = chosen.take(chosen["status"] == c.status) if c.status else chosen
        name = c.name + _threshold(c.above) + (f" [status={c.status}]" if c.status else "") + (
            f" [where {kept}]" if kept else "")
        if not c.by or not len(chosen):  # no episodes to group: one NaN outcome, which fails
            v = metric_value(c.name, rows, c.above)
            out.append(Outcome(name, "", v, c.bound(), _within(c, v), **tag))
            continue
        from vsexp.config.keys import KEYS, decode_cell, id_text

        codes, keys = group_rows([chosen[k] for k in c.by], sort=True)
        for g, values in enumerate(keys):
            part = chosen.take(codes == g)
            label = ",".join(f"{k}={id_text(decode_cell(k, x) if k in KEYS else x)}"
                             for k, x in zip(c.by, values, strict=True))
            sub = part.take(part["status"] == c.status) if c.status else part
            v = metric_value(c.name, sub, c.above)
            out.append(Outcome(name, label, v, c.bound(), _within(c, v), **tag))
    for i, c in enumerate(expect.compares, start=len(expect.checks)):
        from vsexp.config.keys import id_text

        _need(runs, [*(["status"] if c.status else []), *_columns_of(c.metric), c.by,
                     *(k for k, _ in c.where)])
        rows = _restrict(table, c.where)
        rows = rows.take(rows["status"] == c.status) if c.status else rows
        kept = where_text(c.where)
        vals = tuple(metric_value(c.metric, rows.take(_matches(c.by, rows[c.by], v)), c.above)
                     for v in c.values)
        a = np.array(vals)
        steps = np.diff(a) if c.increasing else -np.diff(a)
        ok = bool(np.all(steps > 0)) and not np.isnan(a).any()
        sign = " < " if c.increasing else " > "
        name = f"{c.metric}{_threshold(c.above)} along {c.by}" + (
            f" [status={c.status}]" if c.status else "") + (f" [where {kept}]" if kept else "")
        out.append(Outcome(name, sign.join(id_text(v) for v in c.values), vals,
                           "increasing" if c.increasing else "decreasing", ok, c.claim,
                           c.metric, c.status, i,
                           tuple(f"{c.by}={id_text(v)}" for v in c.values), kept,
                           tuple(k for k, _ in c.where), (c.by,), c.above))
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


# --------------------------------------------------------------------------- sentences

_AGGREGATE_WORDS = {"mean": "mean", "median": "median", "min": "smallest", "max": "largest",
                    "std": "standard deviation of"}
_COLUMN_WORDS = {name: m.words for name, m in BY_NAME.items()}


def metric_words(name: str, above: float | None = None) -> str:
    """A metric's name in words: 'converged fraction', 'median steps', '90th percentile of ...',
    'fraction with <column> above <threshold>' (`above`: a fraction metric's threshold)."""
    name = SHORTCUTS.get(name, name)
    if name == "count":
        return "episodes"
    head, _, tail = name.partition(".")
    if head == "fraction_status":
        return "converged fraction" if tail == "converged" else f"fraction ending {tail}"
    column = _COLUMN_WORDS.get(tail, tail)
    if head == FRACTION:
        return f"fraction with {column} above {above:g}"
    if tail == "steps" and head in ("min", "max"):
        return "fewest steps" if head == "min" else "most steps"
    if _PERCENTILE.match(head):
        n = int(head[1:])
        suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
        return f"{n}{suffix} percentile of {column}"
    return f"{_AGGREGATE_WORDS.get(head, head)} {column}"


def _measured(v: float, metric: str) -> str:
    """A measured value as a reader wants it: fractions to two places, counts whole, else 3 s.f."""
    if math.isnan(v):
        return "undefined (no episodes)"
    if v == -1 and metric.endswith(".first_left_image"):
        return "-1 (no point left the image)"
    if SHORTCUTS.get(metric, metric).partition(".")[0] in ("fraction_status", FRACTION):
        return f"{v:.2f}"
    if abs(v) < 1e15 and v == int(v):  # inf (a singular Jacobian's condition) is not a count
        return f"{int(v)}"
    return f"{v:.3g}"


def _bound_words(bound: str) -> str:
    return bound.replace(">= ", "≥ ").replace("<= ", "≤ ")


LISTED = 4
"""Groups a sentence names one by one; over more it states the range and the exceptions, and the
page folds the full list (`answers`)."""


def _label(o: Outcome) -> str:
    return o.group or o.where


def _over(group: Sequence[Outcome], labels: Sequence[str], values: Sequence[float],
          metric: str, of: str) -> str:
    """Many groups' values in a phrase: one value in each, or the smallest and the largest with
    where they are, and how many groups hold no episodes."""
    shown = [(v, lab) for v, lab in zip(values, labels, strict=True) if not math.isnan(v)]
    empty = len(values) - len(shown)
    n = len(values)
    if not shown:
        return f"undefined (no episodes) in each of the {n} groups{of}"
    texts = {_measured(v, metric) for v, _ in shown}
    if len(texts) == 1:
        text = f"{texts.pop()} in {'each' if not empty else len(shown)} of the {n} groups{of}"
    else:
        lo = min(shown, key=lambda t: t[0])
        hi = max(shown, key=lambda t: t[0])
        text = (f"from {_measured(lo[0], metric)} at {lo[1]} to {_measured(hi[0], metric)} at "
                f"{hi[1]} over {n} groups{of}")
    if empty:
        text += f", undefined (no episodes) in {empty}"
    return text


def _verdict(labels: Sequence[str], ok: Sequence[bool]) -> str:
    """'holds', 'holds in all 24', 'does not hold at a, b' or 'does not hold in 7 of 24 groups
    (at a, b, c, d and 3 more)'."""
    failed = [lab for lab, good in zip(labels, ok, strict=True) if not good]
    n = len(labels)
    if not failed:
        return "holds" if n <= LISTED else f"holds in all {n}"
    if n == 1:
        return "does not hold"
    if len(failed) <= LISTED:
        return "does not hold at " + ", ".join(failed)
    if len(failed) == n:
        return f"does not hold in any of the {n} groups"
    return (f"does not hold in {len(failed)} of {n} groups (at {', '.join(failed[:LISTED])} "
            f"and {len(failed) - LISTED} more)")


def _what(first: Outcome, grouped: bool) -> str:
    what = metric_words(first.metric or first.name, first.above)
    if first.status:
        what += f" over {first.status} episodes"
    if first.where and grouped and not set(first.where_keys) <= set(first.by):
        what += f" ({first.where})"  # the groups' labels do not already say it
    return what


def _finish(claim: str, text: str) -> str:
    text = f"{claim}: {text}" if claim else text
    return text[0].upper() + text[1:]


def _sentence(group: Sequence[Outcome]) -> str:
    """One expectation's outcomes (one per group, or one comparison) as one sentence; over more
    than LISTED groups, the range of the values and the groups where it fails."""
    first = group[0]
    grouped = bool(first.group) or isinstance(first.value, tuple)
    what = _what(first, grouped)
    if isinstance(first.value, tuple):
        parts = ", ".join(f"{_measured(v, first.metric)} at {label}"
                          for v, label in zip(first.value, first.labels, strict=True))
        expected = f"expected {first.bound} in that order"
    elif len(group) > LISTED:
        of = f" of {', '.join(first.by)}" if first.by else ""
        parts = _over(group, [_label(o) for o in group], [float(o.value) for o in group],
                      first.metric, of)
        expected = f"expected {_bound_words(first.bound)} in each group"
    else:
        parts = ", ".join(_measured(o.value, first.metric) + (f" at {_label(o)}" if _label(o)
                                                             else "") for o in group)
        expected = f"expected {_bound_words(first.bound)}" + (" in each group"
                                                              if len(group) > 1 else "")
    verdict = _verdict([o.group for o in group], [o.ok for o in group])
    return _finish(first.claim, f"{what} {parts} ({expected}) — {verdict}.")


def _by_expectation(outcomes: Sequence[Outcome]) -> list[list[Outcome]]:
    groups: list[list[Outcome]] = []
    for o in outcomes:
        if groups and groups[-1][0].expectation == o.expectation and \
                groups[-1][0].name == o.name and not isinstance(o.value, tuple):
            groups[-1].append(o)
        else:
            groups.append([o])
    return groups


def sentences(outcomes: Sequence[Outcome]) -> list[str]:
    """One sentence per expectation, from the outcomes `check` returns (in their order).

    Each sentence is the expectation's claim (if it has one), the measured value in every group
    (or along a comparison's values), the bound, and "holds" or "does not hold" (naming the
    groups where it fails), e.g. "Current Jacobian fails at π: converged fraction 0.00 at
    initial.pose.yaw=3.14 (expected ≤ 0.1) — holds." Over more than LISTED groups it states
    the smallest and largest value, where, and the groups where it fails. Every number comes
    from `outcomes`.
    """
    return [_sentence(g) for g in _by_expectation(outcomes)]


@dataclass(frozen=True)
class Answer:
    """One point of a study's answer: a sentence that summarises, and the full list it
    summarises (one line per group or per expectation; empty where the sentence says all)."""

    sentence: str
    details: tuple[str, ...]
    outcomes: tuple[Outcome, ...]


def _detail(o: Outcome) -> str:
    return (f"{_measured(float(o.value), o.metric)} at {_label(o) or 'all episodes'} "
            f"(expected {_bound_words(o.bound)}) — {'holds' if o.ok else 'does not hold'}")


def answers(outcomes: Sequence[Outcome]) -> list[Answer]:
    """The answer of a study as the page states it: consecutive expectations with one claim and
    one metric (a bound per swept value, say) become one summarising sentence whose details are
    their own sentences; an expectation over more than LISTED groups is summarised by
    `sentences` and detailed group by group."""
    runs: list[list[list[Outcome]]] = []
    for g in _by_expectation(outcomes):
        o = g[0]
        prev = runs[-1][-1][0] if runs else None
        if (prev is not None and o.claim and prev.claim == o.claim and prev.metric == o.metric
                and prev.status == o.status and not isinstance(o.value, tuple)
                and not isinstance(prev.value, tuple)):
            runs[-1].append(g)
        else:
            runs.append([g])
    out = []
    for run in runs:
        flat = [o for g in run for o in g]
        if len(run) == 1:
            g = run[0]
            details = tuple(_detail(o) for o in g) if len(g) > LISTED else ()
            out.append(Answer(_sentence(g), details, tuple(g)))
            continue
        first = flat[0]
        bounds = {o.bound for o in flat}
        expected = (f"expected {_bound_words(first.bound)} in each" if len(bounds) == 1
                    else "each within its own bound")
        labels = [_label(o) for o in flat]
        values = [float(o.value) for o in flat]
        if len(flat) > LISTED:
            parts = _over(flat, labels, values, first.metric, "")
        else:
            parts = ", ".join(f"{_measured(v, first.metric)} at {lab}"
                              for v, lab in zip(values, labels, strict=True))
        verdict = _verdict(labels, [o.ok for o in flat])
        text = _finish(first.claim, f"{_what(first, False)} {parts} ({expected}) — {verdict}.")
        out.append(Answer(text, tuple(_sentence(g) for g in run), tuple(flat)))
    return out


def expect_source(file: str | None, overrides: Any) -> str:
    """Where an [expect] table was read: the file, and any --set of the run."""
    sets = " ".join(f"--set {x}" for x in overrides or ())
    return f"{file}" + (f" with {sets}" if sets else "")


def edited_since(manifest: Manifest) -> str | None:
    """The experiment file a manifest names, if it now differs from the text its last run
    recorded (an [expect] edited since: `vsexp run` records it, computing nothing again)."""
    from pathlib import Path

    file = manifest.experiment_file
    try:
        edited = file is not None and Path(file).read_text(encoding="utf-8") != \
            manifest.experiment_text
    except (OSError, UnicodeError):  # moved or gone: the recorded table is all there is
        return None
    return file if edited else None
