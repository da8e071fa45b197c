"""The Dask executor on a real two-worker LocalCluster of processes: same rows as the local pool,
failures isolated to their chunk, and resume across executors."""

from __future__ import annotations

import logging

import pytest
from runner_helpers import assert_same_results, frames, write_sweep

from vsexp import runner
from vsexp.spec import load_experiment

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    return write_sweep(tmp_path_factory.mktemp("exp"))


@pytest.fixture(scope="module")
def baseline(sweep, tmp_path_factory):
    results = tmp_path_factory.mktemp("local")
    res = runner.run(load_experiment(sweep), results, chunk_size=16)
    assert res.ok
    return frames(results, "t_sweep")


def test_dask_local_cluster_stores_the_rows_of_the_local_pool(sweep, baseline, tmp_path):
    res = runner.run(load_experiment(sweep), tmp_path, chunk_size=5, workers=2, executor="dask")
    assert res.ok and res.ran == 16
    assert_same_results(frames(tmp_path, "t_sweep"), baseline)
    session = res.store.read_manifest()["sessions"][-1]
    assert session["executor"] == "dask" and session["workers"] == 2


def test_dask_scheduler_failure_isolated_then_resumed_by_the_local_pool(sweep, baseline,
                                                                        tmp_path, monkeypatch):
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)
    try:
        monkeypatch.setenv(runner.FAULT_ENV, "raise:001-00001")
        res = runner.run(load_experiment(sweep), tmp_path, chunk_size=3, executor="dask",
                         scheduler=cluster.scheduler_address)
        assert [cid for cid, _ in res.failed] == ["001-00001"] and res.ran == 13
        assert "fault injected" in res.failed[0][1]
    finally:
        cluster.close()
    monkeypatch.delenv(runner.FAULT_ENV)
    res = runner.run(load_experiment(sweep), tmp_path, workers=2)
    assert res.ok and res.ran == 3
    assert_same_results(frames(tmp_path, "t_sweep"), baseline)
