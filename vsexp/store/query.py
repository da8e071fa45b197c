"""SQL over the result database, in place, with DuckDB.

Two views span every experiment under a results folder: `runs` (one row per episode) and `traces`
(one row per recorded step), each with an `experiment` column first. They hold exactly the parts
each experiment's manifest records (a part the manifest does not list is not read, and nothing is
globbed); the Parquet parts are read where they lie, through Arrow datasets, and nothing is copied
or imported. Given how to decompose a pose (`PoseParts`), `runs` also has every pose
setting's parts as columns, and `traces` every episode's swept settings and pose parts, both
computed in the view.

By default DuckDB is confined: it may not touch the file system at all (no COPY ... TO, no
read_text or read_parquet of other files, no ATTACH, no extensions), and the configuration is
locked so a query cannot lift that. The parts reach it only through the datasets registered here,
which are read-only. `unsafe=True` (`vsexp query --unsafe`) opens the full engine.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from vsexp.common.errors import VsexpError
from vsexp.store import store as st
from vsexp.store.manifest import Manifest

CONFINED = {
    "enable_external_access": False,
    "autoinstall_known_extensions": False,
    "autoload_known_extensions": False,
    "python_enable_replacements": False,
    "lock_configuration": True,
}
"""DuckDB settings of a confined connection (`lock_configuration` last, once the progress bar is
off: nothing changes after)."""
TIMEOUT = 300.0
"""Seconds a query may run by default (`vsexp query --timeout`)."""
MEMORY_GB = 2.0
"""GB of memory a query may hold by default (`vsexp query --memory-gb`): DuckDB's memory_limit,
beyond which a query fails ("Out of Memory Error") instead of exhausting the machine."""
THREADS = 2
"""DuckDB's threads: the machine's cores are shared."""


def bounds(memory_gb: float = MEMORY_GB) -> dict[str, Any]:
    """DuckDB settings that bound a query's memory and threads."""
    return {"memory_limit": f"{memory_gb * 1000:.0f}MB", "threads": THREADS}


def run_bounded(con: Any, sql: str, fetch: Callable[[Any], Any],
                timeout: float = TIMEOUT) -> Any:
    """`fetch(con.execute(sql))`, interrupted (`con.interrupt()`) on Ctrl-C or after `timeout`
    seconds. DuckDB runs it in a thread while this one waits: a signal handler runs in the main
    thread only, between Python instructions, never during a call into DuckDB. Ctrl-C re-raises
    KeyboardInterrupt once DuckDB has stopped; the timeout is a `VsexpError`."""
    box: dict[str, Any] = {}
    done = threading.Event()  # not Thread.join: a Ctrl-C inside join leaves it thinking "ended"

    def work() -> None:
        try:
            box["result"] = fetch(con.execute(sql))
        except BaseException as e:  # handed to the waiting thread
            box["error"] = e
        finally:
            done.set()

    def stop() -> None:
        while not done.wait(0.05):  # DuckDB looks for an interrupt between its tasks
            con.interrupt()

    threading.Thread(target=work, name="vsexp-query", daemon=True).start()
    deadline = time.monotonic() + timeout
    try:
        while not done.wait(0.05):
            if time.monotonic() > deadline:
                stop()
                raise VsexpError(f"query stopped after {timeout:g} s (the time limit; "
                                 "vsexp query --timeout SECONDS sets it)")
    except KeyboardInterrupt:
        stop()
        raise
    if "error" in box:
        raise box["error"]
    return box["result"]


