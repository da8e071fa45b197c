"""SQL over the result database, in place, with DuckDB.

Two views span every experiment under a results folder: `runs` (one row per episode) and `traces`
(one row per recorded step), each with an `experiment` column first. The Parquet parts are read
where they lie; nothing is copied or imported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from vsexp import store as st
from vsexp.errors import VsexpError


def _sql_str(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


def _view_sql(results: str | Path, kind: str) -> str | None:
    parts = []
    for name, files in st.iter_part_files(results, kind):
        listing = ", ".join(_sql_str(str(f)) for f in files)
        parts.append(f"SELECT {_sql_str(name)} AS experiment, * "
                     f"FROM read_parquet([{listing}], union_by_name = true)")
    return " UNION ALL BY NAME ".join(parts) if parts else None


def connect(results: str | Path = "results") -> Any:
    """An in-memory DuckDB connection with the views `runs` and `traces` over `results`."""
    import duckdb
    import pyarrow as pa

    con = duckdb.connect(":memory:")
    empty = {"runs": st.runs_schema({}), "traces": st.traces_schema()}
    for kind, schema in empty.items():
        sql = _view_sql(results, kind)
        if sql is None:  # no parts yet: an empty view with the declared columns
            table = pa.schema([pa.field("experiment", pa.string()), *schema]).empty_table()
            con.register(f"_{kind}_empty", table)
            sql = f"SELECT * FROM _{kind}_empty"
        con.execute(f"CREATE VIEW {kind} AS {sql}")
    return con


def query(sql: str, results: str | Path = "results") -> pd.DataFrame:
    """The result of one SQL statement over the `runs` and `traces` views, as a DataFrame."""
    import duckdb

    con = connect(results)
    try:
        return con.execute(sql).df()
    except duckdb.Error as e:
        msg = " ".join(str(e).split())
        raise VsexpError(f"query failed: {msg}") from None
    finally:
        con.close()
