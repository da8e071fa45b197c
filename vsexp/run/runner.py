"""Run an experiment's episodes in chunks on worker processes, storing each chunk as it finishes.

The episode table from `sweep.expand` is split by structural group and cut into chunks of at most
`chunk_size` episodes, in episode order. A chunk is one `batch.run_chunk` call in a worker; its
id (`<group ordinal>-<chunk ordinal>`) depends only on the table, the chunk size and `--limit`,
never on the number of workers or the executor, so a later run can tell which chunks are stored.

Each episode draws from its own seed, so stored rows do not depend on how episodes were batched,
which worker ran them, or where a run was interrupted and resumed. A failure in one chunk (an
exception, its worker process dying, or its worker still busy when the chunk's time limit passes)
marks that chunk's episodes `error` and the others go on.

A run that leaves the number of workers to vsexp (the command line without --workers and
--chunk-timeout) and has little to compute (`runs_here`: chunks bounded by 30 s together) runs
them in this process instead, one after the other, through the very call a worker makes
(`execute_chunk`), so its rows, parts, manifest and error handling are a worker's; its session
records 0 workers. It gives up what only a separate process gives: a time limit, and surviving
a crash of the engine.
"""

from __future__ import annotations

import contextlib
import math
import os
import shlex
import socket
import subprocess
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

import vsexp
from vsexp.common.errors import VsexpError
from vsexp.run.progress import Progress
from vsexp.store import store as st
from vsexp.store.manifest import ChunkRecord, ChunkState, Layout, Manifest, RunState

MAX_CHUNK_SIZE = 8192
"""The default chunk's most episodes: where the engine's cost per episode-step has flattened
(README, Performance), so the chunk's fixed costs (its tables, the engine's per-step Python)
are spread over many episodes."""
MIN_CHUNK_SIZE = 256
"""The default chunk's fewest episodes (unless memory needs fewer): a small sweep is one chunk."""
CHUNKS_MULTIPLE = 4
"""A default layout cuts the sweep into a multiple of this many chunks of nearly equal size, so
1, 2 or 4 workers finish together (the layout may not depend on the number of workers)."""
CHUNK_MEMORY_BYTES = 64 * 2**20
"""What the default chunk's arrays may take (`chunk_bytes_per_episode`); the worker holds a few
copies of them (the engine's arrays, the long-form traces, Arrow, the pickle sent back), so
this keeps a worker's peak well under 1 GiB however large the sweep."""
ENGINE_VALUES_PER_FEATURE = 40
"""Arrays of one value per feature and episode the engine holds at once (features, errors, the
interaction matrix's six columns and its products): a rough allowance."""
DEFAULT_MAX_TRACE_GB = 50.0  # a plan whose traces could exceed this is refused (--max-trace-gb)
WORKER_BASE_BYTES = 512 * 2**20
"""A worker's resident memory before its chunk's own arrays: the interpreter, numpy, pandas,
Arrow, the compiled kernels (about 250-400 MiB measured; `tests/test_worker_memory.py`)."""
WORKER_COPIES = 3
"""Copies of a chunk's arrays a worker holds at its peak (`chunk_bytes_per_episode` counts one):
the engine's history (its poses as matrices, more than the stored row), the Arrow table built
from it, and the pickle of that table sent back to the runner."""
MAX_WORKER_BYTES = 8 * 2**30
"""A plan whose largest chunk's worker could exceed this (`worker_peak_bytes`) is refused."""
KEY_COLUMNS = ("episode_id", "episode_index", "seed", "group")

WORKERS_PER_CPU = 4
"""--workers may be at most this many times the CPUs available: more only adds processes that
fight over the cores (and each holds the engine in memory)."""
CHUNK_TIMEOUT_FLOOR_S = 300.0
"""The shortest default time limit of a chunk: covers a worker's start-up on a loaded machine."""
STEP_BOUND_S = 5e-3
STEP_BOUND_PER_VALUE_S = 1e-5
"""A generous bound on one episode-step's time: STEP_BOUND_S, plus STEP_BOUND_PER_VALUE_S for
each feature value (photometric features have thousands). The engine takes 1-300 us per
episode-step for point features and about 4 ms for 64 x 64 photometric ones at B = 1."""

_PACKAGES = ("numpy", "scipy", "pandas", "pyarrow", "click", "duckdb", "dask", "distributed")


@dataclass(frozen=True)
class Chunk:
    """One engine batch: positions `rows` of the episode table, all of one structural group."""

    id: str
    group: str
    rows: np.ndarray

    @property
    def size(self) -> int:
        return len(self.rows)


