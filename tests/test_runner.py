"""The runner with the real engine, real worker processes and real Parquet parts."""

from __future__ import annotations

import json
import multiprocessing as mp
import re
import time
from pathlib import Path

import faults
import numpy as np
import pytest
from click.testing import CliRunner
from faults import faulty
from runner_helpers import assert_same_results, cli_process, frames

from vsexp.cli import main
from vsexp.common.errors import VsexpError
from vsexp.config.spec import load_experiment
from vsexp.run import runner
from vsexp.run.progress import Progress
from vsexp.store import store


def _run(path, results, *, workers=1, chunk_size=None, limit=None, force=False,
         overrides=(), executor="local", chunk_timeout=None, worker=None):
    exp = load_experiment(path, list(overrides))
    said: list[str] = []
    extra = {} if chunk_timeout is None else {"chunk_timeout": chunk_timeout}
    if worker is not None:
        extra["worker"] = worker
    res = runner.run(exp, results, chunk_size=chunk_size, limit=limit, workers=workers,
                     executor=executor, force=force, say=said.append, **extra)
    return res, said


def test_chunks_are_cut_per_group_with_ids_independent_of_workers(sweep, tmp_path):
    plan = runner.make_plan(load_experiment(sweep), tmp_path, chunk_size=3)
    assert [c.id for c in plan.chunks] == ["000-00000", "000-00001", "000-00002",
                                           "001-00000", "001-00001", "001-00002"]
    assert [c.size for c in plan.chunks] == [3, 3, 2, 3, 3, 2]
    rows = np.concatenate([c.rows for c in plan.chunks])
    assert sorted(rows) == list(range(16))
    for c in plan.chunks:
        assert plan.episodes["group"].iloc[c.rows].nunique() == 1


def test_same_rows_for_any_number_of_workers_and_chunk_size(sweep, baseline, tmp_path):
    res, said = _run(sweep, tmp_path, workers=2, chunk_size=3)
    assert res.ok and said == ["new run: 16 episodes in 6 chunks (2 groups)"]
    got = frames(tmp_path, "t_sweep")
    assert_same_results(got, baseline)
    runs, traces = got
    assert {"controller.jacobian", "controller.gain", "seed", "group", "status"} <= set(runs)
    assert len(traces) and set(traces["episode_id"]) == set(runs["episode_id"])
    assert runs["seed"].nunique() == 16


def test_parts_carry_versioned_metadata_and_manifest_records_the_run(sweep, tmp_path):
    _run(sweep, tmp_path, workers=1, chunk_size=8)
    s = store.Store(tmp_path, "t_sweep")
    meta = store.part_metadata(s.part_path("runs", "000-00000"))
    exp = load_experiment(sweep)
    assert meta["schema_version"] == store.SCHEMA_VERSION
    assert meta["spec_hash"] == exp.spec_hash and meta["master_seed"] == 11
    m = json.loads(s.manifest_path.read_text())
    assert m["state"] == "complete" and m["experiment_text"] == sweep.read_text()
    assert m["resolved"] == json.loads(json.dumps(exp.resolved()))
    assert {"commit", "dirty"} <= set(m["git"]) and m["packages"]["numpy"]
    assert m["sessions"][0]["ran"] == 16 and m["sessions"][0]["ended"]
    assert {c["state"] for c in m["chunks"].values()} == {"done"}
    assert not (s.root / ".lock").exists()


def test_an_exception_marks_its_chunk_and_a_rerun_retries_only_it(sweep, baseline, tmp_path):
    res, _ = _run(sweep, tmp_path, workers=2, chunk_size=3, worker=faulty(raise_=["000-00001"]))
    assert [cid for cid, _ in res.failed] == ["000-00001"] and res.ran == 13
    runs, _ = frames(tmp_path, "t_sweep")
    bad = runs[runs["status"] == "error"]
    assert len(bad) == 3 and bad["message"].str.contains("fault injected").all()
    assert bad["steps"].isna().all()
    m = store.Store(tmp_path, "t_sweep").read_manifest()
    assert m.state == "failed" and m.chunks["000-00001"].state == "error"
    assert m.chunks["000-00001"].message == f"RuntimeError: {faults.MESSAGE}"
    assert "Traceback" in m.chunks["000-00001"].detail

    res, said = _run(sweep, tmp_path, workers=2)
    assert res.ok and res.ran == 3 and res.skipped == 13
    assert said == ["resuming: 5 of 6 chunks stored, running 1 (3 episodes, 1 that failed before)"]
    assert_same_results(frames(tmp_path, "t_sweep"), baseline)


def test_a_worker_killed_inside_a_chunk_is_recorded_and_the_rest_completes(
        sweep, baseline, tmp_path):
    res, _ = _run(sweep, tmp_path, workers=2, chunk_size=3, worker=faulty(kill=["001-00000"]))
    assert res.failed == [("001-00000", "worker process exited with code 70")]
    assert faults.KILLED_EXIT_CODE == 70
    assert res.ran == 13
    runs, _ = frames(tmp_path, "t_sweep")
    ok = runs["status"] != "error"
    assert (~ok).sum() == 3
    # error rows make the integer columns nullable (float) in pandas: compare the others as ints
    got = runs[ok].astype({"steps": "int64", "first_left_image": "int64"})
    want = baseline[0][baseline[0]["episode_id"].isin(got["episode_id"])]
    assert_same_results((got, got.iloc[:0]), (want, want.iloc[:0]))


