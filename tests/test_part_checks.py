"""Readers check every part against the manifest, as the runner does: a part copied under another
chunk's name, one with more rows than its chunk has episodes, or one without `episode_index`
makes `show`, `check`, `query` and `ls` refuse with one line and exit 2 (before: `show` lost a
group, `query` counted 32 rows for 16 ids and `ls` said complete)."""

from __future__ import annotations

import shutil

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from runner_helpers import write_sweep

from vsexp.cli import main
from vsexp.store import store as st

NAME = "t_parts"


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    from vsexp.config.spec import load_experiment
    from vsexp.run import runner

    tmp = tmp_path_factory.mktemp("parts")
    exp = load_experiment(write_sweep(tmp, NAME, niter=10, repeats=2))
    res = runner.run(exp, tmp / "res", chunk_size=4, workers=1)
    assert res.ok and res.ran == 8
    return tmp / "res"


def _copy(stored, tmp_path):
    copy = tmp_path / "res"
    shutil.copytree(stored, copy)
    return copy, sorted((copy / NAME / "runs").iterdir())


def _copied_under_another_name(parts):
    shutil.copyfile(parts[0], parts[1])
    return parts[1], "it holds chunk '000-00000', not 001-00000"


def _too_many_rows(parts):
    table = pq.read_table(parts[0])
    pq.write_table(pa.concat_tables([table] * 10), parts[0])  # its metadata kept
    return parts[0], "it holds 40 rows, and its chunk 4 episodes"


def _no_episode_index(parts):
    table = pq.read_table(parts[0])
    pq.write_table(table.drop_columns(["episode_index"]), parts[0])
    return parts[0], "it has no episode_index column"


@pytest.mark.parametrize("damage", [_copied_under_another_name, _too_many_rows,
                                    _no_episode_index])
@pytest.mark.parametrize("command", [["show", NAME], ["check", NAME], ["ls"],
                                     ["query", "SELECT count(*) FROM runs"]])
def test_a_part_that_is_not_the_recorded_one_is_refused_in_one_line(stored, tmp_path, damage,
                                                                    command):
    copy, parts = _copy(stored, tmp_path)
    assert len(parts) == 2
    path, why = damage(parts)
    r = CliRunner().invoke(main, [*command, "--results", str(copy)])
    assert r.exit_code == 2, r.output
    line = r.output.strip().splitlines()[-1]
    assert line == (f"error: {path}: {why}; it is not the part the manifest records: run the "
                    "experiment again with --force to recompute it")
    assert len([x for x in r.output.splitlines() if x.startswith("error")]) == 1


def test_the_recorded_parts_pass(stored):
    for command in (["show", NAME], ["check", NAME], ["ls"],
                    ["query", "SELECT count(*) AS n, count(DISTINCT episode_id) AS ids FROM runs"]):
        r = CliRunner().invoke(main, [*command, "--results", str(stored)])
        assert r.exit_code == 0, r.output
    assert r.output.split() == ["n", "ids", "8", "8"]
    m = st.Store(stored, NAME).read_manifest()
    assert all(st.part_problem(p, "runs", p.stem, m.chunks[p.stem], m) is None
               for p in st.Store(stored, NAME).parts("runs", m))
