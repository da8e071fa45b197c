"""Inputs that would exhaust the machine or fail only at run time are refused before anything runs:
devices and FIFOs as experiment files, enormous sweeps, oversized integers, unbounded perturbations
and trace volumes (issue 9, items 8, 10, 12 and 13)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from runner_helpers import cli_env

from vsexp.cli import main
from vsexp.common.errors import SpecError
from vsexp.config.spec import load_experiment


def _cli(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def _plan_process(path: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vsexp.cli", "plan", str(path)], env=cli_env(),
                          capture_output=True, text=True, timeout=timeout)


def _load(tmp_path: Path, text: str, overrides: tuple[str, ...] = ()):
    p = tmp_path / "e.toml"
    p.write_text(text)
    return load_experiment(p, list(overrides))


def _refused(tmp_path: Path, text: str, *needles: str, overrides: tuple[str, ...] = ()) -> str:
    with pytest.raises(SpecError) as e:
        _load(tmp_path, text, overrides)
    msg = str(e.value)
    for n in needles:
        assert n in msg, msg
    return msg


# --------------------------------------------------------------------------- item 8: the file


def test_dev_zero_is_refused_at_once_without_reading_it():
    r = _plan_process(Path("/dev/zero"), timeout=60)  # reading it would never end
    assert r.returncode == 2, r.stdout + r.stderr
    assert "not a regular file" in r.stderr and "Traceback" not in r.stderr


def test_a_fifo_is_refused_without_hanging(tmp_path):
    fifo = tmp_path / "e.toml"
    os.mkfifo(fifo)
    r = _plan_process(fifo, timeout=30)  # before the fix this blocked in open() forever
    assert r.returncode == 2, r.stdout + r.stderr
    assert "not a regular file" in r.stderr and str(fifo) in r.stderr


def test_a_huge_file_is_refused_by_its_size(tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "wb") as f:
        f.truncate(1 << 34)  # sparse: 16 GiB on paper, nothing on disk
    code, err, mib = _plan_usage(big)  # its own process: the peak is the plan's alone
    assert code == 2 and "larger than" in err, err
    assert mib < 400  # reading it whole would take 16 GiB


# --------------------------------------------------------------------------- item 12: integers

HUGE = "99999999999999999999999"


@pytest.mark.parametrize("text", [
    f'[sweep.grid]\n"camera.width" = [1024, {HUGE}]\n',
    f"[camera]\nwidth = {HUGE}\n",
    f'[sweep.zip]\n"camera.width" = [1024, {HUGE}]\n"camera.height" = [1024, 512]\n',
    f'[sweep.random]\ncount = 3\n"camera.width" = {{ choice = [1024, {HUGE}] }}\n',
    f"[record]\nhistory = {HUGE}\n",
])
def test_an_integer_beyond_int64_is_refused_swept_or_set(tmp_path, text):
    _refused(tmp_path, text, "integer <=", HUGE[:20])


def test_a_range_of_integers_stays_within_int64_and_the_keys_bounds(tmp_path):
    _refused(tmp_path, '[sweep.grid]\n"photometric.texture" = { linspace = [0, 1e30, 3] }\n',
             "sweep.grid.photometric.texture", "value 1", "integer <=")
    _refused(tmp_path, '[sweep.grid]\n"camera.width" = { linspace = [1024, 1e6, 2] }\n',
             "sweep.grid.camera.width", "value 1", "<= 65536")


def test_an_oversized_integer_on_the_command_line_is_refused(tmp_path):
    _refused(tmp_path, "", "--set", "expected an integer <=",
             overrides=(f"photometric.texture={HUGE}",))


def test_int_settings_have_a_stated_maximum(tmp_path):
    _refused(tmp_path, "[camera]\nwidth = 100000\n", "camera.width", "expected a number <= 65536")
    _refused(tmp_path, "[controller]\nniter = 100000000\n", "controller.niter", "<= 1e+07")
    _refused(tmp_path, '[sweep.grid]\n"target.n" = [2, 5000]\n', "sweep.grid.target.n",
             "value 1", "<= 1000")
    r = _cli("plan", _write(tmp_path, f'[sweep.grid]\n"camera.width" = [1024, {HUGE}]\n'))
    assert r.exit_code == 2 and "Traceback" not in r.output and "OverflowError" not in r.output


def _write(tmp_path: Path, text: str, name: str = "e.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- item 13: perturb


def test_perturb_with_an_absurd_translation_is_refused_at_plan_time(tmp_path):
    text = ('[sweep.random]\ncount = 4\n"initial.pose" = { perturb = "SE3(1,1,-3)", '
            "translation = 1e300 }\n")
    r = _cli("plan", _write(tmp_path, text))
    assert r.exit_code == 2, r.output
    assert "sweep.random.initial.pose" in r.output and "translation" in r.output


def test_perturb_is_bounded_by_the_pose_keys_own_bound(tmp_path):
    ok = ('[sweep.random]\ncount = 4\n"initial.pose" = { perturb = "SE3(1,1,-3)", '
          "translation = 0.2, rotation = 3.0 }\n")
    _load(tmp_path, ok)
    _refused(tmp_path, ok.replace("rotation = 3.0", "rotation = 1e300"), "rotation",
             "sweep.random.initial.pose")
    far = ('[sweep.random]\ncount = 4\n"target.pose" = { perturb = "SE3(0,0,2e6)", '
           "translation = 0.1 }\n")
    _refused(tmp_path, far, "sweep.random.target.pose")
    _refused(tmp_path, '[target]\npose = "SE3(0,0,2e6)"\n', "target.pose")  # the same bound


@pytest.mark.parametrize(("key", "dist", "needle"), [
    ("camera.f", "normal = [1.0, 1e308]", "finite"),
    ("camera.u0", "normal = [1e308, 1e308]", "finite"),
    ("camera.u0", "uniform = [-1e308, 1e308]", "finite"),
    ("camera.f", "uniform = [0.0, 0.01]", "> 0"),  # 0 itself can be drawn; camera.f is > 0
    ("camera.f", "loguniform = [1e-3, 1e309]", "finite"),
])
def test_every_distribution_stays_within_the_keys_bounds(tmp_path, key, dist, needle):
    text = f'[sweep.random]\ncount = 50\n"{key}" = {{ {dist} }}\n'
    _refused(tmp_path, text, f"sweep.random.{key}", needle)


# --------------------------------------------------------------------------- item 10: sweeps


# The child reports its own peak (VmHWM belongs to the process image after exec; ru_maxrss from
# wait4 would include the memory of this test process, which the child starts as a copy of).
_PEAK = ("import atexit, sys\n"
         "def peak():\n"
         "    kb = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')]\n"
         "    sys.stderr.write(f'\\nVmHWM {kb[0]}\\n')\n"
         "atexit.register(peak)\n"
         "from vsexp.cli import main\n"
         "main(sys.argv[1:], prog_name='vsexp')\n")  # args given: exits through atexit


def _plan_usage(path: Path, *extra: str) -> tuple[int, str, float]:
    """(exit code, stderr, peak RSS in MiB) of one `vsexp plan` process. Its time is measured
    by `make bench` (bench/bench_plan.py), not here."""
    r = subprocess.run([sys.executable, "-c", _PEAK, "plan", str(path), *extra], env=cli_env(),
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=900)
    kb = int(r.stderr.rsplit("VmHWM ", 1)[1].split()[0])
    return r.returncode, r.stderr, kb / 1024


def test_the_episode_count_is_checked_before_any_axis_is_made(tmp_path):
    path = _write(tmp_path, '[sweep.grid]\n"controller.gain" = { linspace = [0.01, 0.2, 10000000] }'
                  '\n"noise.sigma" = { linspace = [0, 1, 10000000] }\n')
    code, err, mib = _plan_usage(path)
    assert code == 2 and "100,000,000,000,000 episodes" in err, err
    assert "expected at most 10,000,000 episodes" in err
    assert mib < 400  # before: 2.2 GB (and 74 s)


def test_too_many_repeats_say_the_limit(tmp_path):
    msg = _refused(tmp_path, "[sweep]\nrepeats = 100000000\n", "sweep.repeats")
    assert "at most 10,000,000 episodes" in msg
    msg = _refused(tmp_path, '[sweep]\nrepeats = 1000\n[sweep.random]\ncount = 100000\n'
                   '"noise.sigma" = { uniform = [0, 1] }\n', "sweep:")
    assert "100,000,000 episodes" in msg and "at most 10,000,000 episodes" in msg


def test_a_million_gains_plan_quickly_in_bounded_memory(tmp_path):
    path = _write(tmp_path, '[sweep.grid]\n"controller.gain" = { linspace = [0.01, 0.2, 1000000] '
                  '}\n')
    code, err, mib = _plan_usage(path, "--results", str(tmp_path / "r"))
    assert code == 0, err
    assert mib < 1000  # before: one check_combination per row, GBs and minutes


def test_settings_are_checked_once_per_distinct_combination(tmp_path, monkeypatch):
    from vsexp.config.sweep import checks

    calls = []
    real = checks.check_combination
    monkeypatch.setattr(checks, "check_combination", lambda *a, **k: (calls.append(1),
                                                                          real(*a, **k)))
    exp = _load(tmp_path, '[sweep]\nrepeats = 10\n[sweep.grid]\n"controller.gain" = '
                '{ linspace = [0.01, 0.2, 100000] }\n"controller.depth" = [1.0, 2.0, "true"]\n'
                '"target.n" = [2, 3]\n')
    assert len(exp.sweep) == 6_000_000
    assert len(calls) == 2 * 2  # target.n x (a number, 'true'): every gain behaves alike


def test_the_plan_holds_no_per_row_python_objects(tmp_path):
    from vsexp.run import runner

    exp = _load(tmp_path, '[sweep]\nrepeats = 1000\n[sweep.grid]\n"controller.jacobian" = '
                '["current", "mean"]\n"controller.depth" = [1.0, "true"]\n'
                '"initial.pose" = ["SE3(1,1,-3)", "SE3(0,0,-2)"]\n')
    p = runner.make_plan(exp, tmp_path / "r")
    assert len(p.episodes) == 8000
    for name, col in p.episodes.items():
        assert col.dtype != object, name  # numbers, or codes into a few strings
    assert p.n_values("initial.pose") == 2 and p.episodes["group"].nunique() == 2


def test_a_big_range_is_resolved_as_written(tmp_path):
    exp = _load(tmp_path, '[sweep.grid]\n"controller.gain" = { linspace = [0.01, 0.2, 200000] }\n')
    assert exp.resolved()["sweep"]["grid"]["controller.gain"] == {"linspace": [0.01, 0.2, 200000]}
    small = _load(tmp_path, '[sweep.grid]\n"controller.gain" = { linspace = [0.01, 0.2, 3] }\n')
    assert small.resolved()["sweep"]["grid"]["controller.gain"] == [0.01, 0.105, 0.2]


def test_a_plan_whose_traces_exceed_the_limit_is_refused(tmp_path):
    # 200 episodes of 10^6 recorded steps: 82 GB of traces, each chunk's worker within bounds
    path = _write(tmp_path, '[controller]\nniter = 1000000\n[record]\nhistory = "full"\n'
                  "[sweep]\nrepeats = 200\n")
    r = _cli("plan", path, "--results", tmp_path / "r")
    assert r.exit_code == 2 and "more than the limit of 50 GB" in r.output, r.output
    assert "--max-trace-gb" in r.output
    r = _cli("plan", path, "--results", tmp_path / "r", "--max-trace-gb", 1e6)
    assert r.exit_code == 0 and "of traces" in r.output, r.output
    r = _cli("run", path, "--results", tmp_path / "r")
    assert r.exit_code == 2 and "more than the limit" in r.output
    assert not list((tmp_path / "r").rglob("*.json")) + list((tmp_path / "r").rglob("*.parquet"))
