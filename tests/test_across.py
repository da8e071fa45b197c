"""`across`: an expectation checked again under each variation of a design choice, through the
real command line, runner and store (tiny sweeps: a few episodes per variation, run in-process).

One study declares claims that hold everywhere, reverse along the gain, hold only at the study's
own gain, and cannot be judged at a gain where no episode converges; every scope sentence is
checked against the numbers stored for the variation it names.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner
from faults import MESSAGE, faulty

from vsexp.cli import main
from vsexp.config.expect import check, scope_sentence
from vsexp.config.spec import load_experiment
from vsexp.run import across, runner
from vsexp.store.store import Store, list_experiments

START = '{ perturb = "SE3(0.2,0.1,-1)*SE3.Rz(0.3)", translation = 0.05, rotation = 0.05 }'
WHERE = 'where = { "noise.sigma" = 0.0 }'
ALL = ('across = { "controller.niter" = [150, 400], "sweep.random.initial.pose.rotation" = '
       "[0.02] }")
FAST = 'across = { "controller.gain" = [2.5] }'
STUDY = f"""
name = "t_across"
description = "A tiny study for the across tests."
seed = 1

[controller]
type = "ibvs"
gain = 0.1
niter = 200
eterm = 1.0

[sweep.grid]
"noise.sigma" = [0.0, 0.5]

[sweep.random]
count = 3
"initial.pose" = {START}

[expect]
converged_fraction = [
    {{ min = 0.99, {WHERE}, claim = "every start converges", {ALL} }},
    {{ min = 0.99, {WHERE}, across = {{ "controller.gain" = [0.02, 0.3, 2.5] }} }},
    {{ min = 0.99, {WHERE}, across = {{ "controller.gain" = [0.02, 2.5] }} }},
    {{ min = 0.99, {WHERE}, across = {{ "controller.gain" = [0.3, 2.5] }} }},
]
"median.steps" = {{ max = 200, status = "converged", {WHERE}, {FAST} }}

