"""From resolved parameter dicts to one engine batch, and back to tables.

`run_chunk` is what a worker process runs: the runner hands it episodes (a DataFrame, one
column per `config.params` key, or a list of dicts of them) and their seeds; it runs the engine
once per distinct structure (`config.structure.batch_structure`: depth mode, feature layout),
each assembled by `vsexp.run.assembly.assemble` from its rows, and returns one summary row per
episode, in input order, plus the recorded history in long form.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from vsexp.common.metrics import (
    INT_METRICS,
    RUN_COLUMNS,  # noqa: F401  (re-exported: the status and metrics)
    SUMMARY_COLUMNS,
)
from vsexp.config.params import defaults
from vsexp.config.structure import STRUCTURE_KEYS, batch_structure
from vsexp.run.assembly import assemble
from vsexp.run.tables import history_table, summary_frame


@dataclass
class ChunkResult:
    """runs: one row per episode (input order); trace_table: the history as Arrow columns
    (`tables.history_table`), `episode` = input position, sorted by (episode, step)."""

    runs: pd.DataFrame
    trace_table: pa.Table

    @property
    def traces(self) -> pd.DataFrame:
        """The history as `tables.history_frame` lays it out (per-point values as arrays)."""
        return self.trace_table.to_pandas()


_structure = batch_structure  # the name tests/test_contract.py imports


def _run_structure(table: pd.DataFrame, seeds: np.ndarray) -> tuple[pd.DataFrame, pa.Table]:
    a = assemble(table, seeds)
    engine = a.run()  # the engine, or the block diagram (loop.simulator)
    return summary_frame(engine), history_table(engine.history)


def _table(episodes: pd.DataFrame | list[dict[str, Any]]) -> pd.DataFrame:
    """The chunk as one column per `config.params` key, defaults filled in (a DataFrame chunk may
    hold only some keys; a list of dicts is converted)."""
    table = pd.DataFrame(list(episodes)) if not isinstance(episodes, pd.DataFrame) else episodes
    table = table.reset_index(drop=True)
    # the missing columns in one step (inserting a hundred one by one costs a chunk ~0.1 s), each
    # the value repeated, taken from one row of the defaults made once: a number's column typed
    # as a list of it per row would make it, any other value's a column of objects, every cell
    # the value's own object (pandas' text columns would convert every cell to Arrow text)
    given = set(table.columns)  # (a set: `in` a frame of text columns costs ~50 us)
    missing = [i for i, key in enumerate(_defaults_row().columns) if key not in given]
    if not missing:
        return table
    return pd.concat([table, _filled(len(table), tuple(missing))], axis=1)


def _filled(n: int, missing: tuple[int, ...]) -> pd.DataFrame:
    """The defaults `missing` (positions in `_defaults_row`) repeated in n rows, the last such
    block kept: a run's chunks mostly lack the same defaults in as many rows (pandas copies on
    write: a chunk's changes to its table never reach the block)."""
    global _FILLED
    if _FILLED is None or _FILLED[0] != (n, missing):
        block = _defaults_row().iloc[np.zeros(n, dtype=np.intp), list(missing)] if n else \
            pd.DataFrame({key: [] for key in _defaults_row().columns[list(missing)]})  # no value
        block.index = pd.RangeIndex(n)
        _FILLED = ((n, missing), block)
    return _FILLED[1]


_FILLED: tuple[tuple, pd.DataFrame] | None = None


def _defaults_row() -> pd.DataFrame:
    """One row of every `config.params` default (made once a process; read-only)."""
    global _DEFAULTS_ROW
    if _DEFAULTS_ROW is None:
        _DEFAULTS_ROW = pd.DataFrame({key: [value] if _is_number(value) else
                                      pd.Series([value], dtype=object)
                                      for key, value in defaults().items()})
    return _DEFAULTS_ROW


_DEFAULTS_ROW: pd.DataFrame | None = None


def _is_number(value: Any) -> bool:
    return isinstance(value, bool | int | float | np.number)


def _hashable(v: Any) -> Any:
    """A cell as a dict key that tells values apart as `batch_structure` may (arrays by
    content)."""
    if isinstance(v, np.ndarray):
        return ("array", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, list | tuple | dict):
        return ("repr", repr(v))
    if isinstance(v, float) and v != v:
        return ("nan",)
    return v


