"""The result database under attack (issue 9): symbolic links, glob-named files, unrecorded parts,
damaged manifests, parts and locks, a full disk, escape sequences, and SQL that reaches for files
outside the store. Each test reproduces the attack as it was reported, through the real CLI."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from runner_helpers import ROOT, assert_same_results, cli_env, frames, write_sweep

from vsexp.cli import main
from vsexp.common.errors import VsexpError
from vsexp.store import store as st

NAME = "t_sweep"
CHUNKS = 8  # 16 episodes, chunks of 2


def _cli(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def _one_error_line(r, *texts: str) -> str:
    """The run ended with exit 2 and one line `error: ...` holding every text; that line."""
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    for t in texts:
        assert t in lines[0], r.output
    return lines[0]


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> tuple[Path, Path]:
    """(sweep file, results folder) of one complete run of the test sweep: 8 chunks of 2."""
    folder = tmp_path_factory.mktemp("stored")
    sweep = write_sweep(folder)
    sweep.write_text(sweep.read_text() + "\n[expect]\nmedian_steps = { max = 1000 }\n")
    results = folder / "results"
    r = _cli("run", sweep, "--results", results, "-w", 1, "-q", "--chunk-size", 2)
    assert r.exit_code == 0, r.output
    return sweep, results


@pytest.fixture
def copy(stored, tmp_path) -> Path:
    """A private copy of the stored results."""
    out = tmp_path / "results"
    shutil.copytree(stored[1], out)
    return out


def _run_args(stored, results: Path, *extra: object) -> list[object]:
    return ["run", stored[0], "--results", results, "-w", 1, "-q", "--chunk-size", 2, *extra]


def _count(results: Path, sql: str = "SELECT count(*) AS n FROM runs") -> int:
    r = _cli("query", sql, "--results", results, "--format", "csv")
    assert r.exit_code == 0, r.output
    return int(r.output.splitlines()[1])


# --- 1. symbolic links ----------------------------------------------------------------------------


def _outside(tmp_path: Path, part: Path) -> tuple[Path, dict[str, bytes]]:
    """A folder outside the store holding files a careless store would delete."""
    out = tmp_path / "outside"
    out.mkdir()
    files = {"precious.parquet": part.read_bytes(), "draft.tmp": b"draft", "notes.txt": b"notes",
             "000-00000.parquet": part.read_bytes()}
    for n, data in files.items():
        (out / n).write_bytes(data)
    return out, files


def _intact(folder: Path, files: dict[str, bytes]) -> None:
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == files


def test_a_symlinked_runs_folder_is_refused_and_nothing_outside_is_touched(stored, copy,
                                                                           tmp_path):
    runs = copy / NAME / "runs"
    outside, files = _outside(tmp_path, runs / "000-00000.parquet")
    shutil.rmtree(runs)
    runs.symlink_to(outside)
    for extra in ((), ("--force",)):
        _one_error_line(_cli(*_run_args(stored, copy, *extra)), str(runs), "symbolic link")
        _intact(outside, files)
    for args in (["show", NAME], ["check", NAME], ["query", "SELECT count(*) FROM runs"]):
        _one_error_line(_cli(*args, "--results", copy), str(runs), "symbolic link")
    with pytest.raises(VsexpError, match="symbolic link"):
        st.load(NAME, results=copy)
    _intact(outside, files)


def test_a_symlinked_part_or_experiment_folder_is_refused(stored, copy, tmp_path):
    part = copy / NAME / "runs" / "000-00001.parquet"
    target = tmp_path / "elsewhere.parquet"
    shutil.move(part, target)
    part.symlink_to(target)
    _one_error_line(_cli("show", NAME, "--results", copy), str(part), "symbolic link")
    _one_error_line(_cli(*_run_args(stored, copy)), str(part), "symbolic link")
    assert target.exists()
    linked = tmp_path / "linked"
    linked.mkdir()
    (linked / NAME).symlink_to(copy / NAME)
    _one_error_line(_cli("show", NAME, "--results", linked), "symbolic link")
    _one_error_line(_cli(*_run_args(stored, linked, "--force")), "symbolic link")
    assert (copy / NAME / "manifest.json").exists()


def test_force_and_resume_remove_only_files_vsexp_wrote(stored, copy):
    folder = copy / NAME
    foreign = {folder / "runs" / "notes.txt": b"mine", folder / "runs" / "mine.parquet": b"mine",
               folder / "traces" / "keep.tmp": b"mine", folder / "README": b"mine"}
    for p, data in foreign.items():
        p.write_bytes(data)
    m = json.loads((folder / "manifest.json").read_text())
    m["chunks"]["000-00000"]["state"] = "error"  # so the resume has something to rerun
    (folder / "manifest.json").write_text(json.dumps(m))
    r = _cli(*_run_args(stored, copy))
    assert r.exit_code == 0 and "resuming: 7 of 8 chunks stored" in r.output, r.output
    assert all(p.read_bytes() == d for p, d in foreign.items())
    r = _cli(*_run_args(stored, copy, "--force"))
    assert r.exit_code == 0 and "16 episodes run" in r.output, r.output
    assert all(p.read_bytes() == d for p, d in foreign.items())
    assert len(list((folder / "runs").glob("*-*.parquet"))) == CHUNKS


# --- 2. --results "" --------------------------------------------------------------------------


@pytest.mark.parametrize("command", [["run", "{sweep}"], ["plan", "{sweep}"], ["ls"],
                                     ["show", NAME], ["check", NAME], ["query", "SELECT 1"],
                                     ["report", NAME], ["plot", NAME, "--x", "rep", "--y",
                                                        "steps"]])
def test_an_empty_results_folder_is_refused(stored, tmp_path, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    r = _cli(*[str(stored[0]) if a == "{sweep}" else a for a in command], "--results", "")
    assert r.exit_code == 2 and "must not be empty" in r.output, r.output
    assert "Traceback" not in r.output and not list(tmp_path.iterdir())


# --- 3. query is confined -------------------------------------------------------------------------


def test_query_cannot_write_or_read_files_outside_the_store(copy, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("secret")
    out = tmp_path / "out.csv"
    runs = copy / NAME / "runs"
    injected = runs / "999-99999.parquet"
    attacks = [f"COPY (SELECT 1 AS a) TO '{out}'",
               f"SELECT * FROM read_text('{secret}')",
               f"ATTACH '{tmp_path / 'x.duckdb'}' AS x",
               f"COPY (SELECT * FROM runs LIMIT 1) TO '{injected}' (FORMAT parquet)",
               f"COPY (SELECT * FROM runs LIMIT 1) TO '{runs / '000-00000.parquet'}' "
               "(FORMAT parquet, USE_TMP_FILE false)",
               f"SELECT count(*) FROM read_parquet('{runs}/*.parquet')",
               "SET enable_external_access = true",
               "INSTALL httpfs"]
    for sql in attacks:
        _one_error_line(_cli("query", sql, "--results", copy), "query failed")
    assert not out.exists() and not injected.exists() and not (tmp_path / "x.duckdb").exists()
    assert _count(copy) == 16 and pq.read_table(runs / "000-00000.parquet").num_rows == 2
    r = _cli("query", f"SELECT content FROM read_text('{secret}')", "--results", copy,
             "--unsafe", "--format", "csv")
    assert r.exit_code == 0 and r.output.splitlines() == ["content", "secret"], r.output


# --- 4. glob characters ---------------------------------------------------------------------------


def test_a_file_named_with_glob_characters_is_not_expanded(copy):
    runs = copy / NAME / "runs"
    shutil.copy(runs / "000-00000.parquet", runs / "*.parquet")
    shutil.copy(runs / "000-00001.parquet", runs / "[0]*.parquet")
    assert _count(copy) == 16
    assert len(st.load(NAME, results=copy)[0]) == 16
    odd = copy.parent / "r[1]*?"  # glob characters in the results folder's own path
    shutil.copytree(copy, odd)
    assert _count(odd) == 16


# --- 5. the manifest is the truth -----------------------------------------------------------------


def test_readers_see_exactly_what_the_manifest_records_and_resume_tidies(stored, copy):
    """The state a kill of the parent leaves right after a runs part is renamed into place: the
    part is there, its traces part and the manifest update are not."""
    folder = copy / NAME
    m = json.loads((folder / "manifest.json").read_text())
    m["state"] = "running"
    m["chunks"]["001-00002"]["state"] = "pending"
    (folder / "manifest.json").write_text(json.dumps(m))
    (folder / "traces" / "001-00002.parquet").unlink()
    steps_in_chunk = pq.read_table(stored[1] / NAME / "traces" / "001-00002.parquet").num_rows
    all_steps = _count(stored[1], "SELECT count(*) FROM traces")

    assert any(ln.startswith(NAME) and " 14/16 " in ln
               for ln in _cli("ls", "--results", copy).output.splitlines())
    assert "episodes 14/16" in _cli("show", NAME, "--results", copy).output
    assert _count(copy) == 14
    assert _count(copy, "SELECT count(*) FROM traces") == all_steps - steps_in_chunk
    runs, traces = st.load(NAME, results=copy)
    assert len(runs) == 14 and len(traces) == all_steps - steps_in_chunk
    assert "checking the 14 episodes stored" in _cli("check", NAME, "--results", copy).output

    r = _cli(*_run_args(stored, copy))
    assert r.exit_code == 0 and "resuming: 7 of 8 chunks stored" in r.output, r.output
    assert_same_results(frames(copy, NAME), frames(stored[1], NAME))


# --- 6. damaged stores ----------------------------------------------------------------------------

DEEP = "[" * 100_000 + "]" * 100_000

DAMAGES = {
    "a list": (lambda m: [1, 2], "expected an object, got a list"),
    "chunks 5": (lambda m: {**m, "chunks": 5}, "chunks: expected an object, got 5"),
    "a chunk entry 5": (lambda m: {**m, "chunks": {**m["chunks"], "000-00000": 5}},
                        "chunks.000-00000: expected an object, got 5"),
    "episodes many": (lambda m: {**m, "episodes": "many"},
                      "episodes: expected a non-negative integer, got 'many'"),
    "layout null": (lambda m: {**m, "layout": None}, "layout: expected an object, got None"),
    "overrides 5": (lambda m: {**m, "overrides": 5}, "overrides: expected a list, got 5"),
    "git 5": (lambda m: {**m, "git": 5}, "git: expected an object, got 5"),
    "deep": (lambda m: DEEP, "nested too deeply"),
    "a chunk id that is a path": (
        lambda m: {**m, "chunks": {"../../../x": m["chunks"]["000-00000"]}},
        "unexpected key '../../../x'"),
}


def _damage(results: Path, name: str, how: str) -> Path:
    path = results / name / "manifest.json"
    m = DAMAGES[how][0](json.loads(path.read_text()))
    path.write_text(m if isinstance(m, str) else json.dumps(m))
    return path


@pytest.mark.parametrize("how", list(DAMAGES))
def test_a_damaged_manifest_is_one_line_naming_the_file_in_every_command(stored, copy, how):
    path = _damage(copy, NAME, how)
    what = DAMAGES[how][1]
    for args in (["show", NAME], ["check", NAME], ["query", "SELECT 1"], ["plan", stored[0]],
                 ["run", stored[0], "-q"]):
        _one_error_line(_cli(*args, "--results", copy), str(path), what)
    r = _cli("ls", "--results", copy)
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert r.output.splitlines()[-1] == _cli("show", NAME, "--results", copy).output.strip()
    with pytest.raises(VsexpError, match="not a valid manifest"):
        st.load(NAME, results=copy)
    # the report: a chapter experiment's manifest damaged the same way
    shutil.copytree(copy / NAME, copy / "ch15_pbvs")
    r = _cli("report", "15.5", "--results", copy, "--out", copy / "figures")
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert str(copy / "ch15_pbvs" / "manifest.json") in r.output and what in r.output


def test_run_force_recomputes_a_damaged_manifest(stored, copy):
    _damage(copy, NAME, "chunks 5")
    _one_error_line(_cli(*_run_args(stored, copy)), "--force")
    r = _cli(*_run_args(stored, copy, "--force"))
    assert r.exit_code == 0 and "16 episodes run" in r.output, r.output
    assert_same_results(frames(copy, NAME), frames(stored[1], NAME))


@pytest.mark.parametrize("damage", [b"", b"garbage", "truncated"])
def test_a_damaged_part_is_one_line_naming_it(copy, damage):
    part = copy / NAME / "runs" / "000-00001.parquet"
    part.write_bytes(part.read_bytes()[:-20] if damage == "truncated" else damage)
    for args in (["query", "SELECT count(*) FROM runs"], ["show", NAME], ["check", NAME]):
        _one_error_line(_cli(*args, "--results", copy), str(part), "not a readable Parquet part")


def test_part_metadata_of_the_wrong_shape_means_the_chunk_is_computed_again(stored, copy):
    parts = copy / NAME / "runs"
    for cid, meta in (("000-00000", DEEP), ("000-00001", "[1, 2]"), ("000-00002",
                                                                    '{"chunk": 5}')):
        table = pq.read_table(parts / f"{cid}.parquet")
        pq.write_table(table.replace_schema_metadata({b"vsexp": meta.encode()}),
                       parts / f"{cid}.parquet")
        assert st.part_metadata(parts / f"{cid}.parquet") == {}
    r = _cli("plan", stored[0], "--results", copy)
    assert r.exit_code == 0 and "stored 5 of 8 chunks" in r.output, r.output
    r = _cli(*_run_args(stored, copy))
    assert r.exit_code == 0 and "resuming: 5 of 8 chunks stored, running 3" in r.output, r.output
    assert_same_results(frames(copy, NAME), frames(stored[1], NAME))


# --- 7. locks -------------------------------------------------------------------------------------

UNREADABLE_LOCKS = {"a list": "[1, 2]", "a string": '"x"', "garbage": "{\"pid\": 1",
                    "pid not a number": json.dumps({"pid": "1", "host": socket.gethostname()})}


@pytest.mark.parametrize("content", list(UNREADABLE_LOCKS))
def test_an_unreadable_lock_is_refused_while_young_and_taken_over_when_old(stored, copy,
                                                                           content):
    lock = copy / NAME / ".lock"
    lock.write_text(UNREADABLE_LOCKS[content])
    r = _cli(*_run_args(stored, copy))
    line = _one_error_line(r, str(lock), "unreadable", "try again in a few seconds")
    assert "pid None" not in line
    assert "running" in _cli("ls", "--results", copy).output
    old = time.time() - st.LOCK_GRACE - 1
    os.utime(lock, (old, old))
    assert "running" not in _cli("ls", "--results", copy).output
    r = _cli(*_run_args(stored, copy))
    assert r.exit_code == 0, r.output
    assert f"note: taking over the stale lock {lock}: it is unreadable" in r.output
    assert not lock.exists()


def test_an_empty_lock_file_names_nobody_and_is_taken(stored, copy):
    """A lock file no process has locked and that names nobody (a taker killed between creating
    and writing it) does not hold a run back."""
    lock = copy / NAME / ".lock"
    lock.write_text("")
    assert "running" not in _cli("ls", "--results", copy).output
    r = _cli(*_run_args(stored, copy))
    assert r.exit_code == 0 and "stale lock" not in r.output, r.output
    assert not lock.exists()


RACE = """\
import os, sys, time
from pathlib import Path
from vsexp.store import store as st
from vsexp.common.errors import VsexpError
lock = st.Store(sys.argv[1], "exp").lock()
time.sleep(max(0.0, float(sys.argv[2]) - time.time()))  # all try at once
try:
    lock.acquire()