@dataclass
class Plan:
    """What a run of an experiment would do, worked out without running anything."""

    exp: Any
    store: st.Store
    episodes: pd.DataFrame
    total_episodes: int
    swept: list[str]
    chunks: list[Chunk]
    chunk_size: int
    limit: int | None
    manifest: Manifest | None
    conflict: str | None
    stored: set[str] = field(default_factory=set)
    failed: set[str] = field(default_factory=set)
    step_bounds: dict[str, tuple[int, float]] = field(default_factory=dict)
    """Per group: (its most steps, a bound on one episode-step's seconds); `default_chunk_timeout`
    fills it, once per group rather than once per chunk."""

    @property
    def groups(self) -> int:
        return len({c.group for c in self.chunks})

    def n_values(self, key: str) -> int:
        """How many distinct values a parameter column takes in this plan (sorting, which is
        much faster than hashing millions of floats)."""
        if key not in self.episodes:  # a pose built of parts: the plan holds no text of it
            from vsexp.config.sweep import expansion

            return expansion(self.exp).n_poses(key, self.episodes["episode_index"].to_numpy())
        col = self.episodes[key]
        if isinstance(col.dtype, pd.CategoricalDtype):
            return int(col.nunique())
        return len(np.unique(col.to_numpy()))

    def todo(self) -> list[Chunk]:
        """Chunks a run would compute: those not stored."""
        return [c for c in self.chunks if c.id not in self.stored]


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


@dataclass
class RunResult:
    """What a run did, for the summary line and the exit code."""

    store: st.Store
    episodes: int
    skipped: int
    ran: int
    failed: list[tuple[str, str]]
    seconds: float

    @property
    def ok(self) -> bool:
        return not self.failed


# --- planning -------------------------------------------------------------------------------------


def subset(n: int, limit: int | None) -> np.ndarray:
    """Positions of a deterministic subset of `limit` episodes spread evenly over `n`."""
    if limit is None or limit >= n:
        return np.arange(n)
    if limit < 1:
        raise VsexpError(f"--limit must be at least 1 (got {limit})")
    return (np.arange(limit) * n) // limit


def make_chunks(episodes: pd.DataFrame, chunk_size: int) -> list[Chunk]:
    """Cut the episode table into chunks: groups in order of first appearance, episodes in table
    order within a group, at most `chunk_size` each."""
    if chunk_size < 1:
        raise VsexpError(f"--chunk-size must be at least 1 (got {chunk_size})")
    codes, uniques = pd.factorize(episodes["group"], sort=False)
    chunks = []
    for gi, g in enumerate(uniques):
        rows = np.flatnonzero(codes == gi)
        for k, start in enumerate(range(0, len(rows), chunk_size)):
            chunks.append(Chunk(f"{gi:03d}-{k:05d}", str(g), rows[start:start + chunk_size]))
    return chunks


def make_plan(exp: Any, results: str | Path = "results", chunk_size: int | None = None,
              limit: int | None = None, max_trace_gb: float = DEFAULT_MAX_TRACE_GB) -> Plan:
    """Expand `exp` and compare with what `results` holds for it. Refuses a plan whose traces
    could take more than `max_trace_gb` GB (`estimate_bytes`)."""
    from vsexp.config.sweep import expansion

    ex = expansion(exp)  # rows are made a chunk at a time (`_Tasks`): none are made here
    total = len(ex)
    if total == 0:
        raise VsexpError(f"{exp.path}: the sweep has no episodes")
    episodes = ex.frame(subset(total, limit), derived_text=False)
    swept = list(exp.sweep.columns())
    store = st.Store(results, exp.name)
    manifest = store.read_manifest()
    plan = Plan(exp, store, episodes, total, swept, [], 0, limit, manifest, None)
    if chunk_size is None:
        chunk_size = manifest.layout.chunk_size if manifest else default_chunk_size(plan)
    plan.chunk_size = chunk_size
    plan.chunks = make_chunks(episodes, chunk_size)
    _check_traces(plan, max_trace_gb)
    _check_worker_memory(plan)
    if manifest is None:
        return plan
    plan.conflict = _conflict(manifest, plan)
    if plan.conflict is None:
        for cid, info in manifest.chunks.items():
            if info.state is ChunkState.DONE and _part_ok(plan, cid, "runs") and (
                    not info.traces or _part_ok(plan, cid, "traces")):
                plan.stored.add(cid)
            elif info.state is ChunkState.ERROR:
                plan.failed.add(cid)
    return plan