def test_limit_runs_an_evenly_spread_deterministic_subset(sweep, baseline, tmp_path):
    res, _ = _run(sweep, tmp_path, workers=1, limit=5)
    assert res.ok and res.episodes == 5
    runs, _ = frames(tmp_path, "t_sweep")
    assert list(runs["episode_index"]) == [0, 3, 6, 9, 12]
    want = baseline[0].iloc[[0, 3, 6, 9, 12]].reset_index(drop=True)
    assert_same_results((runs, runs.iloc[:0]), (want, want.iloc[:0]))


def test_a_changed_spec_is_refused_unless_forced(sweep, tmp_path):
    _run(sweep, tmp_path, workers=1, chunk_size=3)
    with pytest.raises(VsexpError, match=r"the experiment changed .* --force"):
        _run(sweep, tmp_path, overrides=["noise.sigma=0.1"])
    res, said = _run(sweep, tmp_path, overrides=["noise.sigma=0.1"], force=True, chunk_size=8)
    assert res.ok and res.ran == 16 and said[0].startswith("--force: discarded stored results; 16")
    s = store.Store(tmp_path, "t_sweep")
    assert s.read_manifest().spec_hash == load_experiment(sweep, ["noise.sigma=0.1"]).spec_hash
    assert s.part_ids("runs") == s.part_ids("traces") == {"000-00000", "001-00000"}


def test_another_layout_is_refused_unless_forced(sweep, tmp_path):
    _run(sweep, tmp_path, workers=1, chunk_size=3)
    with pytest.raises(VsexpError, match=r"--chunk-size 3 .* --chunk-size 5"):
        _run(sweep, tmp_path, chunk_size=5)
    with pytest.raises(VsexpError, match=r"no --limit.*--limit 4"):
        _run(sweep, tmp_path, limit=4)
    res, said = _run(sweep, tmp_path)  # no --chunk-size: the stored one
    assert res.ran == 0 and said == ["nothing to do: all 6 chunks are stored"]


def test_bad_runner_options_are_clean_errors(sweep, tmp_path):
    exp = load_experiment(sweep)
    with pytest.raises(VsexpError, match="--chunk-size must be at least 1"):
        runner.make_plan(exp, tmp_path, chunk_size=0)
    with pytest.raises(VsexpError, match="--workers"):
        runner.run(exp, tmp_path, workers=0)
    with pytest.raises(VsexpError, match="--executor"):
        runner.run(exp, tmp_path, executor="slurm")


def test_a_damaged_or_foreign_part_is_computed_again(sweep, baseline, tmp_path):
    _run(sweep, tmp_path, workers=1, chunk_size=4)
    s = store.Store(tmp_path, "t_sweep")
    s.part_path("runs", "000-00001").write_bytes(b"not parquet")
    s.part_path("traces", "001-00000").unlink()
    res, said = _run(sweep, tmp_path, workers=2)
    assert said == ["resuming: 2 of 4 chunks stored, running 2 (8 episodes)"] and res.ok
    assert_same_results(frames(tmp_path, "t_sweep"), baseline)


def test_an_edited_manifest_is_not_trusted(sweep, tmp_path):
    _run(sweep, tmp_path, workers=1, chunk_size=8)
    s = store.Store(tmp_path, "t_sweep")
    m = s.read_manifest()
    del m.chunks["000-00000"]
    s.write_manifest(m)
    with pytest.raises(VsexpError, match="chunks do not match"):
        _run(sweep, tmp_path)


class _CountWorkers(Progress):
    """Progress that also counts the worker processes alive while chunks finish."""

    def __init__(self) -> None:
        super().__init__(quiet=True)
        self.workers: set[int] = set()

    def advance(self, n: int) -> None:
        super().advance(n)
        self.workers |= {p.pid for p in mp.active_children()}


def test_no_more_workers_start_than_there_are_chunks_to_run(sweep, tmp_path):
    exp = load_experiment(sweep)
    counted = _CountWorkers()
    res = runner.run(exp, tmp_path, chunk_size=8, workers=3, progress=counted)
    assert res.ok and res.ran == 16
    assert len(counted.workers) == 2  # two chunks: two workers, not three
    m = store.Store(tmp_path, "t_sweep").read_manifest()
    assert m.sessions[-1]["workers"] == 2