except VsexpError as e:
    print("refused", e)
else:
    print("took", lock.path.read_text(), flush=True)
    go = Path(sys.argv[1]) / "go"
    while not go.exists():
        time.sleep(0.02)
    lock.release()
"""


def test_only_one_of_many_racing_runs_takes_the_lock(tmp_path):
    start = time.time() + 4
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(tmp_path), str(start)],
                              env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for _ in range(6)]
    deadline = time.monotonic() + 60
    while sum(p.poll() is not None for p in procs) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    (tmp_path / "go").touch()
    outs = [p.communicate(timeout=60)[0] for p in procs]
    (tmp_path / "go").unlink()
    took = [o for o in outs if o.startswith("took")]
    assert len(took) == 1, outs
    assert json.loads(took[0].split(" ", 1)[1])["host"] == socket.gethostname()
    assert all(o.startswith("refused") and "another run (pid" in o for o in outs
               if o not in took), outs
    assert not list((tmp_path / "exp").iterdir())


# --- 15. a full disk ------------------------------------------------------------------------------

FULL_DISK = """\
import resource, signal, sys
import pyarrow as pa
from vsexp.store import store as st
from vsexp.common.errors import VsexpError
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # past the limit, write() fails with EFBIG
from vsexp.store.manifest import Manifest
s = st.Store(sys.argv[1], "exp")
small = {"name": "exp", "spec_hash": "h", "state": "complete", "episodes": 0,
         "layout": {"chunk_size": 1}, "chunks": {}}
