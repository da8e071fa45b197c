"""Expectations: parsing forms, metrics, groups, comparisons and the printed numbers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from vsexp.common.errors import SpecError, VsexpError
from vsexp.config.expect import (
    METRIC_COLUMNS,
    STATUSES,
    Check,
    Expect,
    check,
    format_outcomes,
    is_metric,
    metric_value,
    sentences,
)
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import expand
from vsexp.run.batch import RUN_COLUMNS

SWEEP = """
[sweep.grid]
"controller.depth" = ["true", 1.0, 10.0]
"noise.sigma" = [0.0, 1.0]
[sweep]
repeats = 4
"""


def load(tmp_path: Path, text: str, name: str = "e.toml", overrides: tuple[str, ...] = ()):
    p = tmp_path / name
    p.write_text(text)
    return load_experiment(p, overrides)


def runs_for(exp, steps: dict, status: str = "converged") -> pd.DataFrame:
    """A runs table over the experiment's episodes: steps by depth, all with one status."""
    t = expand(exp)
    t["status"] = status
    t["steps"] = t["controller.depth"].map(steps).astype(int)
    t["retreat"] = np.where(t["controller.depth"] == "10.0", 0.3, 0.0)
    t["final_enorm"] = 0.1
    return t


def test_columns_and_statuses_match_the_engine() -> None:
    from vsexp.control.engine import STATUSES as ENGINE

    assert RUN_COLUMNS[1:] == METRIC_COLUMNS
    assert (*ENGINE[1:], "error") == STATUSES


def test_metric_names() -> None:
    for ok in ("converged_fraction", "median_steps", "count", "fraction_status.left_image",
               "max.retreat", "median.final_enorm", "p90.steps", "p5.pose_err_t", "std.steps"):
        assert is_metric(ok), ok
    for bad in ("converged", "p101.steps", "median.stepz", "fraction_status.lost", "avg.steps"):
        assert not is_metric(bad), bad


def test_quoted_and_nested_forms_agree(tmp_path: Path) -> None:
    a = load(tmp_path, '[expect]\n"max.retreat" = { min = 0.1 }\n'
             '"fraction_status.left_image" = { max = 0 }\n', "a.toml")
    b = load(tmp_path, "[expect]\nmax.retreat = { min = 0.1 }\n"
             "[expect.fraction_status]\nleft_image = { max = 0 }\n", "b.toml")
    assert a.expect == b.expect
    assert a.expect.checks == (Check("max.retreat", min=0.1),
                               Check("fraction_status.left_image", max=0.0))


def test_bounds_are_inclusive(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + """
[expect]
converged_fraction = { min = 1.0 }
median_steps = { max = 60 }
count = { min = 24, max = 24 }
""")
    runs = runs_for(exp, {"true": 40, "1.0": 60, "10.0": 80})
    out = check(exp.expect, runs)
    assert [(o.name, o.value, o.ok) for o in out] == [
        ("converged_fraction", 1.0, True), ("median_steps", 60.0, True), ("count", 24.0, True)]
    assert out[0].bound == ">= 1" and out[1].bound == "<= 60" and out[2].bound == "in [24, 24]"
    runs.loc[runs.index[0], "status"] = "max_iter"
    out = check(exp.expect, runs)
    assert not out[0].ok and out[0].value == pytest.approx(23 / 24)


def test_by_holds_in_every_group(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + """
[expect]
median_steps = { max = 70, by = "controller.depth" }
"max.retreat" = { min = 0.2, by = ["controller.depth", "noise.sigma"] }
""")
    out = check(exp.expect, runs_for(exp, {"true": 40, "1.0": 60, "10.0": 80}))
    steps = {o.group: (o.value, o.ok) for o in out if o.name == "median_steps"}
    assert steps == {"controller.depth=true": (40.0, True), "controller.depth=1": (60.0, True),
                     "controller.depth=10": (80.0, False)}
    retreat = [o for o in out if o.name == "max.retreat"]
    assert len(retreat) == 6
    assert {o.group for o in retreat if o.ok} == {"controller.depth=10,noise.sigma=0",
                                                  "controller.depth=10,noise.sigma=1"}


def test_status_filter_and_fraction_status(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + """
[expect]
"median.steps" = { max = 50, status = "converged" }
"fraction_status.left_image" = { min = 0.25, max = 0.25 }
""")
    runs = runs_for(exp, {"true": 40, "1.0": 40, "10.0": 40})
    lost = runs["noise.sigma"] == 1.0
    lost &= runs["episode_id"].str.contains("rep=0|rep=1")
    runs.loc[lost, "status"] = "left_image"
    runs.loc[lost, "steps"] = 200  # ignored: not converged
    out = check(exp.expect, runs)
    assert out[0].name == "median.steps [status=converged]" and out[0].ok
    assert out[0].value == 40.0
    assert out[1].value == pytest.approx(0.25) and out[1].ok


