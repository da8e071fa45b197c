"""`vsexp run`, `vsexp check` and the page judge by one [expect] table, and each says which file it
used.

Editing [expect] (or the description, or [report]) changes no stored number, so it reruns
nothing; before, `run` then judged by the edited file (FAIL, exit 1) while `check` judged by the
table recorded at the first run (ok, exit 0), and the manifest kept the old description.
"""

from __future__ import annotations

import os

from click.testing import CliRunner
from runner_helpers import write_sweep

from vsexp.cli import main
from vsexp.report import page
from vsexp.store import store as st

NAME = "t_source"


def _cli(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_run_and_check_agree_after_an_expect_edit_and_name_the_file(tmp_path):
    path = write_sweep(tmp_path, NAME, niter=10, repeats=1)
    text = path.read_text()
    path.write_text(text + '\n[expect]\nmedian_steps = { max = 1000 }\n')
    results = tmp_path / "res"
    first = _cli("run", path, "--results", results, "--quiet", "--workers", "1")
    assert first.exit_code == 0, first.output
    assert f"expectations of {path}:" in first.output
    html = page.build(results, results / "figures")  # the page names the same source
    assert (f"Expectations of <code>{path}</code>, as its last run recorded them in <code>"
            f"{st.Store(results, NAME).manifest_path}</code>.") in html
    assert "has changed since" not in html

    # edited: a bound the stored runs miss, a new description, a [report] table
    path.write_text(text.replace('description = "runner test sweep"',
                                 'description = "edited after the run"')
                    + '\n[expect]\nmedian_steps = { max = 1 }\n\n[report]\nauto = true\n')
    stale = _cli("check", NAME, "--results", results)
    manifest = st.Store(results, NAME).manifest_path
    note = f"The file has changed since: <code>vsexp run {path}</code> records its [expect]"
    assert note in page.build(results, results / "figures")
    assert f"note: {path} has changed since the last run of {NAME}" in stale.output
    assert stale.exit_code == 0 and "ok    median_steps" in stale.output  # the recorded table
    assert (f"expectations of {path} (recorded in {manifest} by its last run):"
            in stale.output)

    run = _cli("run", path, "--results", results, "--quiet")
    assert "nothing to do" in run.output and run.exit_code == 1, run.output
    check = _cli("check", NAME, "--results", results)
    assert check.exit_code == 1 and "has changed" not in check.output, check.output
    assert "has changed since" not in page.build(results, results / "figures")

    def verdicts(out: str) -> list[str]:
        return [x for x in out.splitlines() if x.startswith(("ok  ", "FAIL"))]

    assert verdicts(run.output) == verdicts(check.output) == [
        "FAIL  median_steps = 10  (expected <= 1)"]
    m = st.Store(results, NAME).read_manifest()
    assert m.description == "edited after the run"
    assert m.resolved["report"]["auto"] is True
    assert m.experiment_text == path.read_text()


def test_check_names_the_set_options_of_the_run(tmp_path):
    path = write_sweep(tmp_path, NAME, niter=10, repeats=1)
    results = tmp_path / "res"
    run = _cli("run", path, "--results", results, "--quiet", "--set",
               "expect.median_steps.max=1000")
    assert run.exit_code == 0, run.output
    assert (f"Expectations of <code>{path} with --set expect.median_steps.max=1000</code>"
            in page.build(results, results / "figures"))
    os.remove(path)  # gone: the recorded table is all there is
    check = _cli("check", NAME, "--results", results)
    assert check.exit_code == 0, check.output
    assert (f"expectations of {path} with --set expect.median_steps.max=1000 (recorded in "
            f"{st.Store(results, NAME).manifest_path} by its last run):") in check.output


def test_an_analysis_run_records_an_edited_expect_and_description(tmp_path):
    """The analysis runner records [expect] and the description again through the servo
    runner's function (`runner.record._as_written`): its stored table unchanged, run and check
    agree."""
    from runner_helpers import ROOT

    shipped = (ROOT / "experiments" / "exercises" / "ex6_pinv_identity.toml").read_text()
    text = shipped.replace("configurations = 300", "configurations = 5")
    path = tmp_path / "pinv.toml"
    path.write_text(text)
    results = tmp_path / "res"
    first = _cli("run", path, "--results", results)
    assert first.exit_code == 0, first.output
    assert _cli("check", "ex6_pinv_identity", "--results", results).exit_code == 0
    edited = (text.replace("max.rank_jjt\" = { max = 6,", "max.rank_jjt\" = { max = 5,")
              .replace('description = """Exercise 6', 'description = """Edited: exercise 6'))
    assert edited.count("max = 5,") == 1 and edited != text
    path.write_text(edited)
    stored = st.Store(results, "ex6_pinv_identity")
    parts = {p.name: p.stat().st_mtime_ns for p in stored.folder("runs").iterdir()}
    run = _cli("run", path, "--results", results)
    assert run.exit_code == 1, run.output
    check = _cli("check", "ex6_pinv_identity", "--results", results)
    assert check.exit_code == 1 and "has changed" not in check.output, check.output
    m = stored.read_manifest()
    assert m.description.startswith("Edited: exercise 6") and m.experiment_text == edited
    assert {p.name: p.stat().st_mtime_ns for p in stored.folder("runs").iterdir()} == parts
