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

from vsexp.common.metrics import STATUSES
from vsexp.config.expect.checking import Outcome, check, metric_value, where_mask
from vsexp.config.expect.metrics import (
    AGGREGATES,
    BOUND_FIELDS,
    COMPARE_FIELDS,
    FRACTION,
    METRIC_COLUMNS,
    SHORTCUTS,
    is_metric,
    metric_problem,
)
from vsexp.config.expect.parse import apply_override, flatten_expect, from_resolved, parse_expect
from vsexp.config.expect.records import Check, Compare, Expect, where_text
from vsexp.config.expect.source import edited_since, expect_source
from vsexp.config.expect.words import (
    LISTED,
    Answer,
    answers,
    format_outcomes,
    metric_words,
    sentences,
)

__all__ = ["AGGREGATES", "BOUND_FIELDS", "COMPARE_FIELDS", "FRACTION", "LISTED", "METRIC_COLUMNS",
           "SHORTCUTS", "STATUSES", "Answer", "Check", "Compare", "Expect", "Outcome", "answers",
           "apply_override", "check", "edited_since", "expect_source", "flatten_expect",
           "format_outcomes", "from_resolved", "is_metric", "metric_problem", "metric_value",
           "metric_words", "parse_expect", "sentences", "where_mask", "where_text"]
