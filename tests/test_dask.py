"""The Dask executor on a real two-worker LocalCluster of processes: same rows as the local pool,
an exception or a killed worker isolated to its chunk, and resume across executors."""

from __future__ import annotations

import contextlib
import logging
import socket
import warnings

import dask
import distributed
from faults import faulty
from runner_helpers import assert_same_results, frames

from vsexp.config.spec import load_experiment
from vsexp.run import runner


def test_dask_local_cluster_stores_the_rows_of_the_local_pool(sweep, baseline, tmp_path):
    # the cluster takes no fixed port: with 8787 (Dask's default) taken, there is no warning
    with socket.socket() as taken, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with contextlib.suppress(OSError):  # if it is taken already, all the better
            taken.bind(("127.0.0.1", 8787))
            taken.listen()
        res = runner.run(load_experiment(sweep), tmp_path, chunk_size=5, workers=2,
                         executor="dask")
    assert not [w for w in caught if "already in use" in str(w.message)]
    assert res.ok and res.ran == 16
    assert_same_results(frames(tmp_path, "t_sweep"), baseline)
    session = res.store.read_manifest().sessions[-1]
    assert session["executor"] == "dask" and session["workers"] == 2


def test_dask_exception_and_killed_worker_isolated_then_resumed_by_the_local_pool(sweep, baseline,
                                                                        tmp_path):
    # a task whose worker dies is not retried: it fails at once (and so may a task queued on the
    # same worker; the next run reruns whatever failed)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=logging.ERROR)
    try:
        res = runner.run(load_experiment(sweep), tmp_path, chunk_size=3, executor="dask",
                         scheduler=cluster.scheduler_address,
                         worker=faulty(raise_=["001-00001"], kill=["000-00000"]))
        failed = dict(res.failed)
        assert "fault injected" in failed["001-00001"]
        assert "KilledWorker" in failed["000-00000"]
        sizes = {c: e.episodes for c, e in res.store.read_manifest().chunks.items()}
        assert len(failed) < 6 and res.ran == 16 - sum(sizes[c] for c in failed)
    finally:
        cluster.close()
    again = runner.run(load_experiment(sweep), tmp_path, workers=2)
    assert again.ok and again.ran == 16 - res.ran
    assert_same_results(frames(tmp_path, "t_sweep"), baseline)
