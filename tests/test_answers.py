"""The page's answer summarises: a bound over many groups, or many bounds of one claim (a bound per
swept value), is one sentence with the range and the exceptions, its full list folded; long
tables show their top rows and fold the rest; descriptions reflow."""

from __future__ import annotations

import pandas as pd

from vsexp.config.expect import LISTED, Outcome, answers, sentences
from vsexp.report.blocks import MAX_ROWS, TOP_ROWS, folded_table, prose_html

CLAIM = "PBVS stops at the depth the wrong focal length implies"


def _bound(i: int, value: float, lo: float, hi: float) -> Outcome:
    """One `median.pose_err_t` bound of its own `where`, as ex4h lists one per focal length."""
    where = f"controller.type=pbvs, model.f={0.0064 + 0.0004 * i:g}"
    return Outcome(f"median.pose_err_t [where {where}]", "", value, f"in [{lo:g}, {hi:g}]",
                   lo <= value <= hi, CLAIM, "median.pose_err_t", "converged", i, where=where,
                   where_keys=("controller.type", "model.f"))


def test_consecutive_bounds_of_one_claim_become_one_sentence():
    outcomes = [_bound(i, v, v * 0.9, v * 1.1) for i, v in enumerate([0.25, 0.11, 0.05, 0.047,
                                                                      0.09, 0.17])]
    outcomes[3] = _bound(3, 0.06, 0.043, 0.052)  # one exception
    (one,) = answers(outcomes)
    assert one.sentence == (
        f"{CLAIM}: median final position error (m) over converged episodes from 0.05 at "
        "controller.type=pbvs, model.f=0.0072 to 0.25 at controller.type=pbvs, model.f=0.0064 "
        "over 6 groups (each within its own bound) — does not hold at controller.type=pbvs, "
        "model.f=0.0076.")
    assert list(one.details) == sentences(outcomes)  # each bound's own sentence, folded
    assert len(one.outcomes) == 6


def test_a_bound_over_many_equal_groups_says_so_once():
    outcomes = [Outcome("converged_fraction", f"initial.pose.yaw={y}", 1.0, ">= 0.99", True,
                        "Practically every start converges", "converged_fraction", None, 0,
                        by=("initial.pose.yaw",)) for y in range(24)]
    (one,) = answers(outcomes)
    assert one.sentence == ("Practically every start converges: converged fraction 1.00 in each "
                            "of the 24 groups of initial.pose.yaw (expected ≥ 0.99 in each "
                            "group) — holds in all 24.")
    assert len(one.details) == 24 and one.details[0].endswith("— holds")


def test_few_groups_are_named_one_by_one():
    outcomes = [Outcome("median_steps", f"g={k}", float(k), "<= 70", k <= 70, "", "median_steps",
                        None, 0, by=("g",)) for k in (40, 60, 80)]
    (one,) = answers(outcomes)
    assert LISTED >= 3 and one.details == ()
    assert one.sentence == ("Median steps 40 at g=40, 60 at g=60, 80 at g=80 (expected ≤ 70 in "
                            "each group) — does not hold at g=80.")


def test_many_failures_name_a_few_and_count_the_rest():
    outcomes = [Outcome("converged_fraction", f"g={k}", 0.1 * (k % 3), ">= 0.5", False, "",
                        "converged_fraction", None, 0, by=("g",)) for k in range(9)]
    outcomes[0] = Outcome("converged_fraction", "g=0", 0.9, ">= 0.5", True, "",
                          "converged_fraction", None, 0, by=("g",))
    (said,) = sentences(outcomes)
    assert said.endswith("— does not hold in 8 of 9 groups (at g=1, g=2, g=3, g=4 and 4 more).")


def test_a_long_table_shows_its_top_rows_and_folds_the_rest():
    df = pd.DataFrame({"k": range(MAX_ROWS + 50), "v": [0.5] * (MAX_ROWS + 50)})
    html = folded_table(df, left=("k",), more="vsexp show x")
    shown, folded = html.split("<details", 1)
    assert shown.count("<tr>") == TOP_ROWS + 1  # and its header
    assert folded.count("<tr>") == MAX_ROWS - TOP_ROWS + 1
    assert f"{MAX_ROWS + 50 - TOP_ROWS} more rows (of {MAX_ROWS + 50})" in folded
    assert "50 more rows are not on the page: vsexp show x" in folded
    assert "<details" not in folded_table(df.iloc[:TOP_ROWS])


def test_prose_reflows_keeping_paragraphs_and_items():
    text = ("One line\nbroken by hand.\n\nA second\nparagraph:\n- item one\n  continued\n"
            "* item two\n")
    assert prose_html(text) == (
        '<p class="desc">One line broken by hand.</p><p class="desc">A second paragraph:</p>'
        '<ul class="desc"><li>item one continued</li><li>item two</li></ul>')
    assert prose_html("a < b") == '<p class="desc">a &lt; b</p>'
