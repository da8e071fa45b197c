"""From resolved parameter dicts to one engine batch, and back to tables.

`run_chunk` is what a worker process runs: the runner hands it episodes (a DataFrame, one
column per `config.params` key, or a list of dicts of them) and their seeds; it runs the engine
once per distinct structure (depth mode, feature layout), each assembled by
`vsexp.run.assembly.assemble` from its rows, and returns one summary row per episode, in input
order, plus the recorded history in long form.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from vsexp.common.metrics import (
    INT_METRICS,
    RUN_COLUMNS,  # noqa: F401  (re-exported: the status and metrics)
    SUMMARY_COLUMNS,
)
from vsexp.config.params import STRUCTURAL_KEYS, defaults
from vsexp.control.engine import simulate
from vsexp.run.assembly import assemble, unset
from vsexp.run.servo import Result, history_frame


@dataclass
class ChunkResult:
    """runs: one row per episode (input order); traces: the history, `episode` = input position."""

    runs: pd.DataFrame
    traces: pd.DataFrame


def _structure(e: dict) -> tuple:
    """What the episodes of one engine batch share: the depth mode and every structural
    setting (`params.STRUCTURAL_KEYS`, each feature type's own among them), lists (points) as
    tuples, an unset value as None."""
    def key(v: Any) -> Any:
        return tuple(key(x) for x in v) if isinstance(v, list | tuple | np.ndarray) else v

    d = e["controller.depth"]
    mode = d if isinstance(d, str) else "constant"
    return (mode, *(None if unset(e[k]) else key(e[k]) for k in STRUCTURAL_KEYS))


def _run_structure(table: pd.DataFrame, seeds: np.ndarray) -> tuple[pd.DataFrame, pd.DataFrame]:
    a = assemble(table, seeds)
    result = Result(simulate(a.law, a.episodes, a.options), batched=True)
    return result.summary, history_frame(result.engine.history)


def _table(episodes: pd.DataFrame | list[dict[str, Any]]) -> pd.DataFrame:
    """The chunk as one column per `config.params` key, defaults filled in (a DataFrame chunk may
    hold only some keys; a list of dicts is converted)."""
    table = pd.DataFrame(list(episodes)) if not isinstance(episodes, pd.DataFrame) else episodes
    table = table.reset_index(drop=True)
    for key, value in defaults().items():
        if key not in table:
            table[key] = [value] * len(table)
    return table


def run_chunk(episodes: pd.DataFrame | list[dict[str, Any]], seeds: Sequence[int]
              ) -> ChunkResult:
    """Simulate a chunk of episodes; see the module docstring."""
    table = _table(episodes)
    seeds = np.asarray(seeds, dtype=np.uint64)
    groups: dict[tuple, list[int]] = {}
    for i, e in enumerate(table.to_dict("records")):
        groups.setdefault(_structure(e), []).append(i)
    runs, order, traces = [], [], []
    for members in groups.values():
        r, t = _run_structure(table.iloc[members].reset_index(drop=True), seeds[members])
        runs.append(r[list(SUMMARY_COLUMNS)].reset_index(drop=True))
        order.extend(members)
        if len(t):
            t["episode"] = np.asarray(members)[t["episode"].to_numpy()]
            traces.append(t)
    # back to input order: row j of the concatenation is episode order[j]
    runs_df = pd.concat(runs, ignore_index=True).iloc[np.argsort(order, kind="stable")]
    runs_df = runs_df.reset_index(drop=True)
    for name in INT_METRICS:
        runs_df[name] = runs_df[name].astype(np.int64)
    if traces:
        traces_df = pd.concat(traces).sort_values(["episode", "step"], kind="stable")
    else:
        traces_df = history_frame({})
    return ChunkResult(runs_df, traces_df.reset_index(drop=True))
