"""SQL over the result database, in place, with DuckDB.

Two views span every experiment under a results folder: `runs` (one row per episode) and `traces`
(one row per recorded step), each with an `experiment` column first. They hold exactly the parts
each experiment's manifest records (a part the manifest does not list is not read, and nothing is
globbed); the Parquet parts are read where they lie, through Arrow datasets, and nothing is copied
or imported.

By default DuckDB is confined: it may not touch the file system at all (no COPY ... TO, no
read_text or read_parquet of other files, no ATTACH, no extensions), and the configuration is
locked so a query cannot lift that. The parts reach it only through the datasets registered here,
which are read-only. `unsafe=True` (`vsexp query --unsafe`) opens the full engine.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from vsexp.common.errors import VsexpError
from vsexp.store import store as st

CONFINED = {
    "enable_external_access": False,
    "autoinstall_known_extensions": False,
    "autoload_known_extensions": False,
    "python_enable_replacements": False,
    "lock_configuration": True,
}
"""DuckDB settings of a confined connection (`lock_configuration` last: nothing changes after)."""


def _sql_str(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


def _datasets(results: str | Path, kind: str) -> list[tuple[str, Any]]:
    """(experiment, Arrow dataset of exactly the `kind` parts its manifest records) for every
    experiment under `results` that has any; a damaged store or part is a `VsexpError`."""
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
        out.append((name, ds.dataset([str(f) for f in files], schema=schema, format="parquet")))
    return out


def connect(results: str | Path = "results", unsafe: bool = False) -> Any:
    """An in-memory DuckDB connection with the views `runs` and `traces` over `results`, confined
    (see the module's docstring) unless `unsafe`."""
    import duckdb
    import pyarrow as pa

    con = duckdb.connect(":memory:", config={} if unsafe else dict(CONFINED))
    empty = {"runs": st.runs_schema({}), "traces": st.traces_schema()}
    for kind, schema in empty.items():
        selects = []
        for i, (name, dataset) in enumerate(_datasets(results, kind)):
            con.register(f"_{kind}_{i}", dataset)
            selects.append(f"SELECT {_sql_str(name)} AS experiment, * FROM _{kind}_{i}")
        if not selects:  # no parts yet: an empty view with the declared columns
            table = pa.schema([pa.field("experiment", pa.string()), *schema]).empty_table()
            con.register(f"_{kind}_empty", table)
            selects = [f"SELECT * FROM _{kind}_empty"]
        con.execute(f"CREATE VIEW {kind} AS {' UNION ALL BY NAME '.join(selects)}")
    return con


def query(sql: str, results: str | Path = "results", unsafe: bool = False) -> pd.DataFrame:
    """The result of one SQL statement over the `runs` and `traces` views, as a DataFrame."""
    import duckdb

    try:
        con = connect(results, unsafe)
    except duckdb.Error as e:
        raise VsexpError(f"{results}: the stored parts cannot be opened: "
                         f"{' '.join(str(e).split())}") from None
    try:
        return con.execute(sql).df()
    except duckdb.Error as e:
        msg = " ".join(str(e).split())
        if isinstance(e, duckdb.PermissionException) and not unsafe:
            msg += " (vsexp query reads only the stored parts; --unsafe opens the full engine)"
        raise VsexpError(f"query failed: {msg}") from None
    finally:
        con.close()
