"""`--chunk-timeout` on Dask (issue 21, item 16): a real `dask scheduler` and two workers, one of
them SIGSTOPped while the run is under way. The run no longer hangs: each chunk still out after
its limit is cancelled and stored as `error`, the rest is stored, and a second run, with the
worker continued, resumes to the uninterrupted rows."""

from __future__ import annotations

import os
import signal
import time

from runner_helpers import assert_same_results, cli_process, frames, write_sweep
from test_dask_scheduler import RUN_TIMEOUT, _manifest, _run, _wait_for_w0, dask_cluster

from vsexp.config.spec import load_experiment
from vsexp.run import runner

LIMIT = 4  # s: --chunk-timeout; a chunk of 2 episodes x 1500 steps takes well under a second


def test_a_sigstopped_dask_worker_times_its_chunks_out_and_the_run_ends(tmp_path):
    path = write_sweep(tmp_path, name="t_stop", niter=1500, repeats=8, eterm=0.0)
    whole = tmp_path / "whole"
    assert runner.run(load_experiment(path), whole, chunk_size=32, workers=1).ok
    results = tmp_path / "r"
    args = ["run", str(path), "--results", str(results), "-q", "--chunk-size", "2"]
    with dask_cluster(tmp_path / "logs") as cluster:
        names = {a: w["name"] for a, w in cluster.client.scheduler_info()["workers"].items()}
        proc = cli_process([*args, "--chunk-timeout", str(LIMIT), "--scheduler",
                            cluster.address])
        stopped = False
        try:
            _wait_for_w0(proc, cluster, names, results, "t_stop", 1)  # a chunk stored, w0 busy
            os.killpg(cluster.workers["w0"].pid, signal.SIGSTOP)
            stopped = True
            t0 = time.monotonic()
            out = proc.communicate(timeout=RUN_TIMEOUT)[0]
            seconds = time.monotonic() - t0
        finally:
            proc.kill()
            proc.wait()
            if stopped:
                os.killpg(cluster.workers["w0"].pid, signal.SIGCONT)
        assert proc.returncode == 1, out
        assert "Traceback" not in out
        chunks = _manifest(results, "t_stop")["chunks"]
        failed = {c: e["message"] for c, e in chunks.items() if e["state"] == "error"}
        assert failed, out
        assert all("timed out after 4 s" in m for m in failed.values()), failed
        assert all(e["state"] in ("done", "error") for e in chunks.values()), chunks
        # every failed chunk waited its limit once, the others ran on w1 meanwhile
        assert seconds < RUN_TIMEOUT, seconds
        code, again, _ = _run([*args, "--scheduler", cluster.address])
    assert code == 0, again
    assert f"running {len(failed)} ({2 * len(failed)} episodes" in again, again
    assert_same_results(frames(results, "t_stop"), frames(whole, "t_stop"))
