"""Compare two results folders value by value: are the stored runs (and traces) bit-identical?

    python bench/compare_results.py BEFORE AFTER [--runs-only] [--ignore COLUMN ...]

Made for refactoring: run every experiment with the old tree and with the new one
(`bench/run_experiments.sh TREE RESULTS`), then compare the folders. Each experiment folder
(one holding a `manifest.json`) is read from its Parquet parts directly, without vsexp, so
trees whose store code differs can be compared. Runs rows are matched by `episode_id`, trace
rows by (`episode_id`, `step`); every column the two share is compared exactly: floats bit for
bit (any NaN equals any NaN, as the engine writes NaN where a value does not exist), lists
element by element, nulls only with nulls.

Prints one line per difference (experiment, part, column, rows that differ, the largest
absolute difference, the first episode that differs), then a summary line. Differences are: an
experiment in one folder only, rows in one only, columns in one only, and values. The manifests'
engine version and spec hash are printed as notes when they differ (a new engine version changes
the hash without changing any number). Exit code 0: identical; 1: a difference; 2: bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

KEYS = {"runs": ("episode_id",), "traces": ("episode_id", "step")}


@dataclass
class Difference:
    experiment: str
    part: str
    column: str
    rows: str
    max_abs: str = ""
    first: str = ""


def experiments(folder: Path) -> dict[str, Path]:
    """The experiment folders of a results folder: those holding a manifest."""
    return {p.parent.name: p.parent for p in sorted(folder.glob("*/manifest.json"))}


def read_part(folder: Path, kind: str) -> pa.Table | None:
    """Every `kind` part of one experiment as one table (None if it has none), sorted by key."""
    files = sorted((folder / kind).glob("*.parquet"))
    if not files:
        return None
    tables = [pq.read_table(f) for f in files]
    schema = pa.unify_schemas([t.schema for t in tables], promote_options="permissive")
    table = pa.concat_tables([t.cast(schema) for t in tables]).replace_schema_metadata(None)
    return table.sort_by([(k, "ascending") for k in KEYS[kind]])


def _float_bits_differ(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    same = (a.view(np.int64) == b.view(np.int64)) | (np.isnan(a) & np.isnan(b))
    return ~same


def _differ(a: pa.Array, b: pa.Array) -> tuple[np.ndarray, float | None]:
    """Which rows of two arrays of one type differ, and the largest |a - b| among numbers."""
    null_a = np.asarray(a.is_null(), dtype=bool)
    null_b = np.asarray(b.is_null(), dtype=bool)
    differ = null_a != null_b
    both = ~null_a & ~null_b
    if pa.types.is_list(a.type) or pa.types.is_large_list(a.type):
        len_a = np.asarray(pc.fill_null(pc.list_value_length(a), 0), dtype=np.int64)
        len_b = np.asarray(pc.fill_null(pc.list_value_length(b), 0), dtype=np.int64)
        differ |= both & (len_a != len_b)
        keep = both & (len_a == len_b)
        va = pc.list_flatten(a.filter(pa.array(keep)))
        vb = pc.list_flatten(b.filter(pa.array(keep)))
        inner, worst = _differ(va, vb)
        rows = np.flatnonzero(keep)
        owner = np.repeat(rows, len_a[keep])
        differ[np.unique(owner[inner])] = True
        return differ, worst
    if pa.types.is_floating(a.type):
        x = np.asarray(a.fill_null(0.0).to_numpy(zero_copy_only=False), dtype=np.float64)
        y = np.asarray(b.fill_null(0.0).to_numpy(zero_copy_only=False), dtype=np.float64)
        bad = both & _float_bits_differ(x, y)
        differ |= bad
        with np.errstate(invalid="ignore"):
            delta = np.abs(x[bad] - y[bad])
        return differ, float(np.nanmax(delta)) if np.any(np.isfinite(delta)) else None
    if pa.types.is_integer(a.type):
        x = np.asarray(a.fill_null(0).to_numpy(zero_copy_only=False), dtype=np.int64)
        y = np.asarray(b.fill_null(0).to_numpy(zero_copy_only=False), dtype=np.int64)
        bad = both & (x != y)
        differ |= bad
        return differ, float(np.abs(x[bad] - y[bad]).max()) if bad.any() else None
    xs, ys = a.to_pylist(), b.to_pylist()
    differ |= both & np.array([x != y for x, y in zip(xs, ys, strict=True)], dtype=bool)
    return differ, None


def compare_tables(name: str, kind: str, a: pa.Table, b: pa.Table,
                   ignore: set[str]) -> list[Difference]:
    """Differences between one experiment's `kind` tables in the two folders."""
    out: list[Difference] = []
    keys = KEYS[kind]
    for col in sorted((set(a.column_names) ^ set(b.column_names)) - ignore):
        where = "before" if col in a.column_names else "after"
        out.append(Difference(name, kind, col, f"column only {where}"))

    def key_of(t: pa.Table) -> list[tuple]:
        return list(zip(*(t.column(k).to_pylist() for k in keys), strict=True))

    ka, kb = key_of(a), key_of(b)
    if ka != kb:
        only_a, only_b = sorted(set(ka) - set(kb)), sorted(set(kb) - set(ka))
        if len(set(ka)) != len(ka) or len(set(kb)) != len(kb):
            out.append(Difference(name, kind, "/".join(keys), "keys repeat within a folder"))
            return out
        if only_a:
            out.append(Difference(name, kind, "/".join(keys), f"{len(only_a)} rows only before",
                                  first=str(only_a[0])))
        if only_b:
            out.append(Difference(name, kind, "/".join(keys), f"{len(only_b)} rows only after",
                                  first=str(only_b[0])))
        shared = set(ka) & set(kb)
        a = a.filter(pa.array([k in shared for k in ka]))
        b = b.filter(pa.array([k in shared for k in kb]))
        ka = key_of(a)
    for col in [c for c in a.column_names if c in b.column_names and c not in ignore]:
        x, y = a.column(col).combine_chunks(), b.column(col).combine_chunks()
        if x.type != y.type:
            out.append(Difference(name, kind, col, f"type {x.type} before, {y.type} after"))
            continue
        differ, worst = _differ(x, y)
        if differ.any():
            out.append(Difference(name, kind, col, f"{int(differ.sum())} of {len(differ)}",
                                  "" if worst is None else f"{worst:.3g}",
                                  str(ka[int(np.flatnonzero(differ)[0])][0])))
    return out


