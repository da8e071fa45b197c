"""What a worker runs for one chunk (`execute_chunk`): the engine over its episodes, its runs
and traces as Arrow tables, its peak memory; and a failed chunk's rows."""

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
    except Exception as e:
        return ChunkOutput(task.chunk_id, seconds=time.perf_counter() - t0,
                           error=f"{type(e).__name__}: {e}", detail=traceback.format_exc())
    said = list(dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught))
    return ChunkOutput(task.chunk_id, runs, traces, time.perf_counter() - t0, warnings=said,
                       peak_mib=peak_rss_mib())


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