def test_a_worker_count_above_the_limit_is_refused_in_one_line(sweep, tmp_path):
    most = runner.max_workers()
    with pytest.raises(VsexpError, match=rf"--workers must be between 1 and {most} \("):
        runner.run(load_experiment(sweep), tmp_path, workers=most + 1)
    for count in (str(most + 1), str(10**30)):
        r = CliRunner().invoke(main, ["run", str(sweep), "--results", str(tmp_path), "-q",
                                      "--workers", count])
        assert r.exit_code == 2, r.output
        assert r.output.strip().splitlines() == [
            f"error: --workers must be between 1 and {most} ({runner.WORKERS_PER_CPU} x the "
            f"{most // runner.WORKERS_PER_CPU} CPUs available) (got {count})"]
    assert not (tmp_path / "t_sweep").exists()


def test_a_stopped_worker_times_its_chunk_out_and_the_run_goes_on(sweep, baseline, tmp_path):
    t0 = time.monotonic()
    res, _ = _run(sweep, tmp_path, workers=2, chunk_size=3, chunk_timeout=3,
                  worker=faulty(stop=["000-00001"]))
    assert time.monotonic() - t0 < 60
    assert res.failed == [("000-00001", "worker timed out after 3 s")] and res.ran == 13
    assert not mp.active_children()  # the stopped worker was killed and reaped
    m = store.Store(tmp_path, "t_sweep").read_manifest()
    assert m.state == "failed"
    assert m.chunks["000-00001"].state == "error"
    assert m.chunks["000-00001"].message == "worker timed out after 3 s"

    res, _ = _run(sweep, tmp_path, workers=2)
    assert res.ok and res.ran == 3
    assert_same_results(frames(tmp_path, "t_sweep"), baseline)


def test_the_default_chunk_timeout_grows_with_the_chunk_from_a_floor(sweep, tmp_path):
    plan = runner.make_plan(load_experiment(sweep), tmp_path, chunk_size=8)
    assert [runner.default_chunk_timeout(plan, c) for c in plan.chunks] == [300.0, 300.0]
    exp = load_experiment(sweep, ["controller.niter=100000"])
    plan = runner.make_plan(exp, tmp_path, chunk_size=8)
    step = runner.STEP_BOUND_S + runner.STEP_BOUND_PER_VALUE_S * 2 * 4  # 4 points
    assert runner.default_chunk_timeout(plan, plan.chunks[0]) == pytest.approx(8 * 1e5 * step)


def test_a_bad_chunk_timeout_is_refused(sweep, tmp_path):
    for bad in (0, -1, float("inf"), float("nan")):
        with pytest.raises(VsexpError, match="--chunk-timeout must be a positive number"):
            runner.run(load_experiment(sweep), tmp_path, chunk_timeout=bad)
    r = CliRunner().invoke(main, ["run", str(sweep), "--results", str(tmp_path),
                                  "--chunk-timeout", "0"])
    assert r.exit_code == 2 and "--chunk-timeout" in r.output


def test_numpy_warnings_of_extreme_values_are_one_line_each(sweep, tmp_path):
    proc = cli_process(["run", str(sweep), "--results", str(tmp_path), "-q", "-w", "1",
                        "--set", "noise.sigma=1e200"])
    out = proc.communicate(timeout=300)[0]
    assert proc.returncode == 0, out
    # The engine ends such episodes with a status and silences numpy where it does so; any
    # warning that still escaped would come back as one `note:` line per distinct text.
    notes = [line for line in out.splitlines() if line.startswith("note: numpy warned")]
    advice = [line for line in out.splitlines() if line.startswith("warning: ")]
    assert [a.split(" is below")[0] for a in advice] == ["warning: controller.eterm"]  # plan's
    rest = [line for line in out.splitlines() if line not in notes + advice]
    assert len(rest) == 2 and "Warning" not in "".join(rest)  # "new run: ..." and the summary
    assert len(notes) == len(set(notes)) <= 1


def test_a_stored_experiment_that_no_longer_loads_names_the_stored_file(sweep, tmp_path):
    # (`vsexp check` reads the expectations the manifest records, not the file text:
    # tests/test_cli_startup.py)
    _run(sweep, tmp_path, chunk_size=16)
    s = store.Store(tmp_path, "t_sweep")
    m = s.read_manifest()
    m.experiment_text += "\n[camera]\nbogus = 1\n"
    with pytest.raises(VsexpError) as e:
        runner.stored_experiment(m)
    line, = str(e.value).strip().splitlines()
    assert line.startswith("the experiment stored in the manifest of t_sweep no longer "
                           f"loads: {sweep} (as stored): ")
    assert "bogus" in line and "/tmp/tmp" not in line


def test_production_code_has_no_fault_injection():
    # tests inject faults by passing a failing worker (tests/faults.py) to runner.run; the
    # package itself reads no fault setting and never kills or stops its own workers
    package = Path(runner.__file__).parents[1]  # vsexp/run
    exits = {"cli.py", "interrupts.py"}  # exit codes 0-2 and 130 after a Ctrl-C: not faults
    found = []
    for path in sorted(package.rglob("*.py")):
        text = path.read_text()
        for word in (r"\bfault", "SIGSTOP", "VSEXP_TEST"):
            if re.search(word, text, re.IGNORECASE):
                found.append(f"{path.name}: {word}")
        if "os._exit(" in text and path.name not in exits:
            found.append(f"{path.name}: os._exit")
    assert found == []
