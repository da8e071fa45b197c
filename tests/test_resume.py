"""A run killed with SIGKILL halfway, then resumed, stores exactly the rows of an uninterrupted
run; while it runs, a second run of the same experiment is refused."""

from __future__ import annotations

import signal
import time

from click.testing import CliRunner
from runner_helpers import (
    assert_same_results,
    cli_process,
    frames,
    manifest_as_read,
    write_sweep,
)

from vsexp.cli import main

N_CHUNKS = 16


def _done(manifest_path) -> tuple[int, str]:
    """(chunks done, the run's state) as a reader sees them: the manifest and its journal."""
    m = manifest_as_read(manifest_path)
    if m is None:
        return 0, ""
    return sum(c["state"] == "done" for c in m["chunks"].values()), m["state"]


def test_sigkill_halfway_then_resume_gives_the_rows_of_an_uninterrupted_run(tmp_path):
    # 32 episodes that all run 300 steps (eterm 0), two episodes a chunk: 16 chunks, each long
    # enough that the checks below finish well before the last chunk does
    path = write_sweep(tmp_path, name="t_resume", niter=300, repeats=8, eterm=0.0)
    cli = CliRunner()
    whole = tmp_path / "whole"
    r = cli.invoke(main, ["run", str(path), "--results", str(whole), "-w", "2", "-q",
                          "--chunk-size", "32"])
    assert r.exit_code == 0, r.output

    results = tmp_path / "killed"
    manifest = results / "t_resume" / "manifest.json"
    args = ["run", str(path), "--results", str(results), "-w", "2", "-q", "--chunk-size", "2"]
    proc = cli_process(args)
    try:
        deadline = time.monotonic() + 60
        while _done(manifest)[0] < 3:
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() < deadline, "the run did not get going"
            time.sleep(0.01)

        # a second run of the same experiment while the first holds the lock
        r = cli.invoke(main, args)
        assert r.exit_code == 2 and "another run (pid" in r.output
        assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1
        ls = cli.invoke(main, ["ls", "--results", str(results)])
        assert f"running (pid {proc.pid})" in ls.output
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate()

    done, state = _done(manifest)
    assert 3 <= done < N_CHUNKS and state == "running", "the kill did not land halfway"

    r = cli.invoke(main, args)
    assert r.exit_code == 0, r.output
    assert f"resuming: {done} of {N_CHUNKS} chunks stored" in r.output
    assert f"{32 - 2 * done} episodes run, {2 * done} already stored" in r.output
    assert_same_results(frames(results, "t_resume"), frames(whole, "t_resume"))
    folder = results / "t_resume"
    assert not list(folder.rglob("*.tmp")) and not (folder / ".lock").exists()
    assert len(list((folder / "runs").glob("*.parquet"))) == N_CHUNKS


def test_ctrl_c_stops_cleanly_records_an_interrupted_run_and_releases_the_lock(tmp_path):
    path = write_sweep(tmp_path, name="t_int", niter=60, repeats=8, eterm=0.0)
    results = tmp_path / "results"
    manifest = results / "t_int" / "manifest.json"
    args = ["run", str(path), "--results", str(results), "-w", "1", "-q", "--chunk-size", "2"]
    proc = cli_process(args)
    deadline = time.monotonic() + 60
    while _done(manifest)[0] < 1:
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 130, out
    assert "interrupted: what finished is stored; run again to resume" in out
    assert "Traceback" not in out
    done, state = _done(manifest)
    assert state == "interrupted" and done < N_CHUNKS
    assert not (results / "t_int" / ".lock").exists()
