"""Ctrl-C at any moment of a real `vsexp run`, to the parent alone or to its whole process group
(as a terminal sends it): exit 130, one line, no traceback, the manifest says `interrupted`
(where one exists), no process left behind; and a stopped worker does not hang the run."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from runner_helpers import cli_env, live_processes, manifest_as_read, write_sweep

N_CHUNKS = 16
INTERRUPTED = "interrupted: what finished is stored; run again to resume"


def _start(args: list[str]) -> subprocess.Popen:
    """`vsexp ARGS` as a terminal would start it: in a process group of its own."""
    return subprocess.Popen([sys.executable, "-m", "vsexp.cli", *args], env=cli_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def _manifest(path: Path) -> dict | None:
    return manifest_as_read(path)  # its journal's chunks applied, as a reader sees them


def _done(path: Path) -> int:
    m = _manifest(path)
    return sum(c["state"] == "done" for c in m["chunks"].values()) if m else 0


def _session(sid: int) -> list[int]:
    """Processes of session `sid` still alive (not zombies)."""
    return [pid for pid, _ in live_processes(3, sid)]


def _children(pid: int) -> list[tuple[int, str]]:
    return live_processes(1, pid)


def _wait_for(what, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not what():
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "the run did not get there"
        time.sleep(0.005)


def _interrupt(proc: subprocess.Popen, group: bool) -> None:
    if group:
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGINT)


def _assert_clean_exit(proc: subprocess.Popen) -> list[str]:
    out = proc.communicate(timeout=60)[0]
    lines = out.strip().splitlines()
    assert proc.returncode == 130, out
    assert lines[-1] == INTERRUPTED and "Traceback" not in out and "Aborted" not in out, out
    deadline = time.monotonic() + 10
    while _session(proc.pid) and time.monotonic() < deadline:  # the fork server and workers
        time.sleep(0.05)
    assert not _session(proc.pid), "processes left behind"
    return lines


@pytest.fixture
def run_args(tmp_path):
    path = write_sweep(tmp_path, name="t_sig", niter=150, repeats=8, eterm=0.0)
    results = tmp_path / "results"
    return (["run", str(path), "--results", str(results), "-w", "2", "--chunk-size", "2", "-q"],
            results / "t_sig" / "manifest.json")


@pytest.mark.parametrize("group", [True, False], ids=["group", "parent"])
def test_ctrl_c_while_the_fork_server_imports_the_engine(run_args, group):
    args, manifest = run_args
    proc = _start(args)
    # the fork server is up and importing numba and the engine (about a second): no chunk yet
    _wait_for(lambda: any("forkserver" in cmd for _, cmd in _children(proc.pid)), proc)
    _interrupt(proc, group)
    lines = _assert_clean_exit(proc)
    assert lines == [INTERRUPTED] or (lines[0].startswith("new run:") and len(lines) == 2)
    m = _manifest(manifest)
    assert m is None or m["state"] == "interrupted"


@pytest.mark.parametrize("group", [True, False], ids=["group", "parent"])
def test_ctrl_c_in_the_middle_of_the_run(run_args, group):
    args, manifest = run_args
    proc = _start(args)
    _wait_for(lambda: _done(manifest) >= 2, proc)
    _interrupt(proc, group)
    lines = _assert_clean_exit(proc)
    assert lines == ["new run: 32 episodes in 16 chunks (2 groups)", INTERRUPTED]
    m = _manifest(manifest)
    assert m["state"] == "interrupted" and 2 <= _done(manifest) < N_CHUNKS
    assert m["sessions"][-1]["ended"]


@pytest.mark.parametrize("group", [True, False], ids=["group", "parent"])
def test_ctrl_c_after_the_last_chunk_is_stored(run_args, group):
    args, manifest = run_args
    for _ in range(5):  # until a Ctrl-C lands before the process is gone (a loaded machine)
        shutil.rmtree(Path(manifest).parent, ignore_errors=True)  # a new run each time
        proc = _start(args)
        _wait_for(lambda: _done(manifest) == N_CHUNKS, proc)  # the run's end not yet recorded
        _interrupt(proc, group)
        if proc.wait(timeout=60) == 0:  # it had already finished: try again
            proc.communicate()
            continue
        lines = _assert_clean_exit(proc)
        assert lines[0].startswith("new run:") and len(lines) == 2, lines
        # all chunks are stored: the manifest says so, and that the run was cut short, unless
        # the Ctrl-C came after it recorded the run's end
        assert _manifest(manifest)["state"] in ("interrupted", "complete")
        return
    pytest.fail("no Ctrl-C landed before the run exited")


@pytest.mark.parametrize("group", [True, False], ids=["group", "parent"])
def test_ctrl_c_after_the_run_while_it_checks_and_exits(run_args, group):
    args, manifest = run_args
    path = Path(args[1])  # an [expect] table: some work after the summary line
    path.write_text(path.read_text() + "\n[expect]\nconverged_fraction = { max = 1 }\n")
    for _ in range(5):  # until a Ctrl-C lands before the process is gone
        proc = _start([*args, "--force"])
        seen = [proc.stdout.readline() for _ in range(2)]
        assert seen[1].startswith("t_sig: 32 episodes run"), seen
        _interrupt(proc, group)
        rest = proc.communicate(timeout=60)[0]
        if proc.returncode == 0:  # it had already finished: try again
            continue
        assert proc.returncode == 130, "".join(seen) + rest
        assert rest.strip() in (INTERRUPTED, "interrupted"), rest
        assert _manifest(manifest)["state"] == "complete"
        assert not _session(proc.pid)
        return
    pytest.fail("no Ctrl-C landed before the run exited")


def test_a_worker_stopped_from_outside_times_out_and_the_run_finishes(run_args):
    args, manifest = run_args
    proc = _start([*args, "--chunk-timeout", "5"])
    _wait_for(lambda: _done(manifest) >= 2, proc)
    servers = [pid for pid, cmd in _children(proc.pid) if "forkserver" in cmd]
    workers = [pid for pid, _ in _children(servers[0])]
    assert len(workers) == 2
    os.kill(workers[0], signal.SIGSTOP)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 1, out  # one chunk failed
    m = _manifest(manifest)
    errors = {cid: c["message"] for cid, c in m["chunks"].items() if c["state"] == "error"}
    assert list(errors.values()) == ["worker timed out after 5 s"], out
    assert m["state"] == "failed" and _done(manifest) == N_CHUNKS - 1
    assert f"chunk {next(iter(errors))}: worker timed out after 5 s" in out
    assert not _session(proc.pid)  # the stopped worker was killed, and the others ended


# Sends this process a real SIGINT at the moment the fork server is spawned (inside the window in
# which the parent ignores SIGINT so that the server inherits SIG_IGN), and says whether it came.
WINDOW = """
import os, signal, sys
got = []
signal.signal(signal.SIGINT, lambda *a: got.append("SIGINT"))

def at_spawn(frame, event, arg):
    if (event == "call" and frame.f_code.co_name == "spawnv_passfds"
            and "forkserver" in " ".join(map(str, frame.f_locals.get("args", ())))):
        os.kill(os.getpid(), signal.SIGINT)

from vsexp.run import pool
sys.setprofile(at_spawn)
pool.warm_up(())
sys.setprofile(None)
print(got, signal.getsignal(signal.SIGINT) is not signal.SIG_IGN)
"""


def test_a_ctrl_c_while_the_fork_server_starts_reaches_the_parent_afterwards():
    out = subprocess.run([sys.executable, "-c", WINDOW], env=cli_env(), capture_output=True,
                         text=True, timeout=120)
    assert out.stdout.strip() == "['SIGINT'] True", out.stdout + out.stderr
