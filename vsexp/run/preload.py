"""What the fork server loads once, so that every worker forked from it starts warm: the worker's
modules (`runner`, `batch`: the engine and every law's feature code) and every compiled kernel
they declare, loaded from numba's disk cache (`kernels.load_kernels`; a process that runs a
chunk itself loads only the kernels it calls). Imported by the fork server alone
(`pool.VSEXP_WORKER_MODULES`)."""

from __future__ import annotations

from vsexp.geometry import kernels
from vsexp.run import batch, runner  # noqa: F401  (imported for the workers)

kernels.load_kernels()
