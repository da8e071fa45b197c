"""Fixtures shared by the runner and Dask tests: one small sweep and its uninterrupted results.

Each test process computes with one BLAS thread, as every engine process does
(`vsexp.run.threads`): `make test` runs the suite in two processes on two cores, where BLAS
pools of two threads each would only fight over them. Set here, before numpy is imported."""

from vsexp.run.threads import single_threaded

single_threaded()

import pytest  # noqa: E402
from runner_helpers import baseline_frames, write_sweep  # noqa: E402


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    return write_sweep(tmp_path_factory.mktemp("exp"))


@pytest.fixture(scope="module")
def baseline(sweep, tmp_path_factory):
    return baseline_frames(sweep, tmp_path_factory.mktemp("baseline"))
