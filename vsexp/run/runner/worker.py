"""What a worker runs for one chunk (`execute_chunk`): the engine over its episodes, its runs
and traces as Arrow tables (a summary-only chunk's stored by the worker itself where the task
says where), its peak memory; and a failed chunk's rows."""

from __future__ import annotations

import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from vsexp.store import store as st


@dataclass
class ChunkTask:
    """Everything a worker needs to run one chunk: its episodes as columns (numpy arrays, poses
    as matrices; `sweep.EpisodeChunk`), the swept columns the runs table stores, and its schema.
    Plain data: it pickles as a few buffers, without the experiment."""

    chunk_id: str
    chunk: Any  # sweep.EpisodeChunk
    columns: list[str]
    schema: pa.Schema
    store: tuple[str, str] | None = None
    """(results folder, experiment name) where the worker stores a summary-only chunk's runs
    part itself, written atomically, and returns only what the parent records: the parent then
    neither receives nor writes the table (for local workers, which are killed before the
    parent stores a timed-out chunk's error rows, and for chunks run in the parent). A chunk
    with a history returns its tables, as for None: writing a traces part would add about
    1.5 copies of the history to the worker's peak, beyond what the plan counts for it
    (`memory.WORKER_COPIES`). None: the tables are returned (Dask: a cancelled task may still
    be running)."""
    meta: dict[str, Any] | None = None
    """The parts' vsexp metadata (`store.with_metadata`), where the worker stores them."""

    def runs_table(self, columns: dict[str, Any]) -> pa.Table:
        """The chunk's runs part: its key and swept columns as stored
        (`EpisodeChunk.stored_columns`), then every other column of the schema from `columns`
        (name -> len(chunk) values), a name it lacks null.
        Converted as `pa.Table.from_pandas` converts a frame (pandas' nulls, NaN and None, are
        Arrow nulls), without building one."""
        stored = self.chunk.stored_columns(self.columns)
        n = len(self.chunk)
        arrays = []
        for f in self.schema:
            values = stored.get(f.name, columns.get(f.name))
            arrays.append(pa.nulls(n, f.type) if values is None else
                          values.cast(f.type) if isinstance(values, pa.Array) else
                          pa.array(values, type=f.type, from_pandas=True))
        return pa.Table.from_arrays(arrays, schema=self.schema)


@dataclass
class ChunkOutput:
    """A worker's answer: the chunk's runs and traces tables, or what went wrong."""

    chunk_id: str
    runs: pa.Table | None = None
    traces: pa.Table | None = None
    seconds: float = 0.0
    error: str | None = None
    detail: str | None = None
    warnings: list[str] = field(default_factory=list)
    """numpy's warnings while the engine ran, one line each, once per distinct text."""
    peak_mib: float | None = None
    """The worker process's peak resident memory so far (MiB; None where not known)."""
    steps: int = 0
    """The episode-steps the runs table records (its `steps` summed)."""
    stored: bool = False
    """Whether the worker stored the parts itself (`ChunkTask.store`): runs and traces are None."""
    traces_stored: bool = False
    """Whether it stored a traces part (where `stored`)."""
    stop: str | None = None
    """Why the worker could not store the parts (a full disk): the run stops, as when the parent
    cannot write (the chunk is not recorded, so a resumed run computes it again)."""


def execute_chunk(task: ChunkTask) -> ChunkOutput:
    """Run one chunk through the engine and build its tables; never raises (errors are returned).

    Runs in a worker process.
    """
    t0 = time.perf_counter()
    try:
        from vsexp.run.batch import run_chunk

        table = task.chunk.table()
        # extreme but valid settings overflow in numpy: the parent reports each warning in one
        # line, rather than the worker printing it with its source line
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            result = run_chunk(table, task.chunk.seeds())
        runs = _runs_table(task, result.runs)
        traces = _traces_table(task, result.trace_table)
        del result
        steps = _steps(runs)
    except Exception as e:
        return ChunkOutput(task.chunk_id, seconds=time.perf_counter() - t0,
                           error=f"{type(e).__name__}: {e}", detail=traceback.format_exc())
    seconds = time.perf_counter() - t0
    said = list(dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught))
    if task.store is None or traces is not None:  # a history: the parent writes it (below)
        return ChunkOutput(task.chunk_id, runs, traces, seconds, warnings=said,
                           peak_mib=peak_rss_mib(), steps=steps)
    from vsexp.common.errors import VsexpError

    try:
        store_parts(st.Store(*task.store), task.chunk_id, runs, traces, task.meta or {})
    except VsexpError as e:
        return ChunkOutput(task.chunk_id, seconds=seconds, stop=str(e))
    return ChunkOutput(task.chunk_id, None, None, seconds, warnings=said,
                       peak_mib=peak_rss_mib(), steps=steps, stored=True,
                       traces_stored=traces is not None)


def store_parts(store: st.Store, chunk_id: str, runs: pa.Table, traces: pa.Table | None,
                meta: dict[str, Any]) -> None:
    """Write one finished chunk's runs part and its traces part (or remove a stale one where it
    has none), each atomically; the caller records the chunk in the manifest afterwards."""
    store.write_part("runs", chunk_id, st.with_metadata(runs, meta))
    if traces is not None:
        store.write_part("traces", chunk_id, st.with_metadata(traces, meta))
    else:
        store.remove_part("traces", chunk_id)


def _steps(runs: pa.Table) -> int:
    """The episode-steps a chunk's runs table records (its `steps` column summed)."""
    import pyarrow.compute as pc

    total = pc.sum(runs["steps"]).as_py()
    return int(total or 0)


def peak_rss_mib() -> float | None:
    """This process's peak resident memory in MiB (Linux's VmHWM), None where unknown."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return None


def _runs_table(task: ChunkTask, metrics: pd.DataFrame) -> pa.Table:
    if len(metrics) != len(task.chunk):
        raise RuntimeError(f"engine returned {len(metrics)} rows for {len(task.chunk)} episodes")
    names = [n for n, _ in st.RUN_METRICS if n != "message"]
    missing = [n for n in names if n not in metrics.columns]
    if missing:
        raise RuntimeError(f"engine summary lacks columns {missing}")
    return task.runs_table({n: metrics[n].to_numpy() for n in names})


def _traces_table(task: ChunkTask, traces: pa.Table) -> pa.Table | None:
    """The chunk's traces part: `tables.history_table`'s columns, `episode` (a position in the
    chunk) replaced by the episode's id; Arrow to Arrow, no per-row objects."""
    if traces is None or len(traces) == 0:
        return None
    schema = st.traces_schema()
    ids = np.asarray(task.chunk.keys["episode_id"])
    episode = traces["episode"].to_numpy()
    traces = traces.append_column("episode_id", pa.array(ids[episode], pa.string()))
    return pa.Table.from_arrays([traces[n].cast(f.type) for n, f in zip(schema.names, schema,
                                                                         strict=True)],
                                schema=schema)


def _error_table(task: ChunkTask, message: str) -> pa.Table:
    """A runs part for a failed chunk: its episodes with status `error` and the message (every
    metric null)."""
    n = len(task.chunk)
    return task.runs_table({"status": np.full(n, "error", dtype=object),
                            "message": np.full(n, message, dtype=object)})



Worker = Callable[[ChunkTask], ChunkOutput]
"""What a worker process runs for each chunk: `execute_chunk`, or (in tests) a module-level
wrapper of it that fails on purpose; it reaches the worker processes pickled by reference."""