def default_chunk_size(plan: Plan) -> int:
    """The chunk size of a new layout: the plan's episodes cut into a multiple of CHUNKS_MULTIPLE
    chunks of nearly equal size, at most MAX_CHUNK_SIZE and at least MIN_CHUNK_SIZE each, and
    never more episodes than CHUNK_MEMORY_BYTES holds (`chunk_bytes_per_episode`)."""
    n = len(plan.episodes)
    pieces = CHUNKS_MULTIPLE * -(-n // (CHUNKS_MULTIPLE * MAX_CHUNK_SIZE))
    size = max(MIN_CHUNK_SIZE, -(-n // pieces))
    return max(1, min(size, CHUNK_MEMORY_BYTES // chunk_bytes_per_episode(plan)))


def chunk_bytes_per_episode(plan: Plan) -> int:
    """A rough bound on one episode's share of a chunk's arrays in a worker: the engine's
    (ENGINE_VALUES_PER_FEATURE x 8 bytes a feature value) plus its recorded history (every
    recorded step as `estimate_bytes` counts it, plus its feature values, which that leaves out
    for intensities)."""
    values = _feature_values(plan, plan.episodes)
    engine = ENGINE_VALUES_PER_FEATURE * 8 * values
    n = max(1, len(plan.episodes))
    return int(engine + estimate_bytes(plan)[1] / n + 8 * values * _recorded_steps(plan))


def _recorded_steps(plan: Plan) -> int:
    history = str(_value(plan, "record.history"))
    if history == "none":
        return 0
    niter = int(_value(plan, "controller.niter", reduce=max))
    return niter if history == "full" else -(-niter // max(1, int(float(history))))


def _feature_values(plan: Plan, rows: pd.DataFrame) -> int:
    """The most values an episode of `rows` keeps a step: two a target point (the image points
    the engine tracks for every feature type), or more where its feature type measures more
    (`FeatureType.values_per_episode`, given each setting's largest value over `rows`)."""
    from vsexp.config.keys import n_target_points
    from vsexp.features.registry import feature_type

    keys = ("target.type", "target.n", "target.points")
    n_points = n_target_points({k: _value(plan, k, max, rows) for k in keys})
    values = 2 * n_points
    largest = _Largest(plan, rows)
    types = _value(plan, "controller.type", list, rows)  # a list if swept, else the base value
    for name in [types] if isinstance(types, str) else types:
        ft = feature_type(name)
        if ft is not None:
            values = max(values, ft.values_per_episode(largest, n_points))
    return values


class _Largest(Mapping):
    """Each setting's largest value over `rows` of the plan, read when asked for."""

    def __init__(self, plan: Plan, rows: pd.DataFrame) -> None:
        self._plan, self._rows = plan, rows

    def __getitem__(self, key: str) -> Any:
        return _value(self._plan, key, max, self._rows)

    def __iter__(self) -> Iterator[str]:
        return iter(self._plan.exp.base)

    def __len__(self) -> int:
        return len(self._plan.exp.base)


def _check_traces(plan: Plan, max_trace_gb: float) -> None:
    traces = estimate_bytes(plan)[1]
    if traces > max_trace_gb * 1e9:
        raise VsexpError(f"{plan.exp.path}: the traces of this run could take "
                         f"{traces / 1e9:,.0f} GB, more than the limit of {max_trace_gb:g} GB; "
                         "record fewer steps ([record] history = k, or 'none'), run a --limit "
                         "subset, or raise the limit with --max-trace-gb")


def worker_peak_bytes(plan: Plan) -> int:
    """A bound on the peak resident memory of the worker that runs the plan's largest chunk:
    WORKER_BASE_BYTES plus WORKER_COPIES of its arrays (`chunk_bytes_per_episode`, traces
    included). A real worker stays under it (`tests/test_worker_memory.py` measures one)."""
    largest = max((c.size for c in plan.chunks), default=0)
    return WORKER_BASE_BYTES + WORKER_COPIES * largest * chunk_bytes_per_episode(plan)


def _check_worker_memory(plan: Plan) -> None:
    need = worker_peak_bytes(plan)
    if need <= MAX_WORKER_BYTES:
        return
    largest = max(c.size for c in plan.chunks)
    fewer = ("" if largest == 1 else
             f", a smaller --chunk-size (its chunks hold {largest} episodes)")
    raise VsexpError(f"{plan.exp.path}: a chunk of this run could need {need / 2**30:,.1f} GiB "
                     f"in its worker, more than the limit of {MAX_WORKER_BYTES / 2**30:g} GiB; "
                     f"record fewer steps ([record] history = k, or 'none'){fewer}, or fewer "
                     "steps (controller.niter) or feature values")


def _part_ok(plan: Plan, chunk_id: str, kind: str) -> bool:
    """Whether a stored part is a readable part of this chunk of this experiment version (a part
    that is missing, damaged or from elsewhere is computed again, not trusted)."""
    meta = st.part_metadata(plan.store.part_path(kind, chunk_id))
    return meta.get("chunk") == chunk_id and meta.get("spec_hash") == plan.exp.spec_hash


def _conflict(manifest: Manifest, plan: Plan) -> str | None:
    """Why stored results cannot be resumed by this plan, or None if they can."""
    if manifest.spec_hash != plan.exp.spec_hash:
        if (manifest.spec_hash == plan.exp.legacy_hash  # see spec.compute_hash
                and manifest.experiment_text == plan.exp.text):
            return ("results were stored by an older vsexp, whose spec hash rounded the base "
                    "poses to 12 decimals; this experiment's base pose holds digits beyond "
                    "them, and is hashed bit for bit now")
        if manifest.engine_version != vsexp.ENGINE_VERSION:
            return (f"results were made by engine version {manifest.engine_version}, "
                    f"this is version {vsexp.ENGINE_VERSION}")
        stored = manifest.overrides or []
        if list(stored) != list(plan.exp.overrides):
            return (f"the experiment changed since its results were stored: they were run "
                    f"with {_overrides(stored)}, this run has {_overrides(plan.exp.overrides)}")
        return (f"the experiment changed since its results were stored (spec hash "
                f"{str(manifest.spec_hash)[:12]} -> {plan.exp.spec_hash[:12]})")
    layout = manifest.layout
    if layout.chunk_size != plan.chunk_size or layout.limit != plan.limit:
        def limit(n: object) -> str:
            return "no --limit" if n is None else f"--limit {n}"

        return (f"results were stored with --chunk-size {layout.chunk_size} and "
                f"{limit(layout.limit)}, this run asks for --chunk-size {plan.chunk_size} "
                f"and {limit(plan.limit)}")
    if set(manifest.chunks) != {c.id for c in plan.chunks}:
        return "the manifest's chunks do not match the experiment's (was it edited?)"
    return None


def describe(plan: Plan, discarding: bool = False) -> str:
    """One sentence saying what a run of `plan` will do (`discarding`: --force removed results)."""
    todo = plan.todo()
    n_todo = sum(c.size for c in todo)
    if plan.manifest is None:
        head = "--force: discarded stored results; " if discarding else "new run: "
        return (f"{head}{len(plan.episodes)} episodes in {len(plan.chunks)} chunks "
                f"({plan.groups} groups)")
    if not todo:
        return f"nothing to do: all {len(plan.chunks)} chunks are stored"
    rerun = len([c for c in todo if c.id in plan.failed])
    return (f"resuming: {len(plan.stored)} of {len(plan.chunks)} chunks stored, running "
            f"{len(todo)} ({n_todo} episodes" + (f", {rerun} that failed before" if rerun else "")
            + ")")


BYTES_PER_CELL = 16
"""A runs cell's bytes before any part is stored (a float or integer is 8; the ids, pose strings
and categories more, the compression less): a rough allowance for the plan's estimate."""
RUN_FIXED_COLUMNS = 16
"""The runs columns besides the swept ones: 4 keys (`KEY_COLUMNS`) and 12 metrics as the
estimate counts them (`store.RUN_METRICS`: status, steps, ..., message)."""
TRACE_KEY_VALUES = 2
"""8-byte values of a trace row besides its scalars and lists: the episode id's and the step."""
TRACE_VALUES_PER_POINT = 6
"""A trace row's list values per target point: u, v, true and estimated depth, and two of s (as
for points and lines; an ellipse's s is shorter, a photometric one, n², is not bounded by it)."""
TRACE_ROW_OVERHEAD = 40
"""Bytes a trace row takes besides its 8-byte values: a rough allowance for its five lists'
offsets and its share of the episode ids (an estimate, not measured)."""


def estimate_bytes(plan: Plan) -> tuple[int, int]:
    """Rough sizes (runs, traces upper bound) in bytes of the complete stored output: the runs
    from the stored parts' bytes per row where there are any, else BYTES_PER_CELL a cell; the
    traces as every recorded step of every episode at 8 bytes a value."""
    n = len(plan.episodes)
    runs = n * (BYTES_PER_CELL * (len(plan.swept) + RUN_FIXED_COLUMNS))
    sizes = [p.stat().st_size for p in (plan.store.root / "runs").glob("*.parquet")]
    stored_rows = sum(c.size for c in plan.chunks if c.id in plan.stored)
    if sizes and stored_rows:
        runs = int(sum(sizes) / stored_rows * n)
    steps = _recorded_steps(plan)
    if steps == 0:
        return runs, 0
    points = _points(plan)
    per_step = 8 * (TRACE_KEY_VALUES + len(st.TRACE_SCALARS) + TRACE_VALUES_PER_POINT * points) \
        + TRACE_ROW_OVERHEAD
    return runs, n * steps * per_step


def _value(plan: Plan, key: str, reduce: Callable = lambda v: v[0],
           rows: pd.DataFrame | None = None) -> Any:
    """A parameter's value over `rows` (default: the plan's episodes): from the sweep if swept
    (`reduce` over its distinct values, in order), else the base."""
    table = plan.episodes if rows is None else rows
    if key in table.columns:
        from vsexp.config.keys import decode_cell

        return reduce([decode_cell(key, v) for v in pd.unique(table[key])])
    return plan.exp.base[key]


def _points(plan: Plan) -> int:
    from vsexp.config.keys import n_target_points

    keys = ("target.type", "target.n", "target.points")
    return n_target_points({k: _value(plan, k, reduce=max) for k in keys})


def stored_experiment(manifest: Manifest) -> Any:
    """The experiment a manifest was run from, rebuilt from the file text and overrides it keeps
    (so `vsexp check` judges stored results by the expectations they were run with)."""
    import tempfile

    from vsexp.config.spec import load_experiment

    name = Path(str(manifest.experiment_file or "experiment.toml")).name
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        path.write_text(manifest.experiment_text or "")
        try:
            return load_experiment(path, manifest.overrides or [])
        except VsexpError as e:
            # the message names the temporary copy, gone once this returns: name the stored one
            where = f"{manifest.experiment_file or name} (as stored)"
            raise VsexpError(f"the experiment stored in the manifest of {manifest.name} "
                             f"no longer loads: {str(e).replace(str(path), where)}") from None


def _overrides(sets: Sequence[str]) -> str:
    return " ".join(f"--set {x}" for x in sets) if sets else "no --set"


# --- the worker side ------------------------------------------------------------------------------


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


# --- executors ------------------------------------------------------------------------------------


Worker = Callable[[ChunkTask], ChunkOutput]
"""What a worker process runs for each chunk: `execute_chunk`, or (in tests) a module-level
wrapper of it that fails on purpose; it reaches the worker processes pickled by reference."""


def _local_outputs(tasks: Iterator[ChunkTask], workers: int,
                   limit: Callable[[str], float | None] | None = None,
                   worker: Worker = execute_chunk) -> Iterator[ChunkOutput]:
    from vsexp.run.pool import SupervisedPool, TaskFailed

    with SupervisedPool(workers, worker) as pool:
        for cid, out in pool.run(((t.chunk_id, t) for t in tasks), limit):
            yield ChunkOutput(cid, error=out.message) if isinstance(out, TaskFailed) else out


DASK_TIMEOUT_ENV = "VSEXP_DASK_TIMEOUT"
DEFAULT_DASK_TIMEOUT = 10.0
"""Seconds to wait for a Dask scheduler to answer: a reachable one answers in milliseconds, so a
longer wait only delays the message; `VSEXP_DASK_TIMEOUT` sets another value."""


@contextlib.contextmanager
def _dask_client(workers: int, scheduler: str | None) -> Iterator[Any]:
    """A Dask client of `scheduler`, or of a LocalCluster of `workers` processes; closed (and the
    cluster stopped) on exit. Connects at once, so a run can fail before it writes anything."""
    try:
        import logging

        from distributed import Client, LocalCluster
    except ImportError:
        raise VsexpError("--executor dask needs Dask: pip install 'vsexp[dask]'") from None
    cluster = None
    if scheduler:
        timeout = _dask_timeout()
        try:
            client = Client(scheduler, timeout=timeout)
        except ValueError as e:  # not an address
            raise VsexpError(f"--scheduler {scheduler}: {e}") from None
        except OSError as e:
            raise VsexpError(f"cannot reach the Dask scheduler {scheduler} within {timeout:g} s "
                             f"({_os_reason(e)}); is `dask scheduler` running there? "
                             f"({DASK_TIMEOUT_ENV} sets the wait)") from None
    else:
        # no dashboard; the scheduler's HTTP server on any free loopback port, not on 8787
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR,
                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
        client = Client(cluster)
    # a lost scheduler is reported per chunk (`_dask_outputs`), not by the client's tracebacks
    client_log = logging.getLogger("distributed.client")
    level = client_log.level
    client_log.setLevel(logging.CRITICAL)
    try:
        yield client
    finally:
        client.close(timeout=DEFAULT_DASK_TIMEOUT)
        if cluster is not None:
            cluster.close(timeout=DEFAULT_DASK_TIMEOUT)
        client_log.setLevel(level)


def _os_reason(e: BaseException | None) -> str:
    """The first system error message in the chain of `e` (Dask wraps them in a timeout)."""
    while e is not None:
        if isinstance(e, OSError) and e.strerror:
            return e.strerror
        e = e.__cause__ or e.__context__
    return "no answer"


def _dask_timeout() -> float:
    raw = os.environ.get(DASK_TIMEOUT_ENV)
    if raw is None:
        return DEFAULT_DASK_TIMEOUT
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise VsexpError(f"{DASK_TIMEOUT_ENV}={raw!r}: expected a number of seconds above 0")
    return value


def _dask_outputs(tasks: Iterator[ChunkTask], client: Any, worker: Worker = execute_chunk,
                  limit: Callable[[str], float] | None = None) -> Iterator[ChunkOutput]:
    """Each chunk's output as it finishes on the cluster of `client`; a chunk whose worker died
    (once more than Dask's `allowed-failures` allow) or whose cluster went away is an error, and
    so is one still unfinished `limit(chunk id)` seconds after it was sent (a stopped or hung
    worker): it is cancelled. At most as many chunks are out as the cluster has threads, so a
    chunk's clock runs from about when it starts."""
    from distributed import wait

    todo, out = iter(tasks), {}  # future -> (chunk id, deadline)

    def send() -> str | None:
        """Send chunks up to the cluster's threads; why not, if the cluster is gone."""
        try:
            slots = max(1, sum(client.nthreads().values()))
        except Exception as e:
            return _one_line(e)
        while len(out) < slots and (t := next(todo, None)) is not None:
            fut = client.submit(worker, t, pure=False, key=f"vsexp-{t.chunk_id}-"
                                f"{os.getpid()}-{time.time_ns()}")
            out[fut] = (t.chunk_id, time.monotonic() + limit(t.chunk_id) if limit else math.inf)
        return None

    lost = send()
    while out:
        soonest = min(deadline for _, deadline in out.values())
        wait_s = None if soonest == math.inf else max(0.0, soonest - time.monotonic())
        try:
            done = wait(list(out), timeout=wait_s, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            done = set()
        except Exception:  # the cluster went away: each future out holds why
            done = set(out)
        for fut in done:
            cid, _ = out.pop(fut)
            try:
                yield fut.result()
            except Exception as e:  # a worker died or the cluster went away: one line, detail
                text = str(e).strip()
                yield ChunkOutput(cid, error=_one_line(e), detail=text or None)
            fut.release()
        now = time.monotonic()
        for fut, (cid, deadline) in list(out.items()):
            if deadline <= now and not fut.done():
                del out[fut]
                fut.cancel()
                yield ChunkOutput(cid, error=f"worker timed out after {limit(cid):g} s (its "
                                  "Dask worker stopped or hung); the chunk was cancelled")
        lost = lost or send()
    for t in todo if lost else ():  # never sent: the cluster had gone
        yield ChunkOutput(t.chunk_id, error=f"not sent: the Dask cluster went away ({lost})")


def _one_line(e: BaseException) -> str:
    """An exception as one line: its type and its message's first line."""
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0]}" if text else type(e).__name__


# --- the run --------------------------------------------------------------------------------------


def run(exp: Any, results: str | Path = "results", *, chunk_size: int | None = None,
        limit: int | None = None, workers: int | None = 1, executor: str = "local",
        scheduler: str | None = None, force: bool = False, progress: Progress | None = None,
        say: Callable[[str], None] = lambda s: None,
        chunk_timeout: float | None = None,
        max_trace_gb: float = DEFAULT_MAX_TRACE_GB, worker: Worker = execute_chunk) -> RunResult:
    """Run the chunks of `exp` not yet stored under `results`, storing each as it finishes.

    `workers` processes at most, and no more than there are chunks to run. `workers=None` (the
    command line without --workers) lets the run choose: a run small enough (`runs_here`) runs
    its chunks in this process, through the same `worker` call a worker process makes (its
    session then records 0 workers); any other, on as many workers as there are CPUs. A chunk
    still running after `chunk_timeout` seconds (default: `default_chunk_timeout`, from its
    size) is marked `error`: locally its worker is killed and replaced, on Dask its task is
    cancelled. Ctrl-C stops
    the run: the manifest then says `interrupted`, and what finished is stored. `worker` is what
    each worker process runs for a chunk (tests pass a wrapper that fails on purpose).

    Resumes by default. Refuses if the stored results belong to another version of the
    experiment or another chunk layout (unless `force`, which discards them), or if another run
    holds the experiment's lock. Planning happens under the lock, so two runs never race.
    Scripts that call this must guard their top level with `if __name__ == "__main__":`, as
    worker processes import the main module.
    """
    if executor not in ("local", "dask"):
        raise VsexpError(f"--executor must be 'local' or 'dask' (got {executor!r})")
    most = max_workers()
    if workers is not None and not 1 <= workers <= most:
        raise VsexpError(f"--workers must be between 1 and {most} ({WORKERS_PER_CPU} x the "
                         f"{most // WORKERS_PER_CPU} CPUs available) (got {workers})")
    if chunk_timeout is not None and not 0 < chunk_timeout < float("inf"):
        raise VsexpError(f"--chunk-timeout must be a positive number of seconds "
                         f"(got {chunk_timeout})")
    t0 = time.perf_counter()
    if executor == "local" and workers is None and not _may_run_here(exp, limit, chunk_timeout):
        from vsexp.run.pool import warm_up

        warm_up()  # a pool all but certain: its fork server's imports overlap the planning
    store = st.Store(results, exp.name)
    cpus = most // WORKERS_PER_CPU
    dask = (_dask_client(workers or cpus, scheduler) if executor == "dask"
            else contextlib.nullcontext())
    with dask as client, store.lock():  # connect first: an unreachable scheduler writes nothing
        discarding = force and store.exists()
        if force:  # before planning, so even an unreadable manifest can be started afresh
            store.clear()
        plan = make_plan(exp, results, chunk_size, limit, max_trace_gb)
        if plan.conflict:
            raise VsexpError(f"{store.root}: {plan.conflict}; rerun with --force to discard the "
                             "stored results and start afresh")
        if plan.manifest is None:  # a new run: what `vsexp plan` would have warned about
            from vsexp.config.advice import advise

            for warning in advise(exp, plan.episodes):
                say(f"warning: {warning}")
        manifest = plan.manifest or _new_manifest(plan)
        manifest.record(_as_written(plan.exp))  # an edited [expect], description or [report]
        say(describe(plan, discarding))
        todo = plan.todo()
        store.tidy(keep=plan.stored)
        for c in todo:
            manifest.chunks[c.id].state, manifest.chunks[c.id].message = ChunkState.PENDING, None
        here = workers is None and runs_here(plan, todo, executor, chunk_timeout)
        workers = 0 if here else min(workers or cpus, len(todo))
        session = {"command": shlex.join(sys.argv), "host": socket.gethostname(),
                   "pid": os.getpid(), "executor": executor, "workers": workers,
                   "started": _now(), "ended": None, "ran": 0, "failed": 0}
        manifest.sessions = [*(manifest.sessions or []), session]
        manifest.state, manifest.message = RunState.RUNNING, None

        failed: list[tuple[str, str]] = []
        ran = 0
        skipped = len(plan.episodes) - sum(c.size for c in todo)
        warned: set[str] = set()
        stopped_by: BaseException | None = None
        try:
            store.write_manifest(manifest)
            if progress is not None:
                progress.start(len(plan.episodes), skipped)
            tasks = _Tasks(plan, todo)
            if not todo:
                outputs: Iterator[ChunkOutput] = (o for o in ())
            elif here:
                outputs = (worker(task) for task in tasks.each())
            elif executor == "local":
                def limit(cid: str) -> float:  # asked as each chunk is sent
                    return chunk_timeout or default_chunk_timeout(plan, tasks.chunks[cid])

                outputs = _local_outputs(tasks.each(), workers, limit, worker)
            else:
                outputs = _dask_outputs(tasks.each(), client, worker,
                                        lambda cid: chunk_timeout or default_chunk_timeout(
                                            plan, tasks.chunks[cid]))
            with contextlib.closing(outputs):
                for out in outputs:
                    size = tasks.chunks[out.chunk_id].size
                    _store_output(store, plan, manifest.chunks[out.chunk_id], tasks, out)
                    if out.error is None:
                        ran += size
                    else:
                        failed.append((out.chunk_id, out.error))
                        say(f"chunk {out.chunk_id} failed ({size} episodes): {out.error}")
                    for w in out.warnings:
                        if w not in warned:
                            warned.add(w)
                            say(f"note: numpy warned in chunk {out.chunk_id}: {w}")
                    session.update(ran=ran, failed=len(failed))
                    store.write_manifest(manifest)
                    if progress is not None:
                        progress.advance(size)
        except BaseException as e:
            stopped_by = e
            raise
        finally:
            if progress is not None:
                progress.close()
            states = manifest.chunk_states()
            if isinstance(stopped_by, KeyboardInterrupt):
                manifest.state = RunState.INTERRUPTED
            elif stopped_by is not None:
                manifest.state = RunState.FAILED
                manifest.message = f"the run stopped: {type(stopped_by).__name__}: {stopped_by}"
            else:
                manifest.state = (RunState.COMPLETE if all(s is ChunkState.DONE for s in states)
                                  else RunState.FAILED if ChunkState.ERROR in states
                                  else RunState.PARTIAL)
            session["ended"] = manifest.ended = _now()
            # on a full disk, the error that stopped the run is the one to report
            with contextlib.suppress(*((OSError, VsexpError) if stopped_by is not None else ())):
                _write_last_manifest(store, manifest)
    return RunResult(store, len(plan.episodes), skipped, ran, failed, time.perf_counter() - t0)


def _write_last_manifest(store: st.Store, manifest: Manifest) -> None:
    """Write the manifest that ends a run. Where that fails (a full disk), the manifest on disk,
    which says `running`, is made to say `failed` in place: overwriting the same bytes needs no
    new space. The write's error is raised either way."""
    try:
        store.write_manifest(manifest)
    except (OSError, VsexpError):  # the store names the file in a VsexpError
        with contextlib.suppress(OSError):
            _mark_failed_in_place(store.manifest_path)
        raise


def _mark_failed_in_place(path: Path) -> None:
    """Overwrite the top-level `"state": "running"` of the manifest at `path` with `"failed" `
    (same length; the manifest is written with an indent of 2, so the top level is unique)."""
    key = b'\n  "state": '
    with open(path, "r+b") as f:
        data = f.read()
        at = data.find(key + b'"running"')
        if at < 0:
            return
        f.seek(at + len(key))
        f.write(b'"failed" ')
        f.flush()
        os.fsync(f.fileno())


def max_workers() -> int:
    """The most worker processes a run may ask for: WORKERS_PER_CPU a CPU available."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:
        cpus = os.cpu_count() or 1
    return WORKERS_PER_CPU * cpus


IN_PROCESS_BOUND_S = 30.0
"""A run whose chunks to compute have time bounds (`chunk_bound`) adding up to at most this many
seconds runs in this process when the caller left the workers to the run (`runs_here`); its
real time is a small part of the bound (a second or two for point features)."""


def runs_here(plan: Plan, todo: Sequence[Chunk], executor: str,
              chunk_timeout: float | None) -> bool:
    """Whether a run that left the number of workers to vsexp runs in this process: a local run
    without --chunk-timeout (a time limit needs a process to kill) whose chunks to compute are
    bounded by IN_PROCESS_BOUND_S together. Starting workers (their processes, and their imports
    besides this process's own) would then cost more than the chunks themselves."""
    return (executor == "local" and chunk_timeout is None and bool(todo)
            and sum(chunk_bound(plan, c) for c in todo) <= IN_PROCESS_BOUND_S)


def _may_run_here(exp: Any, limit: int | None, chunk_timeout: float | None) -> bool:
    """Whether `runs_here` could hold for a new run of `exp`, told before planning: not where
    its episodes at their fewest steps (`controller.niter`) exceed the bound already."""
    key = "controller.niter"
    values = exp.sweep.values_of(key) if key in exp.sweep.columns() else [exp.base[key]]
    n = min(len(exp.sweep), limit or len(exp.sweep))
    steps = min(int(v) for v in values) if values else 1
    return chunk_timeout is None and n * steps * STEP_BOUND_S <= IN_PROCESS_BOUND_S


def default_chunk_timeout(plan: Plan, chunk: Chunk) -> float:
    """A generous time limit in seconds for one chunk: its `chunk_bound`, at least
    CHUNK_TIMEOUT_FLOOR_S."""
    return max(CHUNK_TIMEOUT_FLOOR_S, chunk_bound(plan, chunk))


def chunk_bound(plan: Plan, chunk: Chunk) -> float:
    """A generous bound in seconds on one chunk's time: its episodes x the most steps any episode
    of its group may take x a bound on one episode-step (which grows with the feature values).
    Worked out once per group (`Plan.step_bounds`)."""
    if chunk.group not in plan.step_bounds:
        rows = plan.episodes.iloc[np.flatnonzero(
            plan.episodes["group"].to_numpy() == chunk.group)]
        niter = int(_value(plan, "controller.niter", max, rows))
        step = STEP_BOUND_S + STEP_BOUND_PER_VALUE_S * _feature_values(plan, rows)
        plan.step_bounds[chunk.group] = (niter, step)
    niter, step = plan.step_bounds[chunk.group]
    return chunk.size * niter * step


def _store_output(store: st.Store, plan: Plan, entry: ChunkRecord, tasks: _Tasks,
                  out: ChunkOutput) -> None:
    """Write one chunk's parts (or, for a failed chunk, its episodes marked `error`) and update
    its manifest entry; the caller then writes the manifest."""
    meta = _part_meta(plan, out.chunk_id)
    if out.error is None:
        store.write_part("runs", out.chunk_id, st.with_metadata(out.runs, meta))
        if out.traces is not None:
            store.write_part("traces", out.chunk_id, st.with_metadata(out.traces, meta))
        else:
            store.remove_part("traces", out.chunk_id)
        entry.state, entry.message, entry.traces = ChunkState.DONE, None, out.traces is not None
        entry.seconds, entry.peak_mib = round(out.seconds, 3), out.peak_mib
    else:
        table = _error_table(tasks.get(out.chunk_id), out.error)
        store.write_part("runs", out.chunk_id, st.with_metadata(table, meta))
        store.remove_part("traces", out.chunk_id)
        entry.state, entry.message, entry.detail = ChunkState.ERROR, out.error, out.detail
        entry.traces = False


class _Tasks:
    """Builds each chunk's task when an executor asks for it (so a pool starts work at once);
    a chunk's rows (ids, seeds, parameters) are made only then."""

    def __init__(self, plan: Plan, chunks: Sequence[Chunk]) -> None:
        from vsexp.config.sweep import expansion

        self.plan = plan
        self.chunks = {c.id: c for c in chunks}
        present = st.swept_types(plan.episodes, [k for k in plan.swept if k in plan.episodes])
        self.types = {k: present.get(k, pa.string()) for k in plan.swept}  # parts' poses: text
        self.schema = st.runs_schema(self.types)
        self.expansion = expansion(plan.exp)
        self.index = plan.episodes["episode_index"].to_numpy()

    def get(self, chunk_id: str) -> ChunkTask:
        rows = self.chunks[chunk_id].rows
        chunk = self.expansion.chunk(self.index[rows])
        return ChunkTask(chunk_id, chunk, self.plan.swept, self.schema)

    def each(self) -> Iterator[ChunkTask]:
        for cid in self.chunks:
            yield self.get(cid)


def _part_meta(plan: Plan, chunk_id: str) -> dict[str, Any]:
    return {"experiment": plan.exp.name, "chunk": chunk_id, "spec_hash": plan.exp.spec_hash,
            "vsexp_version": vsexp.__version__,
            "engine_version": vsexp.ENGINE_VERSION, "master_seed": plan.exp.seed}


def _as_written(exp: Any) -> dict[str, Any]:
    """The manifest's record of experiment `exp` (a servo experiment or an analysis study) as
    this run reads it: what may change without changing the spec hash ([expect], the
    description, [report], --set of those) is recorded again by every run, resumed or not, so
    that `vsexp check` and the page judge by the same [expect] as the last `vsexp run` did."""
    return {"description": exp.description, "experiment_file": str(exp.path),
            "experiment_text": exp.text, "overrides": list(exp.overrides),
            "resolved": exp.resolved(), "expect": exp.expect.resolved()}


def _new_manifest(plan: Plan) -> Manifest:
    exp = plan.exp
    return Manifest(
        schema_version=st.SCHEMA_VERSION,
        name=exp.name,
        **_as_written(exp),
        spec_hash=exp.spec_hash,
        engine_version=vsexp.ENGINE_VERSION,
        vsexp_version=vsexp.__version__,
        master_seed=exp.seed,
        git=_git_state(),
        packages=_package_versions(),
        python=sys.version.split()[0],
        host=socket.gethostname(),
        started=_now(),
        ended=None,
        state=RunState.RUNNING,
        episodes=len(plan.episodes),
        total_episodes=plan.total_episodes,
        swept=plan.swept,
        # swept keys with a finite set of values (grid, zip, choice): what summaries group by
        group_by=[k for k in plan.swept if exp.sweep.values_of(k) is not None],
        layout=Layout(plan.chunk_size, plan.limit),
        chunks={c.id: ChunkRecord(
            group=c.group, episodes=c.size,
            first_index=int(plan.episodes["episode_index"].iloc[c.rows[0]]),
            last_index=int(plan.episodes["episode_index"].iloc[c.rows[-1]]),
            state=ChunkState.PENDING) for c in plan.chunks},
    )


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _git_state(src: Path | None = None) -> dict[str, Any]:
    """The commit of the vsexp source tree (or of `src`) and whether it has uncommitted changes,
    read without writing anything in the checkout."""
    src = Path(vsexp.__file__).resolve().parent if src is None else src
    # --no-optional-locks: `git status` refreshes the index, which takes .git/index.lock (and can
    # make a git command of the user's fail meanwhile); reading must not write there
    git = ["git", "--no-optional-locks"]
    try:
        commit = subprocess.run([*git, "rev-parse", "HEAD"], cwd=src, capture_output=True,
                                text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"], cwd=src,
                               capture_output=True, text=True, timeout=5, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": bool(dirty.strip())}


def _package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out