def test_compare_increasing_and_decreasing(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + """
[[expect.compare]]
by = "controller.depth"
metric = "median_steps"
increasing = ["true", 1.0]
[[expect.compare]]
by = "controller.depth"
metric = "median_steps"
decreasing = [10.0, 1.0, "true"]
[[expect.compare]]
by = "noise.sigma"
metric = "max.retreat"
order = [0, 1]
""")
    assert [c.increasing for c in exp.expect.compares] == [True, False, True]
    out = check(exp.expect, runs_for(exp, {"true": 40, "1.0": 60, "10.0": 80}))
    assert out[0].value == (40.0, 60.0) and out[0].ok and out[0].group == "true < 1"
    assert out[1].value == (80.0, 60.0, 40.0) and out[1].ok and out[1].group == "10 > 1 > true"
    assert not out[2].ok  # retreat is the same for both noise levels: not strictly increasing
    out = check(exp.expect, runs_for(exp, {"true": 60, "1.0": 60, "10.0": 80}))
    assert not out[0].ok  # equal is not strictly less
    assert out[1].ok is False


def test_compare_matches_numeric_columns_and_linspace_values(tmp_path: Path) -> None:
    exp = load(tmp_path, """
[sweep.grid]
"noise.sigma" = { linspace = [0, 0.3, 4] }
[[expect.compare]]
by = "noise.sigma"
metric = "median.final_enorm"
increasing = [0.0, 0.1, 0.2, 0.3]
""")
    t = expand(exp)
    t["status"] = "converged"
    t["final_enorm"] = t["noise.sigma"] * 2
    (o,) = check(exp.expect, t)
    assert o.ok and o.value == pytest.approx((0.0, 0.2, 0.4, 0.6))


def test_empty_group_is_nan_and_fails(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + '[expect]\n"median.steps" = { max = 100, status = "diverged" }\n')
    (o,) = check(exp.expect, runs_for(exp, {"true": 1, "1.0": 1, "10.0": 1}))
    assert math.isnan(o.value) and not o.ok
    assert "nan" in format_outcomes([o])


def test_missing_column_is_a_clean_error() -> None:
    with pytest.raises(VsexpError, match="max_jcond"):
        check(Expect(checks=(Check("max.max_jcond", max=1e6),)),
              pd.DataFrame({"status": ["converged"]}))


def test_metric_value_aggregates() -> None:
    runs = pd.DataFrame({"status": ["converged"] * 10, "steps": np.arange(1, 11)})
    assert metric_value("median_steps", runs) == 5.5
    assert metric_value("p90.steps", runs) == pytest.approx(9.1)
    assert metric_value("mean.steps", runs) == 5.5
    assert metric_value("min.steps", runs) == 1 and metric_value("max.steps", runs) == 10
    assert metric_value("count", runs.iloc[:0]) == 0
    assert math.isnan(metric_value("converged_fraction", runs.iloc[:0]))


def test_format_outcomes_prints_numbers(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + """
[expect]
converged_fraction = { min = 0.99 }
median_steps = { max = 50, by = "controller.depth" }
[[expect.compare]]
by = "controller.depth"
metric = "median_steps"
increasing = ["true", 1.0]
""")
    text = format_outcomes(check(exp.expect, runs_for(exp, {"true": 40, "1.0": 60, "10.0": 80})))
    lines = text.splitlines()
    assert lines[0] == "ok    converged_fraction = 1  (expected >= 0.99)"
    assert "FAIL  median_steps [controller.depth=1] = 60  (expected <= 50)" in lines
    assert "ok    median_steps along controller.depth [true < 1] = (40, 60)  (expected " \
           "increasing)" in lines
    assert lines[-1] == "3 of 5 expectations hold, 2 failed"


def test_expect_overrides(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + "[expect]\nmedian_steps = { max = 50 }\n",
               overrides=("expect.median_steps.max=90", "expect.p90.steps={max = 120}",
                          "expect.median_steps.by=controller.depth"))
    checks = {c.name: c for c in exp.expect.checks}
    assert checks["median_steps"] == Check("median_steps", max=90.0, by=("controller.depth",))
    assert checks["p90.steps"].max == 120.0
    assert len(exp.expect) == 2


