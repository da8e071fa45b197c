"""An analysis experiment file: loading and validating it, computing and storing its table.

The file has the top-level keys of any experiment (name, description, seed), an `[analysis]`
table (`type` and the analysis's settings) and an `[expect]` table over the analysis's columns
(`vsexp.expect`, with `by`, `where` and `compare` over its axes). Nothing else: no sweep, no
`[report]` (an analysis draws its own figure). `--set analysis.KEY=VALUE` overrides a setting.

The table is stored where a servo experiment keeps its runs, as one part `runs/0-<n-1>.parquet`
written atomically, under a manifest recorded as `complete` last; the manifest's `analysis`
names the analysis, so the readers (`check`, `show`, `report`) know what they read.
"""

from __future__ import annotations

import hashlib
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from vsexp.analysis import ANALYSES, Analysis
from vsexp.errors import Source, SpecError, VsexpError
from vsexp.setting import check_setting
from vsexp.values import canonical_json, jsonable

TOP_KEYS = ("name", "description", "seed", "analysis", "expect")
MAX_ROWS = 1_000_000  # an analysis table larger than this is refused before anything is drawn


@dataclass(frozen=True)
class Axes:
    """An analysis's groupable columns and their values, as `vsexp.expect` asks a sweep."""

    values: dict[str, list[Any]] = field(default_factory=dict)

    def swept_keys(self) -> list[str]:
        return list(self.values)

    def values_of(self, key: str) -> list[Any] | None:
        return self.values.get(key)


@dataclass(frozen=True, eq=False)
class AnalysisStudy:
    """A validated analysis experiment: which analysis, its settings, and its expectations."""

    name: str
    description: str
    path: Path
    text: str
    seed: int
    analysis: Analysis
    settings: dict[str, Any]
    expect: Any
    overrides: tuple[str, ...] = ()
    spec_hash: str = ""

    def resolved(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "seed": self.seed,
                "analysis": {"type": self.analysis.name, **jsonable(self.settings)},
                "expect": jsonable(self.expect.resolved())}

    def count(self) -> int:
        return int(self.analysis.count(self.settings))


def _settings(analysis: Analysis, given: Mapping[str, Any], src: Source) -> dict[str, Any]:
    declared = {s.key: s for s in analysis.settings}
    values = analysis.defaults()
    for k, v in given.items():
        key = f"analysis.{k}"
        if k not in declared:
            from vsexp.spec import suggest

            raise src.error(key, "unknown setting" + suggest(k, declared) + f" of analysis "
                            f"'{analysis.name}'; expected one of " + ", ".join(declared))
        values[k] = check_setting(declared[k], v, key, src)
    problem = analysis.check(values)
    if problem is not None:
        raise src.error(f"analysis.{problem[0]}", problem[1])
    return values


def _hash(analysis: str, settings: Mapping[str, Any], seed: int) -> str:
    """sha256 of what decides the table: the analysis, its settings, the master seed and the
    engine version (the camera model is the engine's)."""
    import vsexp

    payload = {"analysis": analysis, "settings": settings, "seed": seed,
               "engine_version": vsexp.ENGINE_VERSION}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()


def load_study(path: Path, text: str, raw: dict[str, Any],
               overrides: Sequence[str] = ()) -> AnalysisStudy:
    """Validate an analysis experiment (`raw`, the TOML of `path`) with its `--set` overrides;
    raise SpecError on the first mistake."""
    from vsexp import expect as ex
    from vsexp.spec import _check_top, _parse_override, suggest

    parsed = [_parse_override(o) for o in overrides]
    src = Source(path, {k for k, _ in parsed})
    for k in raw:
        if k not in TOP_KEYS:
            hint = suggest(k, TOP_KEYS)
            raise src.error(k, f"not read by an analysis{hint}; an [analysis] file has only "
                            "name, description, seed, [analysis] and [expect] (it draws its "
                            "own figure: no [report])")
    table = raw["analysis"]
    if not isinstance(table, Mapping):
        raise src.error("analysis", f"got {table!r}; expected a table [analysis] with type = "
                        "one of " + ", ".join(ANALYSES))
    table = dict(table)
    expect_raw = raw.get("expect", {})
    if not isinstance(expect_raw, Mapping):
        raise src.error("expect", f"got {expect_raw!r}; expected a table [expect]")
    top = {k: raw[k] for k in ("name", "description", "seed") if k in raw}
    sets: list[tuple[str, Any]] = []
    for key, value in parsed:
        if key in ("name", "description", "seed"):
            top[key] = value
        elif key.startswith("analysis."):
            table[key.removeprefix("analysis.")] = value
        elif key == "expect" or key.startswith("expect."):
            sets.append((key, value))
        else:
            raise SpecError("--set", key, "not a key of an analysis; expected name, seed, "
                            "analysis.<setting> or expect.<...>")
    kind = table.pop("type", None)
    if kind not in ANALYSES:
        hint = suggest(kind, ANALYSES) if isinstance(kind, str) else ""
        raise src.error("analysis.type", f"got {kind!r}{hint}; expected one of "
                        + ", ".join(f"'{a}'" for a in ANALYSES))
    analysis = ANALYSES[kind]
    name, description, seed = _check_top(top, path, src)
    settings = _settings(analysis, table, src)
    n = int(analysis.count(settings))
    if n > MAX_ROWS:
        raise src.error("analysis", f"asks for {n} rows; expected at most {MAX_ROWS}")
    columns = tuple(analysis.columns)
    flat = ex.flatten_expect(expect_raw, src, columns=columns)
    for key, value in sets:
        ex.apply_override(flat, key, value, src, columns=columns)
    axes = Axes(analysis.axes_of(settings))
    expect = ex.parse_expect(flat, src, axes, columns=columns)
    for c in (*expect.checks, *expect.compares):
        metric = getattr(c, "name", None) or c.metric
        if c.status or ex.SHORTCUTS.get(metric, metric).startswith("fraction_status."):
            raise src.error(f"expect.{metric}", "an analysis table has no status; expected "
                            "count or <aggregate>.<column> with columns " + ", ".join(columns))
    study = AnalysisStudy(name, description, path, text, seed, analysis, settings, expect,
                          tuple(overrides))
    object.__setattr__(study, "spec_hash", _hash(kind, settings, seed))
    return study


