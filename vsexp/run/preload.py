"""What the fork server loads once, so that every worker forked from it starts warm: the worker's
modules (`runner`, `batch`: the engine and every law's feature code), the modules they import
only on first use (scipy's rotations, which `se3` imports where a pose is first converted, and
pyarrow's pandas conversion), so that no worker pays those imports in its first chunk, and every
compiled kernel they declare that numba's disk cache holds (`jit.load_cached_kernels`: it
compiles none; a worker compiles a kernel only when a call pays for it, `vsexp.geometry.jit`).
Imported by the fork server alone (`pool.VSEXP_WORKER_MODULES`).

The collector is off meanwhile: these imports make about a million objects that live as long as
the server and its workers, and collecting them again and again finds nothing (a tenth of the
time); they are then frozen (`gc.freeze`), so no later collection walks them either."""

from __future__ import annotations

import gc

gc.disable()
try:
    import pyarrow.pandas_compat  # noqa: F401  (the workers' tables: `runner._runs_table`)
    import scipy.spatial.transform  # noqa: F401  (the workers' poses: `se3`)

    from vsexp.control import registry
    from vsexp.geometry import jit
    from vsexp.run import batch, runner  # noqa: F401  (imported for the workers)

    registry.import_all()  # the laws' compiled code, which they import where they use it
    jit.load_cached_kernels()
finally:
    gc.freeze()
    gc.enable()