CLAIMS = SWEEP + """
[expect]
converged_fraction = { min = 0.99, claim = "IBVS converges whatever the depth" }
median_steps = { max = 70, by = "controller.depth", claim = "a wrong depth slows it down" }
"max.retreat" = { max = 0.5, status = "converged" }
[[expect.compare]]
by = "controller.depth"
metric = "median_steps"
increasing = ["true", 1.0, 10.0]
claim = "the further the depth is from the truth, the slower"
"""


def test_claims_are_kept_in_the_resolved_expect(tmp_path: Path) -> None:
    exp = load(tmp_path, CLAIMS)
    checks = exp.resolved()["expect"]["checks"]
    assert [c["claim"] for c in checks] == ["IBVS converges whatever the depth",
                                            "a wrong depth slows it down", ""]
    assert exp.resolved()["expect"]["compare"][0]["claim"] == \
        "the further the depth is from the truth, the slower"
    plain = load(tmp_path, CLAIMS.replace(', claim = "IBVS converges whatever the depth"', ""),
                 "plain.toml")
    assert plain.spec_hash == exp.spec_hash  # a claim is prose: no rerun when it is edited


def test_claim_overrides(tmp_path: Path) -> None:
    exp = load(tmp_path, CLAIMS, overrides=("expect.converged_fraction.claim=it always converges",))
    assert exp.expect.checks[0].claim == "it always converges"


@pytest.mark.parametrize("claim", ["converges in 2 steps", "error below 0.5 px",
                                   "about 1e-3 rad", "steps grow as 1/λ", "10⁴ starts"])
def test_a_claim_with_a_number_is_refused(tmp_path: Path, claim: str) -> None:
    for text in (SWEEP + f'[expect]\nconverged_fraction = {{ min = 0.9, claim = "{claim}" }}\n',
                 SWEEP + '[[expect.compare]]\nby = "controller.depth"\nmetric = "median_steps"\n'
                 f'increasing = ["true", 1.0]\nclaim = "{claim}"\n'):
        with pytest.raises(SpecError, match="must not hard-code a result") as e:
            load(tmp_path, text)
        assert e.value.key.endswith(".claim")


@pytest.mark.parametrize("claim", ["", "   ", 3, ["a"]])
def test_a_claim_must_be_words(tmp_path: Path, claim) -> None:
    text = SWEEP + "[expect]\nconverged_fraction = { min = 0.9, claim = %s }\n" % (
        f'"{claim}"' if isinstance(claim, str) else claim)
    with pytest.raises(SpecError, match="expected a sentence in words"):
        load(tmp_path, text)


def test_sentences_state_claim_values_bound_and_verdict(tmp_path: Path) -> None:
    exp = load(tmp_path, CLAIMS)
    runs = runs_for(exp, {"true": 40, "1.0": 60, "10.0": 80})
    runs.loc[runs.index[0], "status"] = "max_iter"
    said = sentences(check(exp.expect, runs))
    assert said == [
        "IBVS converges whatever the depth: converged fraction 0.96 (expected ≥ 0.99) — "
        "does not hold.",
        "A wrong depth slows it down: median steps 60 at controller.depth=1, 80 at "
        "controller.depth=10, 40 at controller.depth=true (expected ≤ 70 in each group) — does "
        "not hold at controller.depth=10.",
        "Largest camera retreat (m) over converged episodes 0.3 (expected ≤ 0.5) — holds.",
        "The further the depth is from the truth, the slower: median steps 40 at "
        "controller.depth=true, 60 at controller.depth=1, 80 at controller.depth=10 (expected "
        "increasing in that order) — holds.",
    ]


def test_sentences_follow_the_stored_numbers(tmp_path: Path) -> None:
    """The same expectations over other results say other numbers and another verdict."""
    exp = load(tmp_path, CLAIMS)
    said = sentences(check(exp.expect, runs_for(exp, {"true": 30, "1.0": 20, "10.0": 25})))
    assert said[0].endswith("converged fraction 1.00 (expected ≥ 0.99) — holds.")
    assert "median steps 20 at controller.depth=1, 25 at controller.depth=10, 30 at " \
           "controller.depth=true (expected ≤ 70 in each group) — holds." in said[1]
    assert said[3].endswith("(expected increasing in that order) — does not hold.")


def test_sentence_for_an_empty_group_and_percentiles(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + '[expect]\n"p90.steps" = { max = 100, status = "diverged" }\n'
               '"fraction_status.left_image" = { max = 0 }\n"mean.final_enorm" = { max = 1 }\n')
    said = sentences(check(exp.expect, runs_for(exp, {"true": 1, "1.0": 1, "10.0": 1})))
    assert said[0] == ("90th percentile of steps over diverged episodes undefined (no episodes) "
                       "(expected ≤ 100) — does not hold.")
    assert said[1] == "Fraction ending left_image 0.00 (expected ≤ 0) — holds."
    assert said[2] == "Mean final feature-error norm 0.1 (expected ≤ 1) — holds."


