"""The plan's data: chunks of episodes (`Chunk`), the `Plan` of a run, how a sweep is cut into
chunks (`make_chunks`, a `--limit` subset) and a setting's value over the plan's episodes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from vsexp.common.errors import VsexpError
from vsexp.store import store as st
from vsexp.store.manifest import Manifest

MAX_CHUNK_SIZE = 8192
"""The default chunk's most episodes: where the engine's cost per episode-step has flattened
(README, Performance), so the chunk's fixed costs (its tables, the engine's per-step Python)
are spread over many episodes."""
MIN_CHUNK_SIZE = 256
"""The default chunk's fewest episodes (unless memory needs fewer): a small sweep is one chunk."""
CHUNKS_MULTIPLE = 4
"""A default layout cuts the sweep into a multiple of this many chunks of nearly equal size, so
1, 2 or 4 workers finish together (the layout may not depend on the number of workers)."""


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
        if len(episodes) <= np.iinfo(np.int32).max:  # positions: 4 bytes a row, not 8
            rows = rows.astype(np.int32)
        for k, start in enumerate(range(0, len(rows), chunk_size)):
            chunks.append(Chunk(f"{gi:03d}-{k:05d}", str(g), rows[start:start + chunk_size]))
    return chunks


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
