"""Outcomes in words: the lines `vsexp run` and `vsexp check` print (`format_outcomes`), and the
sentences and answers of the page (`sentences`, `answers`), the numbers from the runs."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from vsexp.common.metrics import BY_NAME
from vsexp.config.expect.checking import Outcome
from vsexp.config.expect.metrics import _PERCENTILE, FRACTION, SHORTCUTS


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