def test_where_restricts_and_a_list_bounds_one_metric_twice(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + """
[expect]
median_steps = [
    { max = 45, where = { "controller.depth" = "true" }, claim = "the true depth is quickest" },
    { min = 60, where = { "controller.depth" = [1.0, 10.0] }, by = "noise.sigma" },
]
[[expect.compare]]
by = "controller.depth"
metric = "median_steps"
increasing = [1.0, 10.0]
where = { noise = { sigma = 1.0 } }
""")
    a, b = exp.expect.checks
    assert a.where == (("controller.depth", ("true",)),)
    assert b.where == (("controller.depth", (1.0, 10.0)),) and b.by == ("noise.sigma",)
    assert exp.expect.compares[0].where == (("noise.sigma", (1.0,)),)
    assert exp.resolved()["expect"]["checks"][1]["where"] == {"controller.depth": [1.0, 10.0]}
    runs = runs_for(exp, {"true": 40, "1.0": 60, "10.0": 80})
    runs.loc[(runs["noise.sigma"] == 0.0) & (runs["controller.depth"] != "true"), "steps"] = 50
    out = check(exp.expect, runs)
    assert [(o.group, o.value, o.ok) for o in out[:3]] == [
        ("", 40.0, True), ("noise.sigma=0", 50.0, False), ("noise.sigma=1", 70.0, True)]
    assert out[0].name == "median_steps [where controller.depth=true]"
    assert out[3].value == (60.0, 80.0) and out[3].ok
    said = sentences(out)
    assert said[0] == ("The true depth is quickest: median steps 40 at controller.depth=true "
                       "(expected ≤ 45) — holds.")
    assert said[1] == ("Median steps (controller.depth=1 or 10) 50 at noise.sigma=0, 70 at "
                       "noise.sigma=1 (expected ≥ 60 in each group) — does not hold at "
                       "noise.sigma=0.")
    assert said[2].startswith("Median steps (noise.sigma=1) 60 at controller.depth=1, 80 at ")


@pytest.mark.parametrize("where, message", [
    ('{ "controller.depth" = 3.0 }', "not among the swept values of controller.depth"),
    ('{ "controller.gain" = 0.1 }', "is not a swept key"),
    ("[1]", "expected a table of swept keys"),
    ('{ "controller.depth" = [] }', "expected a value or a list of values"),
])
def test_where_names_swept_values(tmp_path: Path, where: str, message: str) -> None:
    with pytest.raises(SpecError, match=message) as e:
        load(tmp_path, SWEEP + f"[expect]\nmedian_steps = {{ max = 1, where = {where} }}\n")
    assert e.value.key.startswith("expect.median_steps.where")


def test_sentence_leaves_out_a_where_its_groups_already_name(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + """
[expect]
"max.steps" = { max = 70, where = { "controller.depth" = ["true", 1.0] }, by = "controller.depth" }
""")
    (said,) = sentences(check(exp.expect, runs_for(exp, {"true": 40, "1.0": 60, "10.0": 80})))
    assert said == ("Most steps 60 at controller.depth=1, 40 at controller.depth=true (expected "
                    "≤ 70 in each group) — holds.")


def test_groups_over_no_episodes_still_give_a_failing_outcome(tmp_path: Path) -> None:
    exp = load(tmp_path, SWEEP + '[expect]\nmedian_steps = { max = 9, by = "noise.sigma", '
               'where = { "controller.depth" = 10.0 } }\n')
    runs = runs_for(exp, {"true": 1, "1.0": 1, "10.0": 1})
    (o,) = check(exp.expect, runs[runs["controller.depth"] != "10.0"])
    assert math.isnan(o.value) and not o.ok
    assert sentences([o]) == ["Median steps undefined (no episodes) at controller.depth=10 "
                              "(expected ≤ 9) — does not hold."]


def test_sentence_for_an_infinite_metric(tmp_path: Path) -> None:
    # a singular Jacobian's condition number is inf: the sentence says so (int(inf) raised)
    exp = load(tmp_path, SWEEP + '[expect]\n"max.max_jcond" = { max = 1e6 }\n')
    runs = runs_for(exp, {"true": 1, "1.0": 1, "10.0": 1})
    runs["max_jcond"] = np.where(runs["controller.depth"] == "10.0", np.inf, 10.0)
    (said,) = sentences(check(exp.expect, runs))
    assert said == ("Largest Jacobian condition number inf (expected ≤ 1e+06) — does not hold.")