def _sql_str(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


def _datasets(results: str | Path, kind: str) -> list[tuple[str, dict[str, Any], Any]]:
    """(experiment, manifest, Arrow dataset of exactly the `kind` parts its manifest records)
    for every experiment under `results` that has any; a damaged store or part is a
    `VsexpError`."""
    import pyarrow as pa
    import pyarrow.dataset as ds

    out = []
    for name, manifest, problem in st.scan(results):
        if problem is not None:
            raise VsexpError(problem)
        files = st.Store(results, name).parts(kind, manifest)
        if not files:
            continue
        schemas = [st.read_part_schema(f) for f in files]
        try:
            schema = pa.unify_schemas(schemas)
        except pa.ArrowException as e:
            raise VsexpError(f"{files[0].parents[1]}: its {kind} parts do not share one schema "
                             f"({' '.join(str(e).split())})") from None
        out.append((name, manifest,
                    ds.dataset([str(f) for f in files], schema=schema, format="parquet")))
    return out


@dataclass(frozen=True)
class PoseParts:
    """How the views show each pose setting's parts as columns (`initial.pose.yaw`), as plots
    do: `keys` the pose settings, `names` their parts in order, and `decompose` the function
    plots decompose stored pose texts with ((n,) texts -> (n, len(names)) floats, NaN for a
    missing one). Given by the caller: the store knows no pose."""

    keys: tuple[str, ...]
    names: tuple[str, ...]
    decompose: Callable[[list[Any]], Any]


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _pose_columns(manifest: Manifest, columns: list[str], poses: PoseParts
                  ) -> list[tuple[str, str]]:
    """(column, SQL expression) of the parts of every pose setting a runs part lacks: decomposed
    from its swept pose column in the query (`_pose_parts`, nothing stored), or the constant
    parts of the experiment's base value."""
    import numpy as np

    base = (manifest.resolved or {}).get("base") or {}
    out = []
    for key in poses.keys:
        wanted = [f"{key}.{p}" for p in poses.names]
        if key in columns:
            out += [(c, f"_pose_parts({_quote(key)})[{j + 1}]")
                    for j, c in enumerate(wanted) if c not in columns]
        elif isinstance(base.get(key), str):
            parts = np.asarray(poses.decompose([base[key]]), dtype=float)[0]
            out += [(c, f"CAST({float(v)!r} AS DOUBLE)")
                    for v, c in zip(parts.tolist(), wanted, strict=True) if c not in columns]
    return out


def _register_pose_parts(con: Any, poses: PoseParts) -> None:
    """The SQL function `_pose_parts(text) -> DOUBLE[]` (`PoseParts.decompose`), vectorised
    over Arrow arrays."""
    import duckdb
    import numpy as np
    import pyarrow as pa

    def parts(texts: Any) -> Any:  # DuckDB evaluates the annotations: module names only
        values = np.asarray(poses.decompose(texts.to_pylist()), dtype=float)
        return pa.array(list(values), type=pa.list_(pa.float64()))

    con.create_function("_pose_parts", parts, [duckdb.sqltype("VARCHAR")],
                        duckdb.list_type(duckdb.sqltype("DOUBLE")), type="arrow")


def connect(results: str | Path = "results", unsafe: bool = False,
            memory_gb: float = MEMORY_GB, poses: PoseParts | None = None) -> Any:
    """An in-memory DuckDB connection with the views `runs` and `traces` over `results`, confined
    (see the module's docstring) unless `unsafe`, and bounded (`bounds`).

    With `poses`, `runs` has the parts of every pose setting as columns, and `traces` every
    episode's swept settings and pose parts beside its steps (joined from `runs` in the view,
    so no query needs the join, and nothing is copied)."""
    import duckdb
    import pyarrow as pa

    confined = {} if unsafe else {k: v for k, v in CONFINED.items() if k != "lock_configuration"}
    con = duckdb.connect(":memory:", config={**bounds(memory_gb), **confined})
    con.execute("SET enable_progress_bar = false")  # DuckDB draws it on stdout, in the output
    if poses is not None:
        _register_pose_parts(con, poses)
    if not unsafe:
        con.execute("SET lock_configuration = true")
    empty = {"runs": st.runs_schema({}), "traces": st.traces_schema()}
    settings: dict[str, None] = {}  # the traces view's columns from runs, in order
    for kind, schema in empty.items():
        selects = []
        for i, (name, manifest, dataset) in enumerate(_datasets(results, kind)):
            con.register(f"_{kind}_{i}", dataset)
            names = dataset.schema.names
            extra = (_pose_columns(manifest, names, poses)
                     if kind == "runs" and poses is not None else [])
            if kind == "runs":  # its swept settings and pose parts, for the traces view
                parts = poses.keys if poses is not None else ()
                settings.update(dict.fromkeys(c for c in names if c in
                                              (manifest.swept or [])
                                              or c.rpartition(".")[0] in parts))
                settings.update(dict.fromkeys(c for c, _ in extra))
            selects.append(f"SELECT {_sql_str(name)} AS experiment, *"
                           + "".join(f", {x} AS {_quote(c)}" for c, x in extra)
                           + f" FROM _{kind}_{i}")
        if not selects:  # no parts yet: an empty view with the declared columns
            table = pa.schema([pa.field("experiment", pa.string()), *schema]).empty_table()
            con.register(f"_{kind}_empty", table)
            selects = [f"SELECT * FROM _{kind}_empty"]
        union = " UNION ALL BY NAME ".join(selects)
        if kind == "traces" and settings:
            joined = ", ".join(f"r.{_quote(c)}" for c in settings)
            union = (f"SELECT t.*, {joined} FROM ({union}) t LEFT JOIN runs r "
                     "ON t.experiment = r.experiment AND t.episode_id = r.episode_id")
        con.execute(f"CREATE VIEW {kind} AS {union}")
    return con


def query(sql: str, results: str | Path = "results", unsafe: bool = False,
          timeout: float = TIMEOUT, memory_gb: float = MEMORY_GB,
          poses: PoseParts | None = None) -> pd.DataFrame:
    """The result of one SQL statement over the `runs` and `traces` views, as a DataFrame; at
    most `timeout` seconds and `memory_gb` GB, and Ctrl-C stops it (`run_bounded`)."""
    import duckdb

    try:
        con = connect(results, unsafe, memory_gb, poses)
    except duckdb.Error as e:
        raise VsexpError(f"{results}: the stored parts cannot be opened: "
                         f"{' '.join(str(e).split())}") from None
    try:
        return run_bounded(con, sql, lambda r: r.df(), timeout)
    except duckdb.Error as e:
        msg = " ".join(str(e).split())
        if isinstance(e, duckdb.PermissionException) and not unsafe:
            msg += " (vsexp query reads only the stored parts; --unsafe opens the full engine)"
        raise VsexpError(f"query failed: {msg}") from None
    finally:
        con.close()
