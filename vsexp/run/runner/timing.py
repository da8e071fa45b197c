"""Bounds in time: how many workers a run may start, a chunk's time limit
(`default_chunk_timeout`, from `chunk_bound`), and whether a run is small enough to run in
this process (`runs_here`)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from vsexp.run.runner.chunks import Chunk, Plan, _value
from vsexp.run.runner.memory import _feature_values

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
        rows = _group_rows(plan, chunk.group)
        niter = int(_value(plan, "controller.niter", max, rows))
        step = STEP_BOUND_S + STEP_BOUND_PER_VALUE_S * _feature_values(plan, rows)
        plan.step_bounds[chunk.group] = (niter, step)
    niter, step = plan.step_bounds[chunk.group]
    return chunk.size * niter * step


def _group_rows(plan: Plan, group: str) -> pd.DataFrame:
    """The plan's episodes of one structural group: compared by the categorical's codes (not a
    text per row: 10^7 of them held 650 MB), and the table itself, not a copy, when the group
    is every episode."""
    groups = plan.episodes["group"]
    if isinstance(groups.dtype, pd.CategoricalDtype):
        cats = groups.cat.categories
        mask = (groups.cat.codes.to_numpy() == cats.get_loc(group) if group in cats
                else np.zeros(len(groups), bool))
    else:
        mask = groups.to_numpy() == group
    return plan.episodes if mask.all() else plan.episodes.iloc[np.flatnonzero(mask)]