[[expect.compare]]
by = "noise.sigma"
metric = "median_steps"
increasing = [0.0, 0.5]
across = {{ "controller.gain" = [0.3] }}
"""
PLAIN = f"""
name = "t_plain"
seed = 1
[controller]
type = "ibvs"
gain = 0.1
niter = 200
[sweep.random]
count = 2
"initial.pose" = {START}
[expect]
converged_fraction = {{ min = 0.99 }}
"""


def _invoke(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def _verdicts(output: str) -> list[str]:
    """The verdict lines `run` and `check` print, after their header line."""
    lines = output.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("expectations of "))
    end = next(i for i in range(start, len(lines)) if " expectations hold" in lines[i])
    return lines[start + 1:end + 1]


def _scopes(output: str) -> list[str]:
    return [line.strip().removeprefix("scope: ") for line in _verdicts(output)
            if line.strip().startswith("scope: ")]


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> tuple[Path, Path, str]:
    root = tmp_path_factory.mktemp("across")
    path, results = root / "study.toml", root / "results"
    path.write_text(STUDY)
    r = _invoke("run", path, "--results", results, "-q")
    assert r.exit_code == 0, r.output
    return path, results, r.output


def _name(value: float, key: str = "controller.gain", where: bool = True) -> str:
    restriction = (("noise.sigma", (0.0,)),) if where else (("noise.sigma", (0.0, 0.5)),)
    return across.ac.Variation(key, value, restriction).name("t_across")


def _converged(results: Path, name: str) -> float:
    runs = Store(results, name).load_runs()
    return float((runs["status"] == "converged").mean())


def test_a_claim_that_holds_everywhere(study):
    _, results, output = study
    scopes = _scopes(output)
    assert scopes[0] == ("holds across every value tried of controller.niter (150, 400 and the "
                         "study's own 200)")
    assert scopes[1] == ("holds across every value tried of sweep.random.initial.pose.rotation "
                         "(0.02 and the study's own 0.05)")
    for value, key in ((150, "controller.niter"), (400, "controller.niter"),
                       (0.02, "sweep.random.initial.pose.rotation")):
        assert _converged(results, _name(value, key)) == 1.0
    spread = json.loads((results / _name(0.02, "sweep.random.initial.pose.rotation")
                         / "manifest.json").read_text())
    assert spread["resolved"]["sweep"]["random"]["initial.pose"]["rotation"] == 0.02


def test_a_claim_that_reverses_names_where(study):
    _, results, output = study
    fractions = {g: _converged(results, _name(g)) for g in (0.02, 0.3, 2.5)}
    assert fractions[0.3] == 1.0 and fractions[0.02] < 0.99 and fractions[2.5] < 0.99
    low, high = f"{fractions[0.02]:.2f}", f"{fractions[2.5]:.2f}"
    scopes = _scopes(output)
    assert scopes[2] == (f"holds for controller.gain from 0.1 to 0.3; at 0.02 and 2.5 it does "
                         f"not (converged fraction {low} and {high} respectively, expected ≥ "
                         "0.99)")
    assert scopes[3] == (f"holds only at the study's own setting (controller.gain = 0.1); at "
                         f"0.02 and 2.5 it does not (converged fraction {low} and {high} "
                         "respectively, expected ≥ 0.99)")
    assert scopes[4] == (f"holds for controller.gain up to 0.3; at 2.5 it does not (converged "
                         f"fraction {high}, expected ≥ 0.99)")
    # the comparison reads both noise levels: its variation is one of its own
    assert scopes[6] == ("holds across every value tried of controller.gain (0.3 and the "
                         "study's own 0.1)")
    assert (results / _name(0.3, where=False)).is_dir()


def test_expectations_naming_one_variation_share_it(study):
    _, results, output = study
    names = [n for n, m in list_experiments(results) if across.ac.is_variation(m)]
    # niter 150, 400, rotation 0.02, gain 0.02, 0.3, 2.5 (five expectations), and gain 0.3 over
    # both noise levels for the comparison
    assert len(names) == 7 == len(set(names))
    assert "7 variations (across)" in output


def test_a_variation_where_no_episode_qualifies_cannot_be_judged(study):
    _, results, output = study
    statuses = set(Store(results, _name(2.5)).load_runs()["status"])
    assert "converged" not in statuses
    assert _scopes(output)[5] == ("holds at the study's own setting (controller.gain = 0.1); "
                                  "could not be judged at controller.gain = 2.5: no episode "
                                  "qualifies (the metric is undefined)")


def test_a_variation_whose_worker_fails_is_reported_and_check_reruns_it(tmp_path):
    path, results = tmp_path / "study.toml", tmp_path / "results"
    path.write_text(STUDY.replace('"t_across"', '"t_fault"'))
    r = _invoke("run", path, "--results", results, "-q")
    assert r.exit_code == 0, r.output
    exp = load_experiment(path)
    broken = across.ac.Variation("controller.gain", 0.3, (("noise.sigma", (0.0,)),)).name(
        "t_fault")
    Store(results, broken).clear()  # stored by the run above: run it again, failing

    def run_one(variation):
        worker = faulty(raise_={"000-00000"}) if variation.name == broken else runner.execute_chunk
        return runner.run(variation, results, workers=None, worker=worker)

    problems = across.run_all(exp, results, run_one)
    assert problems == {}  # it ran: its chunk ended in error, stored as such
    outcomes = check(exp.expect, Store(results, "t_fault").load_runs())
    scopes = across.judge(exp.expect, outcomes, "t_fault", exp.resolved(), results)
    text = scope_sentence(scopes[2])
    assert "could not be judged at controller.gain = 0.3: 3 of 3 episodes ended in error" in text
    assert MESSAGE in text
    # the others were judged all the same
    assert "at 0.02 and 2.5 it does not" in text
    r = _invoke("check", "t_fault", "--results", results)
    assert r.exit_code == 0, r.output
    assert f"{broken}: controller.gain = 0.3\n    resuming: 0 of 1 chunks stored, running 1 " \
        "(3 episodes, 1 that failed before)" in r.output  # the failed chunk ran again
    assert _scopes(r.output)[2].startswith("holds for controller.gain from 0.1 to 0.3; ")


def test_a_second_check_runs_nothing_new(study):
    _, results, _ = study
    first = _invoke("check", "t_across", "--results", results)
    assert first.exit_code == 0, first.output
    sessions = {n: len(m.sessions or []) for n, m in list_experiments(results)}
    again = _invoke("check", "t_across", "--results", results)
    assert again.exit_code == 0, again.output
    assert not re.search(r"\d+ episodes? run", again.output)
    assert again.output.count(": stored, complete") == 7
    assert {n: len(m.sessions or []) for n, m in list_experiments(results)} == sessions


def test_run_and_check_print_the_same_verdicts(study):
    path, results, output = study
    checked = _invoke("check", "t_across", "--results", results)
    assert _verdicts(checked.output) == _verdicts(output)
    rerun = _invoke("run", path, "--results", results, "-q")
    assert _verdicts(rerun.output) == _verdicts(output)
    assert _verdicts(output)[-1] == ("6 of 6 expectations hold (at the study's own settings; a "
                                     "scope says where a claim holds beyond them, and is not "
                                     "counted)")


@pytest.mark.parametrize(("field", "culprit", "said"), [
    ('"initial.pose" = ["SE3(0,0,-1)"]', "initial.pose", "is swept by the experiment"),
    ('"controller.gain" = [-1]', "controller.gain", "value 0: got -1; expected a gain > 0"),
    ('"controller.gian" = [1]', "controller.gian", "unknown key (did you mean 'controller.gain'"),
    ('"sweep.random.initial.pose.rotation" = [9]', "sweep.random.initial.pose.rotation",
     "value 0: rotation = 9; expected a number in [0, 6.28319] (rad)"),
    ('"controller.mu" = [0.1]', "controller.mu", "used by controller.law = 'lm'"),
    ('"controller.niter" = []', "controller.niter", "expected a non-empty list"),
])
def test_a_bad_across_is_refused_in_one_line(tmp_path, field, culprit, said):
    path, results = tmp_path / "bad.toml", tmp_path / "results"
    path.write_text(PLAIN.replace("{ min = 0.99 }", f"{{ min = 0.99, across = {{ {field} }} }}"))
    for command in ("run", "plan"):
        r = _invoke(command, path, "--results", results)
        assert r.exit_code == 2, r.output
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in r.output
        assert lines[0].startswith(f"error: {path}: expect.converged_fraction.across.{culprit}:")
        assert said in lines[0]
    assert not results.exists()


def test_plan_counts_the_variation_episodes(study):
    path, results, _ = study
    r = _invoke("plan", path, "--results", results)
    assert r.exit_code == 0, r.output
    # six variations over the 3 noiseless starts, one over all 6 episodes
    assert "across: 7 variations, 24 episodes (0 to run)" in r.output
    assert f"  {_name(0.3, where=False)}: controller.gain = 0.3, 6 episodes in 1 chunk," \
        in r.output


def test_variations_are_queryable_listed_and_record_what_they_vary(study):
    _, results, _ = study
    r = _invoke("query", 'SELECT experiment, "controller.gain" AS g, count(*) AS n FROM runs '
                "WHERE experiment LIKE 't_across--controller.gain-%' GROUP BY ALL ORDER BY 2, 3",
                "--results", results, "--format", "json")
    assert r.exit_code == 0, r.output
    rows = json.loads(r.output)
    assert [(row["g"], row["n"]) for row in rows] == [(0.02, 3), (0.3, 3), (0.3, 6), (2.5, 3)]
    ls = _invoke("ls", "--results", results)
    row = next(line.split() for line in ls.output.splitlines() if line.startswith(_name(2.5)))
    assert row[1:4] == ["3/3", "1", "complete"]
    manifest = json.loads((results / _name(2.5) / "manifest.json").read_text())
    assert manifest["across"] == {"base": "t_across", "key": "controller.gain", "value": 2.5,
                                  "where": {"noise.sigma": [0.0]}}
    assert manifest["resolved"]["sweep"]["grid"]["controller.gain"] == [2.5]
    assert manifest["resolved"]["sweep"]["grid"]["noise.sigma"] == [0.0]


def test_the_page_states_scopes_and_the_choices_a_study_fixed(study, tmp_path):
    from vsexp.report.page import build_page

    _, results, _ = study
    plain = tmp_path / "plain.toml"
    plain.write_text(PLAIN)
    assert _invoke("run", plain, "--results", results, "-q").exit_code == 0
    page = build_page(results, tmp_path / "figures")
    sections = page.html.split("<h2 id=")
    assert sorted(s.split('"')[1] for s in sections[1:]) == ["t_across", "t_plain"]
    mine = next(s for s in sections if s.startswith('"t_across"'))
    other = next(s for s in sections if s.startswith('"t_plain"'))
    assert ("Scope: holds only at the study&#x27;s own setting (controller.gain = 0.1)"
            in mine)
    assert "declares no across" not in mine
    assert ("This study declares no across, so its conclusions hold at the design choices it "
            "fixed, and were not checked beyond them: controller.gain = 0.1, controller.niter = "
            "200, controller.eterm = 0.5, controller.fov = ignore, "
            "controller.depth = true, controller.jacobian = current, noise.sigma = 0, the "
            "random start spread of initial.pose (translation 0.05 m, rotation 0.05 rad).") \
        in other
    assert (page.held, page.total) == (7, 7)  # the study's own verdicts: 6 and 1


def test_force_leaves_no_stale_variation(tmp_path):
    path, results = tmp_path / "study.toml", tmp_path / "results"
    text = PLAIN.replace("{ min = 0.99 }",
                         '{ min = 0.99, across = { "controller.niter" = [150] } }')
    path.write_text(text)
    assert _invoke("run", path, "--results", results, "-q").exit_code == 0
    path.write_text(text.replace("[150]", "[300]"))
    r = _invoke("run", path, "--results", results, "-q", "--force")
    assert r.exit_code == 0, r.output
    names = sorted(n for n, _ in list_experiments(results))
    assert names == ["t_plain", "t_plain--controller.niter-300"]
    assert "--force: discarded t_plain--controller.niter-150" in r.output


def test_set_replaces_one_field_of_a_random_draw(tmp_path):
    path = tmp_path / "plain.toml"
    path.write_text(PLAIN)
    r = _invoke("plan", path, "--results", tmp_path, "--set",
                "sweep.random.initial.pose.rotation=0.2")
    assert r.exit_code == 0, r.output
    assert "sweep.random.initial.pose.rotation = 0.2" in r.output
    assert "sweep.random.initial.pose.translation = 0.05" in r.output
    bad = _invoke("plan", path, "--results", tmp_path, "--set",
                  "sweep.random.initial.pose.rotaton=0.2")
    assert bad.exit_code == 2 and "unknown sweep key" in bad.output
    assert len(bad.output.strip().splitlines()) == 1


def test_a_variation_beyond_the_sweep_limit_is_refused_and_the_others_run(tmp_path):
    path, results = tmp_path / "huge.toml", tmp_path / "results"
    path.write_text(PLAIN.replace(
        "{ min = 0.99 }", '{ min = 0.99, across = { "sweep.repeats" = [6000000, 2] } }'))
    plan = _invoke("plan", path, "--results", results)
    assert plan.exit_code == 0, plan.output
    assert "across: 2 variations, 4 episodes (4 to run)" in plan.output
    assert ("t_plain--sweep.repeats-6000000: refused, not run: sweep.repeats = 6000000 makes an "
            "experiment that does not load:") in plan.output
    assert "12,000,000 episodes" in plan.output and "at most 10,000,000 episodes" in plan.output
    r = _invoke("run", path, "--results", results, "-q")
    assert r.exit_code == 0, r.output
    scope = _scopes(r.output)[0]
    assert scope.startswith("holds across every value tried of sweep.repeats (2 and the study's "
                            "own 1); could not be judged at sweep.repeats = 6000000: ")
    assert sorted(n for n, _ in list_experiments(results)) == ["t_plain",
                                                               "t_plain--sweep.repeats-2"]


ZIPPED = """
name = "t_zip"
seed = 1
[controller]
type = "ibvs"
gain = 0.1
[sweep.zip]
"noise.sigma" = [0.0, 0.5, 1.0]
"controller.eterm" = [0.5, 2.0, 4.0]
[sweep.random]
count = 2
"controller.depth" = { choice = ["true", 1.0, 3.0] }
[expect]
converged_fraction = { min = 0.99, where = { "noise.sigma" = [0.0, 1.0], "controller.depth" = "true" }, across = { "controller.gain" = [0.3] } }
[[expect.compare]]
by = "noise.sigma"
metric = "median_steps"
increasing = [1.0, 0.0]
across = { "controller.gain" = [0.3], "controller.niter" = [100] }
"""  # noqa: E501


def test_a_variation_reruns_only_the_episodes_its_expectation_reads(tmp_path):
    path = tmp_path / "zip.toml"
    path.write_text(ZIPPED)
    planned = {p.name: p for p in across.plan(load_experiment(path))}
    assert len(planned) == 3 and not any(p.problem for p in planned.values())
    sweeps = {p.variation.where: p.experiment.resolved()["sweep"] for p in planned.values()}
    # the bound: the zip keeps positions 0 and 2, the choice draws "true" only
    bound = sweeps[(("controller.depth", ("true",)), ("noise.sigma", (0.0, 1.0)))]
    assert bound["zip"] == {"noise.sigma": [0.0, 1.0], "controller.eterm": [0.5, 4.0]}
    assert bound["random"]["controller.depth"] == {"dist": "choice", "values": ["true"]}
    assert bound["grid"] == {"controller.gain": [0.3]}
    # the comparison: its compared values, in the sweep's order; its two variations
    compared = [p for p in planned.values() if p.variation.where == (("noise.sigma",
                                                                      (1.0, 0.0)),)]
    assert sorted(p.variation.key for p in compared) == ["controller.gain", "controller.niter"]
    for p in compared:
        sweep = p.experiment.resolved()["sweep"]
        assert sweep["zip"] == {"noise.sigma": [0.0, 1.0], "controller.eterm": [0.5, 4.0]}
        assert sweep["random"]["controller.depth"]["values"] == ["true", 1.0, 3.0]
        assert p.experiment.expect.checks == () and p.experiment.report is None
        assert p.experiment.description.startswith("Variation of t_zip: ")


def test_more_variations_than_the_limit_are_refused(tmp_path):
    path = tmp_path / "many.toml"
    values = ", ".join(str(n) for n in range(1, across.ac.MAX_VARIATIONS + 3))  # 200 is its own
    field = f'across = {{ "controller.niter" = [{values}] }}'
    path.write_text(PLAIN.replace("{ min = 0.99 }", f"{{ min = 0.99, {field} }}"))
    r = _invoke("plan", path, "--results", tmp_path)
    assert r.exit_code == 2
    assert r.output.strip() == (f"error: {path}: expect: its across fields ask for 201 "
                                "variations, each a run of its own; expected at most 200")


def test_a_pose_or_a_list_value_gets_a_safe_name(tmp_path):
    path = tmp_path / "values.toml"
    field = ('across = { "desired.pose" = ["SE3(0,0,1)*SE3.Rx(0.5)"], "controller.gain" = '
             '[[0.1, 0.1, 0.1, 0.2, 0.2, 0.2]], "controller.depth" = [1.0, "estimate"] }')
    path.write_text(PLAIN.replace("{ min = 0.99 }", f"{{ min = 0.99, {field} }}"))
    planned = across.plan(load_experiment(path))
    assert [p.name for p in planned] == [
        "t_plain--desired.pose-SE3_0_0_1_SE3.RPY_0.5_0_0--ebff9f",
        "t_plain--controller.gain-0.1_0.1_0.1_0.2_0.2_0.2--8cb3bd",
        "t_plain--controller.depth-1", "t_plain--controller.depth-estimate"]
    assert not any(p.problem for p in planned)
    grid = [p.experiment.resolved()["sweep"]["grid"] for p in planned]
    assert grid[0] == {"desired.pose": ["SE3(0,0,1)*SE3.RPY(0.5,0,0)"]}
    assert grid[1] == {"controller.gain": [[0.1, 0.1, 0.1, 0.2, 0.2, 0.2]]}
    assert grid[3] == {"controller.depth": ["estimate"]}