def _manifest(folder: Path) -> dict:
    try:
        return json.loads((folder / "manifest.json").read_text())
    except (OSError, ValueError):
        return {}


def compare(before: Path, after: Path, traces: bool = True,
            ignore: frozenset[str] = frozenset()) -> tuple[list[Difference], list[str], str]:
    """All differences between two results folders, notes, and a summary line."""
    diffs: list[Difference] = []
    notes: list[str] = []
    ea, eb = experiments(before), experiments(after)
    for name in sorted(set(ea) ^ set(eb)):
        diffs.append(Difference(name, "", "", "experiment only " +
                                ("before" if name in ea else "after")))
    rows = {"runs": 0, "traces": 0}
    for name in sorted(set(ea) & set(eb)):
        ma, mb = _manifest(ea[name]), _manifest(eb[name])
        for key in ("engine_version", "spec_hash", "state"):
            if ma.get(key) != mb.get(key):
                notes.append(f"note: {name}: {key} {ma.get(key)} before, {mb.get(key)} after")
        for kind in ("runs", "traces") if traces else ("runs",):
            a, b = read_part(ea[name], kind), read_part(eb[name], kind)
            if a is None and b is None:
                continue
            if a is None or b is None:
                diffs.append(Difference(name, kind, "", f"{kind} only "
                                        + ("after" if a is None else "before")))
                continue
            rows[kind] += a.num_rows
            diffs += compare_tables(name, kind, a, b, set(ignore))
    n = len(set(ea) & set(eb))
    summary = (f"{n} experiments, {rows['runs']} runs rows"
               + (f", {rows['traces']} trace rows" if traces else "") + " compared: "
               + (f"{len(diffs)} differences" if diffs else "identical"))
    return diffs, notes, summary


def table(diffs: list[Difference]) -> str:
    """The differences as an aligned text table."""
    head = ("experiment", "part", "column", "rows differing", "max |diff|", "first episode")
    body = [(d.experiment, d.part, d.column, d.rows, d.max_abs, d.first) for d in diffs]
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in [head, *body])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("before", type=Path, help="the results folder of the old tree")
    parser.add_argument("after", type=Path, help="the results folder of the new tree")
    parser.add_argument("--runs-only", action="store_true", help="skip the traces")
    parser.add_argument("--ignore", action="append", default=[], metavar="COLUMN",
                        help="a column not to compare (repeatable)")
    args = parser.parse_args(argv)
    for folder in (args.before, args.after):
        if not folder.is_dir():
            print(f"error: {folder}: not a folder", file=sys.stderr)
            return 2
        if not experiments(folder):
            print(f"error: {folder}: holds no experiment (no */manifest.json)", file=sys.stderr)
            return 2
    diffs, notes, summary = compare(args.before, args.after, not args.runs_only,
                                    frozenset(args.ignore))
    for note in notes:
        print(note)
    if diffs:
        print(table(diffs))
    print(summary)
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