def test_an_empty_list_of_bounds_is_refused(tmp_path: Path) -> None:
    # `converged_fraction = []` expected nothing, and so could never fail
    with pytest.raises(SpecError, match="empty list") as e:
        load(tmp_path, SWEEP + "[expect]\nconverged_fraction = []\n")
    assert e.value.key == "expect.converged_fraction"


def test_fraction_above_a_threshold(tmp_path: Path) -> None:
    """fraction.<column> counts the rows whose column exceeds `above`: the share of converged
    episodes at a wrong pose, stated directly rather than bracketed by percentiles."""
    exp = load(tmp_path, SWEEP + """
[expect.fraction.retreat]
above = 0.2
min = 0.3
max = 0.4
status = "converged"
claim = "a third of the episodes retreat"
[[expect.compare]]
by = "controller.depth"
metric = "fraction.retreat"
above = 0.2
increasing = [1.0, 10.0]
""")
    runs = runs_for(exp, {"true": 40, "1.0": 60, "10.0": 80})  # retreat 0.3 at depth 10 only
    runs.loc[runs.index[0], "status"] = "max_iter"  # one depth-true episode not converged
    (bound, compare) = check(exp.expect, runs)
    assert bound.value == pytest.approx(8 / 23) and bound.ok
    assert bound.name == "fraction.retreat>0.2 [status=converged]"
    assert compare.value == (0.0, 1.0) and compare.ok
    said = sentences([bound, compare])
    assert said[0] == ("A third of the episodes retreat: fraction with camera retreat "
                       "(m) above 0.2 over converged episodes 0.35 (expected in [0.3, 0.4]) — "
                       "holds.")
    runs["retreat"] = 0.0
    assert not check(exp.expect, runs)[0].ok  # other numbers, another verdict
    assert exp.expect.resolved()["checks"][0]["above"] == 0.2
    assert metric_value("fraction.retreat", pd.DataFrame({"retreat": [0.1, np.nan, 0.5]}),
                        above=0.2) == pytest.approx(1 / 3)  # NaN is not above


@pytest.mark.parametrize("table, message", [
    ('"fraction.retreat" = { min = 0.3 }', "expect.fraction.retreat.above: missing"),
    ('"median.retreat" = { above = 0.2, min = 0.3 }', "only a fraction metric takes"),
    ('"fraction.retreat" = { above = "x", min = 0.3 }', "expected a number"),
    ('"fraction.retrat" = { above = 0.2, min = 0.3 }', "did you mean 'retreat'"),
])
def test_a_fraction_needs_a_numeric_threshold(tmp_path: Path, table: str, message: str) -> None:
    with pytest.raises(SpecError, match=message):
        load(tmp_path, SWEEP + "[expect]\n" + table + "\n")


def test_where_values_compare_as_the_report_compares_them(tmp_path: Path) -> None:
    """`where` names a swept value as `values.same_value` does, the one equality the report's
    `Experiment.episode` uses too: 3.0 names an integer axis's 3 (an analysis's axes hold the
    numbers as computed), a gain vector matches within round-off, a string only itself."""
    study = load(tmp_path, '[analysis]\ntype = "pinv_identity"\nconfigurations = 2\n[expect]\n'
                 '"max.rank_j" = { max = 12, where = { n_points = 3.0 } }\n', "a.toml")
    (c,) = study.expect.checks
    assert c.where == (("n_points", (3,)),) and type(c.where[0][1][0]) is int
    runs = pd.DataFrame({"n_points": [3, 3, 4], "rank_j": [6, 6, 8]})
    (out,) = check(study.expect, runs)
    assert out.value == 6.0 and out.ok
    exp = load(tmp_path, '[sweep.grid]\n"controller.gain" = [[0.1, 0.1, 0.1, 0.1, 0.1, 0.1], '
               '0.2]\n"controller.depth" = ["true", 1.0]\n[expect]\nmedian_steps = { max = 9, '
               'where = { "controller.gain" = [[0.1, 0.1, 0.1, 0.1, 0.1, 0.10000000000001]] } }\n'
               '"max.steps" = { max = 9, where = { "controller.depth" = 1 } }\n')
    a, b = exp.expect.checks
    assert a.where == (("controller.gain", ([0.1] * 6,)),)
    assert b.where == (("controller.depth", (1.0,)),)
    with pytest.raises(SpecError, match=r"not among the swept values of controller\.depth"):
        load(tmp_path, SWEEP + '[expect]\nmedian_steps = { max = 1, where = { '
             '"controller.depth" = "estimate" } }\n')
