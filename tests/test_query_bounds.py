"""A query stops on Ctrl-C, on its time limit and at its memory limit: real `vsexp` processes,
a real SIGINT, DuckDB running a cross join of two range(1000000) (10^12 rows)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from runner_helpers import cli_env

JOIN = "SELECT sum(a.range * b.range) FROM range(1000000) a, range(1000000) b"


def _start(*args: object) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "vsexp.cli", *map(str, args)], env=cli_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _interrupt(proc: subprocess.Popen, after: float) -> tuple[float, str, str]:
    """(seconds from SIGINT to exit, stdout, stderr) of `proc` sent SIGINT `after` s in."""
    time.sleep(after)
    assert proc.poll() is None, proc.communicate()
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        return 20.0, out, err
    return time.monotonic() - sent, out, err


def test_ctrl_c_stops_a_running_query(tmp_path):
    (tmp_path / "res").mkdir()
    proc = _start("query", JOIN, "--results", tmp_path / "res")
    took, out, err = _interrupt(proc, 3)
    assert proc.returncode == 130 and err == "interrupted\n" and out == "", (took, out, err)
    assert took < 10


def test_ctrl_c_stops_plan_checking_a_report_where_that_runs_a_join(tmp_path):
    exp = tmp_path / "slow.toml"
    exp.write_text('name = "slow_where"\n[controller]\ntype = "ibvs"\nniter = 3\n'
                   '[[report.plot]]\nname = "x"\nkind = "bars"\nx = "status"\ny = ["steps"]\n'
                   f'where = "({JOIN}) > steps"\n')
    proc = _start("plan", exp, "--results", tmp_path / "res")
    took, out, err = _interrupt(proc, 4)
    assert proc.returncode == 130 and err == "interrupted\n", (took, out, err)
    assert took < 10


def test_a_query_past_its_time_limit_is_one_line(tmp_path):
    (tmp_path / "res").mkdir()
    r = subprocess.run([sys.executable, "-m", "vsexp.cli", "query", JOIN, "--timeout", "1",
                        "--results", tmp_path / "res"], env=cli_env(), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == ("error: query stopped after 1 s (the time limit; vsexp query --timeout "
                        "SECONDS sets it)\n")


def test_a_query_past_its_memory_limit_is_one_line(tmp_path):
    (tmp_path / "res").mkdir()
    r = subprocess.run([sys.executable, "-m", "vsexp.cli", "query",
                        "SELECT count(*) FROM (SELECT DISTINCT range FROM range(100000000))",
                        "--memory-gb", "0.05", "--results", tmp_path / "res"], env=cli_env(),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and "Out of Memory" in r.stderr, r.stderr


def test_the_limits_and_their_defaults_are_in_the_help():
    r = subprocess.run([sys.executable, "-m", "vsexp.cli", "query", "--help"], env=cli_env(),
                       capture_output=True, text=True, timeout=60)
    text = " ".join(r.stdout.split())
    assert "--timeout SECONDS Stop the query after SECONDS. [default: 300.0;" in text
    assert "--memory-gb GB" in text and "[default: 2.0;" in text