# --------------------------------------------------------------------------- computing, storing


def table_of(study: AnalysisStudy, limit: int | None = None) -> pd.DataFrame:
    """The analysis table (its rows, or an evenly spread subset of `limit` of them) with the
    store's row keys `episode_index` and `episode_id` first."""
    from vsexp.runner import subset

    rows = subset(study.count(), limit)
    table = study.analysis.compute(study.settings, study.seed, rows)
    if list(table.columns) != list(study.analysis.columns):  # a declaration bug, not input
        raise VsexpError(f"analysis {study.analysis.name} returned columns {list(table.columns)}"
                         f", not its declared {list(study.analysis.columns)}")
    keys = pd.DataFrame({"episode_index": rows.astype(np.int64),
                         "episode_id": [f"row={i}" for i in rows]})
    return pd.concat([keys, table.reset_index(drop=True)], axis=1)


def _manifest(study: AnalysisStudy, n: int, limit: int | None, chunk: str,
              seconds: float) -> dict[str, Any]:
    import vsexp
    from vsexp.runner import _git_state, _now, _package_versions
    from vsexp.store import SCHEMA_VERSION

    axes = list(study.analysis.axes_of(study.settings))
    now = _now()
    return {
        "schema_version": SCHEMA_VERSION, "name": study.name, "analysis": study.analysis.name,
        "description": study.description, "experiment_file": str(study.path),
        "experiment_text": study.text, "overrides": list(study.overrides),
        "resolved": study.resolved(), "expect": study.expect.resolved(),
        "spec_hash": study.spec_hash, "engine_version": vsexp.ENGINE_VERSION,
        "vsexp_version": vsexp.__version__, "master_seed": study.seed, "git": _git_state(),
        "packages": _package_versions(), "python": sys.version.split()[0],
        "host": socket.gethostname(), "started": now, "ended": now, "state": "complete",
        "episodes": n, "total_episodes": study.count(), "swept": axes, "group_by": axes,
        "layout": {"chunk_size": max(n, 1), "limit": limit},
        "chunks": {chunk: {"group": "analysis", "episodes": n, "first_index": 0,
                           "last_index": max(n - 1, 0), "state": "done", "message": None,
                           "traces": False, "seconds": seconds}},
    }


def run(study: AnalysisStudy, results: str | Path, limit: int | None = None,
        force: bool = False) -> tuple[int, int, float, Any]:
    """Compute and store the table of `study` (unless the same is stored: then nothing runs).

    Returns (rows computed, rows already stored, seconds, store). Refuses, as a servo run
    does, results of another version of the experiment or another `--limit` unless `force`.
    """
    from vsexp import store as st

    t0 = time.perf_counter()
    store = st.Store(results, study.name)
    with store.lock():
        if force:
            store.clear()
        old = store.read_manifest()
        if old is not None:
            same = (old.get("spec_hash") == study.spec_hash
                    and old["layout"].get("limit") == limit)
            if same and old.get("state") == "complete":
                return 0, int(old["episodes"]), time.perf_counter() - t0, store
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


def is_analysis(manifest: Mapping[str, Any] | None) -> bool:
    """Whether a stored manifest is an analysis's."""
    return bool(manifest) and manifest.get("analysis") in ANALYSES


def stored_settings(manifest: Mapping[str, Any]) -> tuple[Analysis, dict[str, Any]]:
    """The analysis and settings a stored table was computed with."""
    resolved = dict(manifest["resolved"]["analysis"])
    return ANALYSES[resolved.pop("type")], resolved


def show_text(manifest: Mapping[str, Any], table: pd.DataFrame) -> str:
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
    from vsexp.expect import check, format_outcomes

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
    from vsexp.runner import subset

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
