"""bench/compare_results.py: two results folders of real runs, identical or changed by one ulp,
one row, one trace value, one experiment."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from runner_helpers import ROOT, write_sweep

from vsexp.config.spec import load_experiment
from vsexp.run import runner

SCRIPT = ROOT / "bench" / "compare_results.py"
_spec = importlib.util.spec_from_file_location("compare_results", SCRIPT)
compare_results = sys.modules["compare_results"] = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare_results)


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A results folder with one real experiment (16 episodes, 2 chunks, traces)."""
    folder = tmp_path_factory.mktemp("cmp")
    res = runner.run(load_experiment(write_sweep(folder)), folder / "results", chunk_size=8)
    assert res.ok
    return folder / "results"


def _copy(stored, tmp_path):
    shutil.copytree(stored, tmp_path / "after")
    return tmp_path / "after"


def _rewrite(path, change):
    table = pq.read_table(path)
    pq.write_table(change(table).replace_schema_metadata(table.schema.metadata), path)


def _set(table, column, values):
    i = table.column_names.index(column)
    return table.set_column(i, column, pa.array(values, type=table.schema.field(column).type))


def _cli(*args):
    proc = subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True,
                          text=True, timeout=120)
    return proc.returncode, proc.stdout + proc.stderr


def test_identical_folders_exit_0(stored, tmp_path):
    code, out = _cli(stored, _copy(stored, tmp_path))
    assert code == 0, out
    assert out == "1 experiments, 16 runs rows, 176 trace rows compared: identical\n"


def test_one_ulp_in_one_metric_is_a_difference(stored, tmp_path):
    after = _copy(stored, tmp_path)
    part = after / "t_sweep" / "runs" / "001-00000.parquet"
    episode = pq.read_table(part).column("episode_id")[2].as_py()

    def nudge(t):
        x = t.column("final_enorm").to_numpy().copy()
        x[2] = np.nextafter(x[2], np.inf)
        return _set(t, "final_enorm", x)

    _rewrite(part, nudge)
    code, out = _cli(stored, after)
    assert code == 1, out
    lines = out.splitlines()
    assert lines[0].split() == ["experiment", "part", "column", "rows", "differing", "max",
                                "|diff|", "first", "episode"]
    assert lines[1].split()[:5] == ["t_sweep", "runs", "final_enorm", "1", "of"]
    assert lines[1].split()[-1] == episode
    assert lines[-1] == "1 experiments, 16 runs rows, 176 trace rows compared: 1 differences"


def test_rows_lists_experiments_and_nan_sign_of_zero(stored, tmp_path):
    after = _copy(stored, tmp_path)
    runs = after / "t_sweep" / "runs" / "000-00000.parquet"
    _rewrite(runs, lambda t: t.slice(1))  # drop one row
    traces = sorted((after / "t_sweep" / "traces").glob("*.parquet"))[0]

    def one_pixel(t):
        u = t.column("u").to_pylist()
        u[3][1] += 1.0
        return _set(t, "u", u)

    _rewrite(traces, one_pixel)
    shutil.copytree(after / "t_sweep", after / "t_other")
    (after / "t_other" / "manifest.json").write_text("{}")
    diffs, notes, _ = compare_results.compare(stored, after)
    found = {(d.experiment, d.part, d.column, d.rows) for d in diffs}
    assert ("t_other", "", "", "experiment only after") in found
    assert ("t_sweep", "runs", "episode_id", "1 rows only before") in found
    assert ("t_sweep", "traces", "u", "1 of 176") in found  # and the other trace columns agree
    assert not [d for d in diffs if d.part == "runs" and d.column != "episode_id"]
    assert not [d for d in diffs if d.part == "traces" and d.column != "u"]
    assert compare_results.compare(stored, after, traces=False, ignore=frozenset({"u"}))[2] \
        .startswith("1 experiments, 16 runs rows compared: 2 differences")  # the two above
    assert notes == []
    # an ignored column that both sides have is ignored on both (not "only before")
    ignored = compare_results.compare(stored, after, traces=False,
                                      ignore=frozenset({"group"}))[0]
    assert not [d for d in ignored if d.column == "group"]

    a = pa.array([np.nan, 0.0, 1.0, None])
    assert list(compare_results._differ(a, pa.array([np.nan, -0.0, 1.0, None]))[0]) == [
        False, True, False, False]
    assert list(compare_results._differ(a, pa.array([np.nan, 0.0, None, 1.0]))[0]) == [
        False, False, True, True]


def test_bad_input_exits_2(stored, tmp_path):
    code, out = _cli(stored, tmp_path / "missing")
    assert code == 2 and out == f"error: {tmp_path / 'missing'}: not a folder\n"
    code, out = _cli(tmp_path, stored)
    assert code == 2 and "holds no experiment" in out
