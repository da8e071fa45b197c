"""A run (`run`): plan under the experiment's lock, send the chunks to their executor, store each
chunk's parts as it finishes and record it in the manifest."""

from __future__ import annotations

import contextlib
import os
import shlex
import socket
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa

from vsexp.common.errors import VsexpError
from vsexp.run.progress import Progress
from vsexp.run.runner.chunks import Chunk, Plan
from vsexp.run.runner.executors import _dask_client, _dask_outputs, _local_outputs
from vsexp.run.runner.memory import DEFAULT_MAX_TRACE_GB
from vsexp.run.runner.plan import describe, make_plan
from vsexp.run.runner.record import (
    _as_written,
    _new_manifest,
    _now,
    _part_meta,
    _write_last_manifest,
)
from vsexp.run.runner.timing import (
    WORKERS_PER_CPU,
    _may_run_here,
    default_chunk_timeout,
    max_workers,
    runs_here,
)
from vsexp.run.runner.worker import (
    ChunkOutput,
    ChunkTask,
    Worker,
    _error_table,
    execute_chunk,
    store_parts,
)
from vsexp.store import store as st
from vsexp.store.manifest import ChunkRecord, ChunkState, RunState


@dataclass
class RunResult:
    """What a run did, for the summary line and the exit code."""

    store: st.Store
    episodes: int
    skipped: int
    ran: int
    failed: list[tuple[str, str]]
    seconds: float
    steps: int = 0
    """Episode-steps run: the stored `steps` of the episodes this run ran."""

    @property
    def steps_per_s(self) -> float:
        """Episode-steps per second of the run's wall time (planning and start-up included)."""
        return self.steps / self.seconds if self.seconds > 0 else 0.0

    @property
    def ok(self) -> bool:
        return not self.failed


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
        ran = steps = 0
        skipped = len(plan.episodes) - sum(c.size for c in todo)
        warned: set[str] = set()
        stopped_by: BaseException | None = None
        try:
            store.write_manifest(manifest)
            if progress is not None:
                progress.start(len(plan.episodes), skipped, lanes=max(workers, 1))
            tasks = _Tasks(plan, todo, stores=executor == "local")  # Dask returns the tables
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
                    if out.stop is not None:  # the worker could not store it (a full disk)
                        raise VsexpError(out.stop)
                    size = tasks.chunks[out.chunk_id].size
                    _store_output(store, plan, manifest.chunks[out.chunk_id], tasks, out)
                    if out.error is None:
                        ran += size
                        steps += out.steps
                    else:
                        failed.append((out.chunk_id, out.error))
                        say(f"chunk {out.chunk_id} failed ({size} episodes): {out.error}")
                    for w in out.warnings:
                        if w not in warned:
                            warned.add(w)
                            say(f"note: numpy warned in chunk {out.chunk_id}: {w}")
                    session.update(ran=ran, failed=len(failed))
                    store.record_chunk(manifest, out.chunk_id)  # one line, not the manifest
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
    return RunResult(store, len(plan.episodes), skipped, ran, failed, time.perf_counter() - t0,
                     steps)


def _store_output(store: st.Store, plan: Plan, entry: ChunkRecord, tasks: _Tasks,
                  out: ChunkOutput) -> None:
    """Write one chunk's parts (unless its worker stored them: `ChunkTask.store`), or for a
    failed chunk its episodes marked `error`, and update its manifest entry; the caller then
    records it (`Store.record_chunk`)."""
    meta = _part_meta(plan, out.chunk_id)
    if out.error is None:
        if not out.stored:
            store_parts(store, out.chunk_id, out.runs, out.traces, meta)
        traces = out.traces_stored if out.stored else out.traces is not None
        entry.state, entry.message, entry.traces = ChunkState.DONE, None, traces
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

    def __init__(self, plan: Plan, chunks: Sequence[Chunk], stores: bool = False) -> None:
        """`stores`: each task tells its worker to store its parts (`ChunkTask.store`)."""
        from vsexp.config.sweep import expansion

        self.plan = plan
        self.store = ((os.path.abspath(plan.store.root.parent), plan.store.name) if stores
                      else None)  # absolute: a worker may not share this cwd
        self.chunks = {c.id: c for c in chunks}
        present = st.swept_types(plan.episodes, [k for k in plan.swept if k in plan.episodes])
        self.types = {k: present.get(k, pa.string()) for k in plan.swept}  # parts' poses: text
        self.schema = st.runs_schema(self.types)
        self.expansion = expansion(plan.exp)
        self.index = plan.episodes["episode_index"].to_numpy()

    def get(self, chunk_id: str) -> ChunkTask:
        rows = self.chunks[chunk_id].rows
        chunk = self.expansion.chunk(self.index[rows])
        meta = _part_meta(self.plan, chunk_id) if self.store else None
        return ChunkTask(chunk_id, chunk, self.plan.swept, self.schema, self.store, meta)

    def each(self) -> Iterator[ChunkTask]:
        for cid in self.chunks:
            yield self.get(cid)