s.write_manifest(Manifest.from_json(small))
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, resource.RLIM_INFINITY))
long = Manifest.from_json({**small, "description": "x" * 100_000})
for what, write in (("manifest", lambda: s.write_manifest(long)),
                    ("part", lambda: s.write_part("runs", "000-00000",
                                                  pa.table({"a": list(range(100_000))})))):
    try:
        write()
    except VsexpError as e:
        print(what, e)
"""


def test_a_full_disk_names_the_file_and_leaves_no_temporary_file(tmp_path):
    """The file size limit (RLIMIT_FSIZE) makes the write fail at the OS as a full disk does."""
    out = subprocess.run([sys.executable, "-c", FULL_DISK, str(tmp_path)], env=cli_env(),
                         capture_output=True, text=True, timeout=60)
    lines = out.stdout.splitlines()
    folder = tmp_path / "exp"
    assert lines == [
        f"manifest {folder / 'manifest.json'}: could not be written (File too large); the "
        "previous version, if any, is unchanged",
        f"part {folder / 'runs' / '000-00000.parquet'}: could not be written (File too large); "
        "the previous version, if any, is unchanged"], out
    assert "description" not in json.loads((folder / "manifest.json").read_text())
    assert sorted(p.name for p in folder.rglob("*")) == ["manifest.json", "runs"]


# --- 17. stored text reaches the terminal without control characters ------------------------------


def test_stored_text_is_printed_without_control_characters(stored, copy):
    path = copy / NAME / "manifest.json"
    m = json.loads(path.read_text())
    evil = "\x1b]0;owned\x07\x1b[2J\x1b[31mred\r\x9b1m\u202e"
    m.update(description=evil, experiment_file=evil, started=evil, ended=evil, state="failed")
    m["git"] = {"commit": evil, "dirty": False}
    m["overrides"] = [evil]
    m["chunks"]["000-00000"].update(state="error", message=evil)
    path.write_text(json.dumps(m))
    outputs = [_cli(*args, "--results", copy).output for args in
               (["ls"], ["show", NAME], ["check", NAME], ["plan", stored[0]])]
    m["spec_hash"] = "changed"  # plan and run then quote the stored overrides
    path.write_text(json.dumps(m))
    outputs += [_cli(*args).output for args in
                (["plan", stored[0], "--results", copy], _run_args(stored, copy))]
    for out in outputs:
        assert not any(c in out for c in "\x1b\x07\r\x9b\u202e"), repr(out)
    assert "red" in outputs[1] and "failed 000-00000: ]0;owned[2J[31mred1m" in outputs[3]
    for i in (1, 4, 5):  # show, plan and run (a conflict) quote the overrides
        assert "--set ]0;owned[2J[31mred1m" in outputs[i], outputs[i]


# --- issue 8: the query example -------------------------------------------------------------------


def test_the_traces_example_of_query_help_reads_one_experiment(tmp_path):
    results = tmp_path / "results"
    r = _cli("run", ROOT / "experiments" / "chapter" / "ibvs.toml", "--results", results, "-q")
    assert r.exit_code == 0, r.output
    shutil.copytree(results / "ch15_ibvs", results / "ch15_ibvs_again")
    help_text = _cli("query", "--help").output
    example = help_text.split('vsexp query "SELECT step, enorm FROM traces', 1)[1]
    sql = "SELECT step, enorm FROM traces " + " ".join(example.split('"', 1)[0].split())
    assert "experiment = 'ch15_ibvs'" in sql
    r = _cli("query", sql, "--results", results, "--format", "csv")
    steps = len(st.load("ch15_ibvs", results=results)[1])
    assert r.exit_code == 0 and len(r.output.splitlines()) == steps + 1 > 2, r.output


def test_a_fifo_in_place_of_a_stored_file_is_never_opened(stored, copy):
    """Reading a FIFO blocks until someone writes to it: the store refuses to open one."""
    part = copy / NAME / "runs" / "000-00001.parquet"
    part.unlink()
    os.mkfifo(part)
    r = _cli("plan", stored[0], "--results", copy)
    assert r.exit_code == 0 and "stored 7 of 8 chunks" in r.output, r.output
    _one_error_line(_cli("show", NAME, "--results", copy), str(part))
    r = _cli("ls", "--results", copy)  # ls checks every recorded part too
    assert r.exit_code == 2 and "damaged" in r.output and str(part) in r.output, r.output
    part.unlink()
    shutil.copyfile(stored[1] / NAME / "runs" / part.name, part)
    lock = copy / NAME / ".lock"
    os.mkfifo(lock)
    assert "running" in _cli("ls", "--results", copy).output
    manifest = copy / NAME / "manifest.json"
    manifest.unlink()
    os.mkfifo(manifest)
    _one_error_line(_cli("show", NAME, "--results", copy), str(manifest), "not a regular file")
