"""`vsexp run --scheduler` through the CLI against a real Dask scheduler and two workers, each its
own `dask` process from this checkout's environment, on loopback: the rows of a local run; a
worker SIGKILLed mid-chunk (the chunk recomputed on the other worker, or recorded as `error` and
resumed); an unreachable scheduler (one line, exit 2, nothing stored touched)."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import distributed
import psutil
import pytest
from faults import faulty
from runner_helpers import (
    ROOT,
    assert_same_results,
    cli_process,
    frames,
    manifest_as_read,
    write_sweep,
)

from vsexp.common.errors import VsexpError
from vsexp.config.spec import load_experiment
from vsexp.run import runner

DASK = Path(sys.executable).parent / "dask"  # the `dask` command of the environment under test
START_TIMEOUT = 90  # s, for the scheduler and workers to come up on a loaded machine
RUN_TIMEOUT = 240  # s, for one `vsexp run`


@dataclass
class Cluster:
    address: str
    groups: list[int]  # process groups of the scheduler and the workers
    workers: dict[str, subprocess.Popen]  # by worker name
    client: distributed.Client  # the test's own view of the scheduler


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL the process group `proc` leads (a worker's nanny and its worker process)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


@contextlib.contextmanager
def dask_cluster(logs: Path, **env: str) -> Iterator[Cluster]:
    """A `dask scheduler` and two `dask worker`s (one thread each, names w0 and w1) on a free
    loopback port, each in its own process group, killed on exit. `env`: extra environment of the
    scheduler, e.g. Dask config. The processes get no PYTHONPATH, so they import vsexp as
    installed in the environment."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    base = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    logs.mkdir(parents=True, exist_ok=True)
    procs: list[subprocess.Popen] = []
    client = None

    def start(name: str, args: list[str], extra: dict[str, str]) -> subprocess.Popen:
        with open(logs / f"{name}.log", "w") as log:
            proc = subprocess.Popen([str(DASK), *args], env={**base, **extra}, cwd=logs,
                                    stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        procs.append(proc)
        return proc

    try:
        # without --dashboard-address, Dask's HTTP servers (metrics, health) listen on 0.0.0.0
        loopback = ["--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
        start("scheduler", ["scheduler", "--port", str(port), *loopback], env)
        workers = {name: start(name, ["worker", address, "--name", name, "--nthreads", "1",
                                      *loopback], {})
                   for name in ("w0", "w1")}
        client = distributed.Client(address, timeout=START_TIMEOUT)
        client.wait_for_workers(2, timeout=START_TIMEOUT)
        yield Cluster(address, [p.pid for p in procs], workers, client)
    finally:
        if client is not None:
            client.close(timeout=10)
        for proc in procs:  # every group first, so that one slow exit cannot spare another
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
        for proc in procs:
            proc.wait(timeout=30)


def _run(args: list[str], **env: str) -> tuple[int, str, float]:
    t0 = time.monotonic()
    proc = cli_process(args, **env)
    try:
        out = proc.communicate(timeout=RUN_TIMEOUT)[0]
    finally:
        proc.kill()
        proc.wait()
    return proc.returncode, out, time.monotonic() - t0


def _group(proc: psutil.Process) -> int | None:
    try:
        return os.getpgid(proc.pid)
    except ProcessLookupError:
        return None


def _chunk_of(key: object) -> str | None:
    """The chunk id in the key of a vsexp task (`vsexp-<chunk id>-<pid>-<ns>`), else None."""
    parts = str(key).split("-")
    return "-".join(parts[1:3]) if parts[0] == "vsexp" and len(parts) == 5 else None


def _manifest(results: Path, name: str) -> dict:
    return manifest_as_read(results / name / "manifest.json") or {"chunks": {}}


def _wait_for_w0(proc, cluster, names: dict, results: Path, name: str, stored: int
                 ) -> tuple[list[str], list[str]]:
    """Poll a running `vsexp run` on `cluster` until at least `stored` chunks of experiment
    `name` are stored and worker w0 holds one: (the stored chunks, the chunks w0 holds)."""
    deadline = time.monotonic() + RUN_TIMEOUT
    while True:
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "the run did not get going"
        done = [c for c, e in _manifest(results, name)["chunks"].items() if e["state"] == "done"]
        on_w0 = [_chunk_of(k) for a, keys in cluster.client.processing().items()
                 for k in keys if names.get(a) == "w0" and _chunk_of(k)]
        if len(done) >= stored and on_w0:
            return done, on_w0
        time.sleep(0.02)


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


# --- a real scheduler and workers ----------------------------------------------------------------


def test_scheduler_and_two_worker_processes_store_the_rows_of_a_local_run(sweep, baseline,
                                                                          tmp_path):
    with dask_cluster(tmp_path / "logs") as cluster:
        # the workers are separate processes that import this checkout's vsexp (not a copy)
        specs = cluster.client.run(importlib.util.find_spec, "vsexp")
        assert sorted(specs) == sorted(cluster.client.scheduler_info()["workers"])
        assert {Path(s.origin).resolve() for s in specs.values()} == {
            (ROOT / "vsexp" / "__init__.py").resolve()}
        # ... listening on loopback alone
        listening = [c.laddr for p in psutil.process_iter() if _group(p) in cluster.groups
                     for c in p.net_connections("inet") if c.status == psutil.CONN_LISTEN]
        assert len(listening) >= 5 and {a.ip for a in listening} == {"127.0.0.1"}, listening
        # ... each in the process group of the `dask worker` of its name (so a kill hits it)
        names = {a: w["name"] for a, w in cluster.client.scheduler_info()["workers"].items()}
        groups = {names[a]: os.getpgid(pid) for a, pid in cluster.client.run(os.getpid).items()}
        assert groups == {n: p.pid for n, p in cluster.workers.items()}

        with distributed.get_task_stream(client=cluster.client) as stream:
            code, out, _ = _run(["run", str(sweep), "--results", str(tmp_path / "r"), "-q",
                                 "--chunk-size", "2", "--scheduler", cluster.address])
        assert code == 0, out
        ran_on = {t["worker"] for t in stream.data if str(t["key"]).startswith("vsexp-")}
    assert "t_sweep: 16 episodes run, 0 already stored, 0 chunks failed" in out
    assert len(ran_on) == 2, "both workers should have run chunks"
    assert_same_results(frames(tmp_path / "r", "t_sweep"), baseline)
    session = _manifest(tmp_path / "r", "t_sweep")["sessions"][-1]
    assert session["executor"] == "dask"


# 32 episodes of 1500 steps (eterm 0), two a chunk: 16 chunks, each long enough that a worker
# killed while the run is under way is killed in the middle of one
LONG = {"name": "t_kill", "niter": 1500, "repeats": 8, "eterm": 0.0}


@pytest.fixture(scope="module")
def long_sweep(tmp_path_factory):
    folder = tmp_path_factory.mktemp("long")
    path = write_sweep(folder, **LONG)
    res = runner.run(load_experiment(path), folder / "whole", chunk_size=32, workers=1)
    assert res.ok and res.ran == 32
    return path, frames(folder / "whole", "t_kill")


@pytest.mark.parametrize("allowed_failures", [3, 0], ids=["recomputed", "recorded_as_error"])
def test_worker_sigkilled_mid_chunk_then_resume_gives_the_uninterrupted_rows(
        long_sweep, tmp_path, allowed_failures):
    # Dask recomputes a task whose worker died unless that happened more than `allowed-failures`
    # times (default 3): with 3 the chunk is recomputed on the other worker, with 0 it fails at
    # once (KilledWorker) and is stored as `error`, and the next run reruns it
    path, whole = long_sweep
    results = tmp_path / "r"
    args = ["run", str(path), "--results", str(results), "-q", "--chunk-size", "2"]
    config = {"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": str(allowed_failures)}
    with dask_cluster(tmp_path / "logs", **config) as cluster:
        names = {a: w["name"] for a, w in cluster.client.scheduler_info()["workers"].items()}
        proc = cli_process([*args, "--scheduler", cluster.address])
        try:
            with distributed.get_task_stream(client=cluster.client) as stream:
                # until 2 chunks are stored and w0 is in the middle of one
                done, on_w0 = _wait_for_w0(proc, cluster, names, results, "t_kill", 2)
                _kill(cluster.workers["w0"])
                out = proc.communicate(timeout=RUN_TIMEOUT)[0]
        finally:
            proc.kill()
            proc.wait()
        assert len(done) < 16, "the kill came after the run"
        assert "Traceback" not in out
        chunks = _manifest(results, "t_kill")["chunks"]
        failed = {c: e["message"] for c, e in chunks.items() if e["state"] == "error"}
        finished = {_chunk_of(t["key"]): names.get(t["worker"]) for t in stream.data
                    if t.get("status", "OK") == "OK" and _chunk_of(t["key"])}
        if allowed_failures:
            assert proc.returncode == 0, out
            assert not failed and "32 episodes run, 0 already stored, 0 chunks failed" in out
            # the chunk w0 was running when it was killed was computed again, by w1
            assert "w1" in {finished.get(c) for c in on_w0}, (on_w0, finished)
        else:
            assert proc.returncode == 1, out
            # the chunk w0 was running, and perhaps the one queued behind it on w0
            assert 1 <= len(failed) <= 2 and set(failed) <= set(on_w0), (failed, on_w0)
            assert all("KilledWorker" in m for m in failed.values()), failed
            assert all(e["state"] == "done" for c, e in chunks.items() if c not in failed)

        # a second run on what is left of the cluster resumes to the uninterrupted rows
        code, again, _ = _run([*args, "--scheduler", cluster.address])
    assert code == 0, again
    if failed:
        assert (f"resuming: {16 - len(failed)} of 16 chunks stored, running {len(failed)} "
                f"({2 * len(failed)} episodes, {len(failed)} that failed before)") in again
    else:
        assert "nothing to do: all 16 chunks are stored" in again
    assert_same_results(frames(results, "t_kill"), whole)


def test_scheduler_killed_mid_run_fails_the_rest_in_one_line_each_then_resumes(long_sweep,
                                                                             tmp_path):
    path, whole = long_sweep
    results = tmp_path / "r"
    args = ["run", str(path), "--results", str(results), "-q", "--chunk-size", "2"]
    with dask_cluster(tmp_path / "logs") as cluster:
        proc = cli_process([*args, "--scheduler", cluster.address])
        try:
            deadline = time.monotonic() + RUN_TIMEOUT
            while sum(e["state"] == "done"
                      for e in _manifest(results, "t_kill")["chunks"].values()) < 2:
                assert proc.poll() is None, proc.communicate()[0]
                assert time.monotonic() < deadline, "the run did not get going"
                time.sleep(0.02)
            os.killpg(cluster.groups[0], signal.SIGKILL)  # the scheduler
            t0 = time.monotonic()
            out = proc.communicate(timeout=RUN_TIMEOUT)[0]
            seconds = time.monotonic() - t0
        finally:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, out
    assert seconds < runner.DEFAULT_DASK_TIMEOUT + 30
    manifest = _manifest(results, "t_kill")
    failed = [e["message"] for e in manifest["chunks"].values() if e["state"] == "error"]
    assert manifest["state"] == "failed" and 1 <= len(failed) <= 14
    # pending chunks are cancelled as the connection is lost (one being fetched at that moment
    # fails with the closed connection instead); each says why in one line
    assert all("\n" not in m for m in failed), failed
    assert any("scheduler-connection-lost" in m for m in failed), failed
    # what it will do, the summary, and one line per failed chunk (as it fails, and at the end)
    assert "Traceback" not in out and len(out.splitlines()) == 2 + 2 * len(failed), out

    again = runner.run(load_experiment(path), results, workers=2)
    assert again.ok and again.ran == 2 * len(failed)
    assert_same_results(frames(results, "t_kill"), whole)


# --- an unreachable scheduler --------------------------------------------------------------------


def test_unreachable_scheduler_one_line_exit_2_and_the_stored_experiment_untouched(
        sweep, tmp_path):
    # a stored experiment with a failed chunk, which a run that went ahead would rewrite
    results = tmp_path / "r"
    stored = runner.run(load_experiment(sweep), results, chunk_size=5, workers=1,
                        worker=faulty(raise_=["000-00001"]))
    assert [c for c, _ in stored.failed] == ["000-00001"]
    before = _tree(results)

    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    code, out, seconds = _run(["run", str(sweep), "--results", str(results), "-q",
                               "--scheduler", address])
    assert code == 2, out
    # the reason is Dask's last attempt: refused, or still trying when the time was up
    assert re.fullmatch(f"error: cannot reach the Dask scheduler {address} within 10 s "
                        r"\((Connection refused|no answer)\); is `dask scheduler` running "
                        r"there\? \(VSEXP_DASK_TIMEOUT sets the wait\)\n", out), out
    assert seconds < runner.DEFAULT_DASK_TIMEOUT + 30
    assert _tree(results) == before  # byte-identical, and no lock or temporary file left


def test_unreachable_scheduler_leaves_no_trace_of_a_new_experiment(sweep, tmp_path):
    # the run connects before it takes the lock or writes a manifest: an experiment that never
    # started has nothing to resume, so nothing is left for `vsexp ls` to list
    results = tmp_path / "r"
    address = f"tcp://127.0.0.1:{_free_port()}"
    code, out, seconds = _run(["run", str(sweep), "--results", str(results), "-q",
                               "--scheduler", address], **{runner.DASK_TIMEOUT_ENV: "1.5"})
    assert code == 2, out
    assert len(out.splitlines()) == 1 and "Traceback" not in out
    assert out.startswith(f"error: cannot reach the Dask scheduler {address} within 1.5 s")
    assert seconds < 1.5 + 30
    assert not results.exists()


@pytest.mark.parametrize("value", ["soon", "0", "-1", "inf", "nan"])
def test_a_bad_dask_timeout_is_one_clear_error_before_anything_is_written(sweep, tmp_path,
                                                                          monkeypatch, value):
    monkeypatch.setenv(runner.DASK_TIMEOUT_ENV, value)
    with pytest.raises(VsexpError, match=f"VSEXP_DASK_TIMEOUT='{value}': expected a number"):
        runner.run(load_experiment(sweep), tmp_path, executor="dask",
                   scheduler="tcp://127.0.0.1:1")
    assert not list(tmp_path.iterdir())


def test_a_scheduler_address_that_is_not_one_is_reported_at_once(sweep, tmp_path):
    code, out, _ = _run(["run", str(sweep), "--results", str(tmp_path), "-q",
                         "--scheduler", "foo://127.0.0.1:1"])
    assert code == 2 and out.startswith("error: --scheduler foo://127.0.0.1:1: unknown address "
                                        "scheme 'foo'"), out
    assert len(out.splitlines()) == 1 and not list(tmp_path.iterdir())



def test_the_wait_for_an_unreachable_scheduler_is_the_stated_timeout(sweep, tmp_path,
                                                                     monkeypatch):
    monkeypatch.setenv(runner.DASK_TIMEOUT_ENV, "1")
    t0 = time.monotonic()
    with pytest.raises(VsexpError, match="within 1 s"):
        runner.run(load_experiment(sweep), tmp_path, executor="dask",
                   scheduler=f"tcp://127.0.0.1:{_free_port()}")
    assert 1 <= time.monotonic() - t0 < 6
    assert not list(tmp_path.iterdir())


def test_force_with_an_unreachable_scheduler_discards_nothing(sweep, tmp_path, monkeypatch):
    # --force clears the stored results under the lock, so the scheduler must answer first
    stored = runner.run(load_experiment(sweep), tmp_path, workers=1)
    assert stored.ok
    before = _tree(tmp_path)
    monkeypatch.setenv(runner.DASK_TIMEOUT_ENV, "1")
    with pytest.raises(VsexpError, match="cannot reach the Dask scheduler"):
        runner.run(load_experiment(sweep), tmp_path, executor="dask", force=True,
                   scheduler=f"tcp://127.0.0.1:{_free_port()}")
    assert _tree(tmp_path) == before
