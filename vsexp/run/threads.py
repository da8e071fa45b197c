"""One BLAS thread per engine process: in every worker, and in the `vsexp` process where it runs
chunks itself, so that a chunk computes the same wherever it runs. Several engine processes
share the cores; BLAS thread pools in each would only fight over them."""

from __future__ import annotations

import os

WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""The BLAS settings of an engine process, where the user has not set them."""


def engine_env() -> dict[str, str]:
    """WORKER_ENV with the user's own values kept."""
    return {k: os.environ.get(k) or v for k, v in WORKER_ENV.items()}


def single_threaded() -> None:
    """Give this process the workers' BLAS settings (`engine_env`). BLAS reads them when numpy
    loads it: call this before numpy is imported."""
    os.environ.update(engine_env())
