"""The command line through click's CliRunner: the smoke experiments on two workers, every command,
its help, and clean one-line errors with exit code 2."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner
from runner_helpers import ROOT

from vsexp.cli import main
from vsexp.run.progress import Progress

SMOKE = sorted((ROOT / "experiments" / "smoke").glob("*.toml"))
COMMANDS = ["run", "plan", "ls", "show", "query", "check"]


def _invoke(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    """The smoke experiments, each run through the CLI on two workers."""
    out = tmp_path_factory.mktemp("results")
    for path in SMOKE:
        r = _invoke("run", path, "--results", out, "--workers", 2)
        assert r.exit_code == 0, r.output
        assert "expectations hold" in r.output and "FAIL" not in r.output
    return out


def test_smoke_experiments_exist_and_carry_expectations():
    assert len(SMOKE) >= 3
    for path in SMOKE:
        assert "[expect]" in path.read_text()


def test_run_prints_the_plan_progress_and_summary(results):
    r = _invoke("run", SMOKE[0], "--results", results)
    assert r.exit_code == 0, r.output
    assert "nothing to do: all 1 chunks are stored" in r.output
    assert "0 episodes run, 6 already stored, 0 chunks failed" in r.output


def test_run_progress_is_plain_lines_off_a_terminal(tmp_path):
    r = _invoke("run", SMOKE[0], "--results", tmp_path, "-w", 1)
    assert r.exit_code == 0, r.output
    assert "6/6 episodes (100%)" in r.output and "\r" not in r.output
    r = _invoke("run", SMOKE[0], "--results", tmp_path, "--force", "--quiet")
    assert "episodes (100%)" not in r.output


def test_run_final_line_states_the_episode_steps_it_ran_per_second(tmp_path):
    from vsexp.store.store import Store

    r = _invoke("run", SMOKE[0], "--results", tmp_path, "-w", 1)
    assert r.exit_code == 0, r.output
    final = next(line for line in r.output.splitlines() if " episodes run, " in line)
    m = re.search(r", ([0-9.]+) s, ([0-9,]+) episode-steps \(([0-9.]+)( [kMG])? "
                  r"episode-steps/s\) -> ", final)
    assert m, final
    stored = Store(tmp_path, final.split(":")[0]).read_runs()
    steps = int(m[2].replace(",", ""))
    assert steps == int(stored["steps"].sum()) > 0  # the stored steps, every episode's
    rate = float(m[3]) * {None: 1, " k": 1e3, " M": 1e6, " G": 1e9}[m[4]]
    seconds = float(m[1])  # printed to 0.1 s, the rate to 3 figures
    assert abs(steps / rate - seconds) <= 0.05 + 0.01 * seconds, final
    r = _invoke("run", SMOKE[0], "--results", tmp_path)
    assert "0 episodes run, 6 already stored" in r.output and " 0 episode-steps (0 " in r.output


def test_progress_rate_and_time_left_leave_out_each_workers_first_chunk():
    """Two workers' first chunks take 10 s (start-up, compiling), later ones 1 s: the rate is
    the steady one, not the one from the start (400 episodes in 12.1 s, 33/s)."""
    now = [0.0]
    out = io.StringIO()
    p = Progress(out, tty=False, every_s=0.0, clock=lambda: now[0])
    p.start(1000, lanes=2)
    for t in (10.0, 10.1, 11.1, 12.1):
        now[0] = t
        p.advance(100)
    lines = out.getvalue().splitlines()
    assert "~" in lines[1] and "~" not in lines[2]  # from the start until both have reported
    assert "400/1000 episodes (40%)  100 episodes/s" in lines[3] and "left 0:06" in lines[3]


def test_failed_expectation_exits_1_with_the_numbers(results):
    nominal = ROOT / "experiments" / "smoke" / "ibvs_nominal.toml"
    r = _invoke("run", nominal, "--results", results, "--set", "expect.median_steps.max=3")
    assert r.exit_code == 1
    assert "FAIL  median_steps = 89  (expected <= 3)" in r.output, r.output
    assert "1 failed" in r.output


def test_plan_shows_episodes_chunks_stored_and_size(results):
    r = _invoke("plan", ROOT / "experiments" / "smoke" / "ibvs_depth.toml", "--results", results)
    assert r.exit_code == 0, r.output
    for text in ("experiment smoke_ibvs_depth", "controller.depth", "episodes 6",
                 "groups 1, chunks 1", "stored 1 of 1 chunks", "nothing to do", "output about"):
        assert text in r.output
    r = _invoke("plan", ROOT / "experiments" / "smoke" / "ibvs_depth.toml", "--results", results,
                "--set", "noise.sigma=1")
    assert "cannot be resumed" in r.output and "--force" in r.output


def test_plan_prints_the_worker_memory_bound(results):
    from vsexp.config.spec import load_experiment
    from vsexp.run import runner

    path = ROOT / "experiments" / "smoke" / "ibvs_depth.toml"
    needs = []
    for history, chunk in (("none", "6"), ("full", "6"), ("full", "2")):
        r = _invoke("plan", path, "--results", results, "--set", f"record.history={history}",
                    "--chunk-size", chunk)
        assert r.exit_code == 0, r.output
        exp = load_experiment(path, [f"record.history={history}"])
        need = runner.worker_peak_bytes(runner.make_plan(exp, results, int(chunk)))
        line = next(ln for ln in r.output.splitlines() if ln.startswith("worker memory"))
        assert line == (f"worker memory at most {need / 2**20:,.0f} MiB (its largest chunk, "
                        f"{min(6, int(chunk))} episodes; the limit is "
                        f"{runner.MAX_WORKER_BYTES / 2**30:g} GiB)"), line
        needs.append(need)
    assert needs[0] < needs[2] < needs[1]  # histories count, and fewer episodes a chunk less


def test_ls_lists_experiments_with_counts_and_state(results, tmp_path):
    r = _invoke("ls", "--results", results)
    assert r.exit_code == 0
    lines = r.output.splitlines()
    assert lines[0].split() == ["experiment", "episodes", "chunks", "state", "ended"]
    assert any(ln.startswith("smoke_ibvs_depth") and "6/6" in ln and "complete" in ln
               for ln in lines)
    assert "no experiments" in _invoke("ls", "--results", tmp_path).output


def test_show_summarises_by_the_swept_parameters(results):
    r = _invoke("show", "smoke_ibvs_depth", "--results", results)
    assert r.exit_code == 0, r.output
    header = next(ln for ln in r.output.splitlines() if "steps_med" in ln).split()
    assert header[:4] == ["controller.depth", "n", "converged", "steps_med"]
    assert "steps_p90" in header and "err_px_med" in header
    r = _invoke("show", "smoke_ibvs_depth", "--results", results, "--by", "status")
    assert r.exit_code == 0 and "converged" in r.output
    # random starts are not a grouping: one row for the whole experiment
    r = _invoke("show", "smoke_ibvs_nominal", "--results", results)
    assert r.output.splitlines()[-1].split()[:3] == ["all", "6", "1.0"], r.output


def test_check_passes_on_stored_results(results):
    r = _invoke("check", "smoke_ibvs_depth", "--results", results)
    assert r.exit_code == 0, r.output
    assert "median_steps along controller.depth" in r.output and "3 of 3" in r.output


def test_query_in_three_formats(results):
    sql = "SELECT experiment, count(*) AS n FROM runs GROUP BY experiment ORDER BY experiment"
    table = _invoke("query", sql, "--results", results)
    assert table.exit_code == 0 and "smoke_pbvs_nominal" in table.output
    csv = _invoke("query", sql, "--results", results, "--format", "csv")
    assert csv.output.splitlines()[0] == "experiment,n"
    rows = json.loads(_invoke("query", sql, "--results", results, "--format", "json").output)
    assert {r["experiment"]: r["n"] for r in rows} == {p: 6 for p in (
        "smoke_ibvs_depth", "smoke_ibvs_nominal", "smoke_pbvs_nominal")}
    r = _invoke("query", 'SELECT "controller.depth", median(steps) AS m FROM runs WHERE '
                "experiment = 'smoke_ibvs_depth' GROUP BY 1 ORDER BY 2", "--results", results,
                "--format", "json")
    assert [d["controller.depth"] for d in json.loads(r.output)] == ["true", "1.0"]
    r = _invoke("query", "SELECT count(*) AS n FROM traces", "--results", results, "--format",
                "csv")
    assert r.exit_code == 0 and r.output.splitlines() == ["n", "0"]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help_with_examples(command):
    r = _invoke(command, "--help")
    assert r.exit_code == 0 and "Example" in r.output and "Usage: main " + command in r.output


def test_main_help_lists_the_commands():
    r = _invoke("--help")
    assert r.exit_code == 0
    for command in COMMANDS:
        assert f"  {command} " in r.output


def _bad_toml(tmp_path: Path) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text('name = "bad"\n[controller]\ntype = "ibvs"\ngian = 0.1\n')
    return p


@pytest.mark.parametrize(("args", "message"), [
    (["run", "{bad}"], "bad.toml: controller.gian: unknown key (did you mean 'controller.gain'?)"),
    (["run", "{smoke}", "--set", "controller.gain=-1"], "controller.gain"),
    (["run", "{smoke}", "--set", "nonsense"], "--set: nonsense: got 'nonsense'; expected"),
    (["plan", "{bad}"], "unknown key"),
    (["show", "nope"], "no experiment 'nope'"),
    (["check", "nope"], "no experiment 'nope'"),
    (["query", "SELECT nope FROM runs"], "query failed: Binder Error"),
    (["show", "smoke_ibvs_depth", "--by", "nope"], "--by 'nope': no such column"),
    (["show", "../etc"], "invalid experiment name"),
])
def test_bad_input_is_one_line_and_exit_2(results, tmp_path, args, message):
    subs = {"{bad}": str(_bad_toml(tmp_path)), "{smoke}": str(SMOKE[0])}
    r = _invoke(*[subs.get(a, a) for a in args], "--results", results)
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], r.output


@pytest.mark.parametrize("args", [
    ["run", "{smoke}", "--workers", "0"],
    ["run", "{smoke}", "--executor", "slurm"],
    ["run", "{smoke}", "--limit", "0"],
    ["query", "SELECT 1", "--format", "xml"],
])
def test_bad_options_are_usage_errors_with_exit_2(args):
    r = _invoke(*[str(SMOKE[0]) if a == "{smoke}" else a for a in args])
    assert r.exit_code == 2 and "Traceback" not in r.output and "Error" in r.output


def test_progress_redraws_one_line_on_a_terminal_and_is_silent_when_quiet():
    tty = io.StringIO()
    p = Progress(tty, tty=True)
    p.start(10, skipped=2)
    p.advance(4)
    p.close()
    assert tty.getvalue().startswith("\r[") and "6/10 episodes (60%)" in tty.getvalue()
    assert "left" in tty.getvalue() and tty.getvalue().endswith("\n")
    quiet = io.StringIO()
    q = Progress(quiet, quiet=True, tty=True)
    q.start(10)
    q.advance(10)
    q.close()
    assert quiet.getvalue() == ""


def test_damaged_results_and_unwritable_folders_are_one_line_errors(tmp_path):
    results = tmp_path / "results"
    assert _invoke("run", SMOKE[0], "--results", results, "-q").exit_code == 0
    name = next(results.iterdir()).name
    next((results / name / "runs").glob("*.parquet")).write_bytes(b"garbage")
    r = _invoke("show", name, "--results", results)
    assert r.exit_code == 2 and "not a readable Parquet part" in r.output
    assert len(r.output.strip().splitlines()) == 1
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = _invoke("run", SMOKE[0], "--results", blocker / "results", "-q")
    assert r.exit_code == 2 and r.output.startswith("error: ") and "Traceback" not in r.output


@pytest.mark.parametrize("command", ["run", "plan"])
def test_a_missing_experiment_file_is_one_line(tmp_path, command):
    r = CliRunner().invoke(main, [command, str(tmp_path / "nosuch.toml"), "--results",
                                  str(tmp_path)])
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [f"error: {tmp_path / 'nosuch.toml'}: no such "
                                             "experiment file"]