def _cell_codes(column: pd.Series) -> np.ndarray:
    """A code per row (B,), equal where the cells are equal: numbers at numpy speed, a column
    filling one object into every row (a constant, a default) without looking at each cell."""
    if column.dtype != object:  # numbers, or pandas' own strings
        x = column.to_numpy()
        if x.dtype.kind in "biuf" and len(x) and ((x == x[0]).all() or (
                x[0] != x[0] and np.isnan(x).all())):  # one number (or NaN) in every row
            return np.zeros(len(x), dtype=np.int64)
        return pd.factorize(column, use_na_sentinel=False)[0]
    values = column.to_numpy()
    if _one_object(values):
        return np.zeros(len(values), dtype=np.int64)
    seen: dict[Any, int] = {}
    return np.array([seen.setdefault(_hashable(v), len(seen)) for v in values], dtype=np.int64)


def _one_object(values: np.ndarray) -> bool:
    """Whether every cell of an object array (n,) is the same object: its cells' addresses
    compared at numpy speed (a Python loop over the cells cost a chunk of 8192 ~0.3 s)."""
    import ctypes

    if len(values) == 0:
        return True
    values = np.ascontiguousarray(values)  # a copy holds the same objects, so their addresses
    addresses = np.frombuffer((ctypes.c_size_t * len(values)).from_address(values.ctypes.data),
                              dtype=np.uintp)
    return bool(np.all(addresses == addresses[0]))


def _row(table: pd.DataFrame, i: int) -> dict[str, Any]:
    """Row i as `to_dict("records")` makes it (numbers as Python's), 30x faster where the table
    mixes kinds of columns (a chunk's always does: its cross-section holds each cell as it is);
    a table of numbers alone (whose cross-section would make its integers floats) the slow way."""
    cells = table.iloc[i]
    return cells.to_dict() if cells.dtype == object else table.iloc[[i]].to_dict("records")[0]


def _structures(table: pd.DataFrame, constant: Collection[str] = ()) -> dict[tuple, list[int]]:
    """Row positions of each distinct `batch_structure` (in order of first appearance, rows in
    table order), calling it once per distinct combination of the cells it reads
    (`STRUCTURE_KEYS`), not once per row; `constant`: keys known to hold one value in every row
    (the defaults `_table` filled), not looked at."""
    code = np.zeros(len(table), dtype=np.int64)
    for k in STRUCTURE_KEYS:
        if k in constant:
            continue
        codes = _cell_codes(table[k])
        if codes.any():  # (a column of one value leaves the codes as they are)
            code = pd.factorize(code * (len(table) + 1) + codes)[0]
    _, first, inverse = np.unique(code, return_index=True, return_inverse=True)
    found: dict[tuple, list[int]] = {}
    for c in np.argsort(first, kind="stable"):  # combinations in order of first row
        row = _row(table, int(first[c]))
        found.setdefault(batch_structure(row), []).append(int(c))
    inverse = inverse.reshape(-1)
    return {s: np.flatnonzero(np.isin(inverse, cs)).tolist() for s, cs in found.items()}


def run_chunk(episodes: pd.DataFrame | list[dict[str, Any]], seeds: Sequence[int]
              ) -> ChunkResult:
    """Simulate a chunk of episodes; see the module docstring."""
    given = set(episodes.columns) if isinstance(episodes, pd.DataFrame) else None
    table = _table(episodes)
    seeds = np.asarray(seeds, dtype=np.uint64)
    groups = _structures(table, () if given is None else set(table.columns) - given)
    if len(groups) == 1:  # one structure (a sweep's chunk mostly): the rows as they are
        r, t = _run_structure(table, seeds)
        return ChunkResult(_int_metrics(r[list(SUMMARY_COLUMNS)]),
                           t if len(t) else history_table({}))
    runs, order, traces = [], [], []
    for members in groups.values():
        r, t = _run_structure(table.iloc[members].reset_index(drop=True), seeds[members])
        runs.append(r[list(SUMMARY_COLUMNS)].reset_index(drop=True))
        order.extend(members)
        if len(t):
            positions = np.asarray(members, dtype=np.int64)[t["episode"].to_numpy()]
            traces.append(t.set_column(0, "episode", pa.array(positions)))
    # back to input order: row j of the concatenation is episode order[j]
    runs_df = pd.concat(runs, ignore_index=True).iloc[np.argsort(order, kind="stable")]
    runs_df = _int_metrics(runs_df.reset_index(drop=True))
    trace_table = pa.concat_tables(traces) if traces else history_table({})
    if len(traces) > 1:  # one structure's rows are in order already (members increase)
        trace_table = trace_table.sort_by([("episode", "ascending"), ("step", "ascending")])
    return ChunkResult(runs_df, trace_table)


def _int_metrics(runs: pd.DataFrame) -> pd.DataFrame:
    """The summary with its integer metrics (`INT_METRICS`) as int64."""
    for name in INT_METRICS:
        runs[name] = runs[name].astype(np.int64)
    return runs
