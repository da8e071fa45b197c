"""Every value a setting can take goes from a sweep through the manifest and back: `vsexp run`,
`vsexp check`, the page's re-check and `vsexp plot --where` find the same groups.

The manifest is strict JSON, so it holds a swept `inf` as the text "inf"; a re-check that did
not decode it found no episode at controller.vmax=inf (issue: `check` said 5 of 10 where `run`
said 10 of 10).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from runner_helpers import cli_env

from vsexp.common.values import plain

# one zip axis (4 values each) crossed with a pose part (2 values): 8 episodes, one per cell
ZIP = {
    "controller.vmax": [math.inf, 1e300, 5e-324, 0.5],  # inf, huge and tiny floats
    "camera.u0": [-0.0, 1e-300, 512.0, 1e6],  # negative zero
    "initial.pose": ["SE3(1,1,-3)*SE3.Rz(0.6)", "SE3(0,0,-2)",  # pose texts
                     "SE3(0.1,0,-2)*SE3.RPY(0.1,0.2,0.3)", "SE3(0,0.1,-2)"],
    "controller.gain": [[0.1, 0.2, 0.3, 0.4, 0.5, 0.6], 0.3, 0.5, [1.0] * 6],  # lists
    "controller.depth": ["true", 2.0, [1.0, 2.0, 3.0, 4.0], 1e-300],
}
GRID = {"target.pose.x": [0.0, 0.05]}  # a pose part, 0 included
CLAIM = "Unicode survives: é π ✓ 中文"


def _toml(v: object) -> str:
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return json.dumps(v, ensure_ascii=False)


def _where(key: str, v: object) -> str:
    return "{ " + json.dumps(key) + " = " + _toml([v] if isinstance(v, list) else v) + " }"


def _experiment() -> str:
    bounds = []
    for axis, n in ((ZIP, len(GRID["target.pose.x"])), (GRID, len(next(iter(ZIP.values()))))):
        for key, values in axis.items():
            for v in values:
                bounds.append(f"  {{ min = {n}, max = {n}, where = {_where(key, v)}, "
                              f"claim = {json.dumps(CLAIM, ensure_ascii=False)} }},")
    by = json.dumps([*ZIP, *GRID])
    bounds.append(f"  {{ min = 1, max = 1, by = {by} }},")
    lines = ['name = "rt_values"', 'description = "round trip: é π ✓"', "seed = 3", "",
             "[controller]", 'type = "ibvs"', "niter = 3", "", "[sweep.grid]"]
    lines += [f'"{k}" = {_toml(v)}' for k, v in GRID.items()]
    lines += ["", "[sweep.zip]"] + [f'"{k}" = {_toml(v)}' for k, v in ZIP.items()]
    lines += ["", "[expect]", "count = [", *bounds, "]", "", "[[expect.compare]]",
              'by = "controller.vmax"', 'metric = "count"', "increasing = [0.5, inf]", ""]
    return "\n".join(lines)


def _cli(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vsexp.cli", *map(str, args)], env=cli_env(),
                          capture_output=True, text=True, timeout=600)


def _verdicts(out: str) -> list[str]:
    return [line for line in out.splitlines() if line.startswith(("ok  ", "FAIL"))]


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rt")
    (tmp / "rt.toml").write_text(_experiment(), encoding="utf-8")
    run = _cli("run", tmp / "rt.toml", "--results", tmp / "res", "--quiet")
    return tmp / "res", run


def test_run_and_check_find_the_same_groups(stored):
    results, run = stored
    check = _cli("check", "rt_values", "--results", results)
    ran, checked = _verdicts(run.stdout), _verdicts(check.stdout)
    # every value's `where` finds its episodes; the comparison of counts 2 < 2 fails on purpose
    # (it fails in `run` too, as long as inf is found: with inf lost it would read nan)
    assert len(ran) == sum(map(len, ZIP.values())) + 2 + 8 + 1
    assert [v for v in ran if v.startswith("FAIL")] == [
        "FAIL  count along controller.vmax [0.5 < inf] = (2, 2)  (expected increasing)"]
    assert checked == ran
    assert run.returncode == check.returncode == 1


def test_the_page_rechecks_the_same_groups(stored):
    from vsexp.config import expect as ex
    from vsexp.report import answer, data, page

    results, run = stored
    exp = data.load("rt_values", results)
    outcomes = ex.check(page.stored_expect(exp.manifest), exp.runs)
    lines = [ex.format_outcomes([o]).splitlines()[0] for o in outcomes]
    assert lines == _verdicts(run.stdout)
    on_page = answer.expectations(exp.manifest, exp.runs)
    assert (on_page.held, on_page.total) == (len(outcomes) - 1, len(outcomes))
    assert "count along controller.vmax [0.5 &lt; inf] = (2, 2)" in on_page.html


def _sql(v: object) -> str:
    if isinstance(v, float):
        return f"CAST('{v!r}' AS DOUBLE)"
    return "'" + str(v).replace("'", "''") + "'"


def test_plot_where_selects_the_same_episodes(stored):
    from vsexp.config.keys import canonical
    from vsexp.report import data
    from vsexp.report.frame import is_numeric, plot_frame, select

    results, _ = stored
    exp = data.load("rt_values", results)
    frame = plot_frame(exp.runs, exp.manifest)
    for key, values in {**ZIP, **GRID}.items():
        for v in values:
            cell = canonical(key, v)  # as the runs table stores it: text columns hold JSON
            if is_numeric(frame, key):
                cell = float(cell)
            elif not isinstance(cell, str):
                cell = json.dumps(plain(cell))
            got = select(frame, f'"{key}" = {_sql(cell)}')
            assert len(got) == (2 if key in ZIP else 4), (key, v)
    out = tmp = results.parent / "inf.png"
    r = _cli("plot", "rt_values", "--x", "camera.u0", "--y", "steps", "--where",
             "\"controller.vmax\" = CAST('inf' AS DOUBLE)", "--out", out, "--results", results)
    assert r.returncode == 0, r.stderr
    assert tmp.stat().st_size > 0


@pytest.mark.parametrize("value", ["-inf", "nan"])
def test_a_value_no_setting_takes_is_one_line(stored, value):
    results, _ = stored
    r = _cli("plan", stored[0].parent / "rt.toml", "--set", f"controller.vmax={value}",
             "--results", results)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "controller.vmax" in r.stderr
