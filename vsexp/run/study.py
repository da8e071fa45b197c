"""An analysis experiment's table: computed, stored and shown.

The table is stored where a servo experiment keeps its runs, as one part `runs/0-<n-1>.parquet`
written atomically, under a manifest recorded as `complete` last; the manifest's `analysis`
names the analysis, so the readers (`check`, `show`, `report`) know what they read. Loading the
file is `vsexp.config.study`'s.
"""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from vsexp.common.errors import VsexpError
from vsexp.config.study import AnalysisStudy, stored_settings
from vsexp.store.manifest import ChunkRecord, ChunkState, Layout, Manifest, RunState

# --------------------------------------------------------------------------- computing, storing


def table_of(study: AnalysisStudy, limit: int | None = None) -> pd.DataFrame:
    """The analysis table (its rows, or an evenly spread subset of `limit` of them) with the
    store's row keys `episode_index` and `episode_id` first."""
    from vsexp.run.runner import subset

    rows = subset(study.count(), limit)
    table = study.analysis.compute(study.settings, study.seed, rows)
    if list(table.columns) != list(study.analysis.columns):  # a declaration bug, not input
        raise VsexpError(f"analysis {study.analysis.name} returned columns {list(table.columns)}"
                         f", not its declared {list(study.analysis.columns)}")
    keys = pd.DataFrame({"episode_index": rows.astype(np.int64),
                         "episode_id": [f"row={i}" for i in rows]})
    return pd.concat([keys, table.reset_index(drop=True)], axis=1)


def _manifest(study: AnalysisStudy, n: int, limit: int | None, chunk: str,
              seconds: float) -> Manifest:
    import vsexp
    from vsexp.run.runner.record import _as_written, _git_state, _now, _package_versions
    from vsexp.store.store import SCHEMA_VERSION

    axes = list(study.analysis.axes_of(study.settings))
    now = _now()
    return Manifest(
        schema_version=SCHEMA_VERSION, name=study.name, analysis=study.analysis.name,
        **_as_written(study), spec_hash=study.spec_hash,
        engine_version=vsexp.ENGINE_VERSION,
        vsexp_version=vsexp.__version__, master_seed=study.seed, git=_git_state(),
        packages=_package_versions(), python=sys.version.split()[0],
        host=socket.gethostname(), started=now, ended=now, state=RunState.COMPLETE,
        episodes=n, total_episodes=study.count(), swept=axes, group_by=axes,
        layout=Layout(max(n, 1), limit),
        chunks={chunk: ChunkRecord(group="analysis", episodes=n, first_index=0,
                                   last_index=max(n - 1, 0), state=ChunkState.DONE,
                                   traces=False, seconds=seconds)},
    )


def run(study: AnalysisStudy, results: str | Path, limit: int | None = None,
        force: bool = False) -> tuple[int, int, float, Any]:
    """Compute and store the table of `study` (unless the same is stored: then nothing runs).

    Returns (rows computed, rows already stored, seconds, store). Refuses, as a servo run
    does, results of another version of the experiment or another `--limit` unless `force`.
    """
    from vsexp.store import store as st

    t0 = time.perf_counter()
    store = st.Store(results, study.name)
    with store.lock():
        if force:
            store.clear()
        old = store.read_manifest()
        if old is not None:
            same = (old.spec_hash == study.spec_hash
                    and old.limit == limit)
            if same and old.complete:  # an edited [expect] is recorded
                from vsexp.run.runner.record import _as_written

                if old.record(_as_written(study)):
                    store.write_manifest(old)
                return 0, int(old.episodes), time.perf_counter() - t0, store
            if not same:
                raise VsexpError(f"{store.root}: stored results belong to another version of "
                                 "this experiment (or another --limit); rerun with --force to "
                                 "discard them and start afresh")
        table = table_of(study, limit)
        n = len(table)
        chunk = f"0-{max(n - 1, 0)}"
        meta = {"experiment": study.name, "chunk": chunk, "spec_hash": study.spec_hash,
                "master_seed": study.seed}
        import vsexp

        meta.update(vsexp_version=vsexp.__version__, engine_version=vsexp.ENGINE_VERSION)
        store.tidy(keep=set())
        store.write_part("runs", chunk, st.with_metadata(
            pa.Table.from_pandas(table, preserve_index=False), meta))
        seconds = time.perf_counter() - t0
        store.write_manifest(_manifest(study, n, limit, chunk, seconds))
    return n, 0, seconds, store


def show_text(manifest: Manifest, table: pd.DataFrame) -> str:
    """`vsexp show` of an analysis: its summary table and its sentences."""
    analysis, settings = stored_settings(manifest)
    if table.empty:
        return "no rows stored"
    data = table.drop(columns=["episode_index", "episode_id"])
    return "\n".join([analysis.summary(data).to_string(index=False), "",
                      *analysis.sentences(data, settings)])


def run_command(study: AnalysisStudy, results: str | Path, limit: int | None, force: bool,
                executor: str, scheduler: str | None, chunk_size: int | None,
                chunk_timeout: float | None, say: Any) -> int:
    """`vsexp run` of an analysis: compute, store, check [expect]; the exit code (0, or 1 when
    an expectation fails). Options for distributing episodes do not apply and are refused."""
    from vsexp.config.expect import check, format_outcomes

    for given, option in ((executor != "local" or scheduler, "--executor dask / --scheduler"),
                          (chunk_size is not None, "--chunk-size"),
                          (chunk_timeout is not None, "--chunk-timeout")):
        if given:
            raise VsexpError(f"{option}: {study.name} is an analysis, computed as one "
                             "vectorised table in this process; remove the option")
    n, stored, seconds, store = run(study, results, limit, force)
    say(f"{study.name}: {n} configurations computed, {stored} already stored, "
        f"{seconds:.1f} s -> {store.root}")
    if not len(study.expect):
        return 0
    outcomes = check(study.expect, store.load_runs())
    say(format_outcomes(outcomes))
    return 0 if all(o.ok for o in outcomes) else 1


def plan_text(study: AnalysisStudy, limit: int | None) -> str:
    """`vsexp plan` of an analysis: every setting with its meaning, and the rows to compute."""
    from vsexp.run.runner import subset

    a = study.analysis
    lines = [f"experiment {study.name}: {' '.join(study.description.split())}",
             f"file {study.path}  spec hash {study.spec_hash[:16]}",
             f"analysis {a.name}: {' '.join(a.doc.split())}", "settings:"]
    for s in a.settings:
        lines.append(f"  analysis.{s.key} = {study.settings[s.key]}  # {s.doc}")
    total = study.count()
    n = len(subset(total, limit))
    lines.append(f"rows {n}" + (f" (of {total}, --limit {limit})" if n < total else "")
                 + ", computed in this process, no episodes")
    lines.append("columns: " + ", ".join(a.columns))
    return "\n".join(lines)
