"""Fixtures shared by the runner and Dask tests: one small sweep and its uninterrupted results."""

import pytest
from runner_helpers import baseline_frames, write_sweep


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    return write_sweep(tmp_path_factory.mktemp("exp"))


@pytest.fixture(scope="module")
def baseline(sweep, tmp_path_factory):
    return baseline_frames(sweep, tmp_path_factory.mktemp("baseline"))
