"""A run's start-up: kernels compile (or load) when a call pays for it, and a run of one small
chunk runs in the `vsexp` process itself, through the same worker call, with the same results,
store, error handling and Ctrl-C as on a worker (real engine, real subprocesses, real
Parquet)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import faults
import numpy as np
import pytest
from faults import faulty
from runner_helpers import ROOT, assert_same_results, cli_env, frames, live_processes

from vsexp.config.spec import load_experiment
from vsexp.geometry import kernels
from vsexp.run import runner
from vsexp.run.runner import execute, timing
from vsexp.store import store

SMALL = """\
name = "t_here"
description = "a run small enough for the vsexp process itself"
seed = 3

[controller]
type = "ibvs"
niter = {niter}
eterm = {eterm}

[noise]
sigma = 0.3

[record]
history = {history}

[sweep.random]
count = {count}
"initial.pose" = {{ perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }}
"""
INTERRUPTED = "interrupted: what finished is stored; run again to resume"


def _small(folder: Path, count: int = 6, niter: int = 400, eterm: float = 2.0,
           history: str = "3") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "t_here.toml"
    path.write_text(SMALL.format(count=count, niter=niter, eterm=eterm, history=history))
    return path


def _manifest(results: Path) -> dict:
    return json.loads((results / "t_here" / "manifest.json").read_text())


def _children(pid: int) -> list[int]:
    """Live (not zombie) child processes of `pid`."""
    return [child for child, _ in live_processes(1, pid)]


# --- compiled kernels ----------------------------------------------------------------------------

# In a fresh cache: one process compiles the kernel for its signature (`declare`, what the
# fork server's parent does for the kernels it needs), then a fresh process calls it.
EAGER = """
from vsexp.geometry import kernels as k
k.cross_sums.declare()
"""
LAZY = """
import json, numpy as np, sys
from pathlib import Path
from vsexp.geometry import kernels as k
from vsexp.control import fused, metric_kernels, pose_kernels
cache = Path(sys.argv[1])
before = sorted(p.name for p in cache.rglob("*.nb[ic]"))
declared = {name: len(f.signatures) for name, f in [
    ("cross_sums", k.cross_sums), ("view_points", k.view_points),
    ("point_ibvs_steps", fused.point_ibvs_steps), ("refine_poses", pose_kernels.refine_poses),
    ("jitter_step", metric_kernels.jitter_step)]}
from vsexp.geometry import jit
X = np.arange(24.0).reshape(2, 3, 4)
with jit.forced("compiled"):  # a call this small would run interpreted
    got = k.products(X, X)
hits = [str(s) for s in k.cross_sums.stats.cache_hits]
misses = [str(s) for s in k.cross_sums.stats.cache_misses]
try:
    with jit.forced("compiled"):
        k.cross_sums(X.astype(np.float32), X, got)
    refused = False
except TypeError:
    refused = True
after = sorted(p.name for p in cache.rglob("*.nb[ic]"))
import numba  # a kernel's first call from compiled code compiles its signature too
@numba.njit
def caller(T, v, out):
    k.compose_exp(T, v, out)
T, out = np.tile(np.eye(4), (2, 1, 1)), np.empty((2, 4, 4))
caller(T, np.zeros((2, 6)), out)
print(json.dumps({"before": before, "after": after, "declared": declared, "hits": hits,
                  "misses": misses, "refused": refused,
                  "signatures": len(k.cross_sums.signatures),
                  "right": bool((got == np.einsum("ikb,jkb->ijb", X, X)).all()),
                  "from_compiled": [len(k.compose_exp.signatures), bool((out == T).all())]}))
"""


def test_kernels_compile_on_first_call_into_the_cache_entry_of_their_eager_signature(tmp_path):
    env = cli_env(NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    for code in (EAGER, LAZY):
        out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "numba")], env=env,
                             capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    # importing compiled nothing, not even the kernels of the laws' modules
    assert got["declared"] == dict.fromkeys(got["declared"], 0)
    # the first call loaded the entry the other process wrote, and wrote nothing new
    assert got["hits"] and not got["misses"] and got["after"] == got["before"], got
    assert got["right"] and got["refused"] and got["signatures"] == 1
    assert got["from_compiled"] == [1, True]


def test_without_the_jit_the_kernels_are_python_and_load_kernels_does_nothing(tmp_path):
    code = ("import numpy as np; import vsexp.run.preload; from vsexp.geometry import kernels;"
            "X = np.arange(24.0).reshape(2, 3, 4); print(kernels.products(X, X)[1, 0, 3])")
    out = subprocess.run([sys.executable, "-c", code], env=cli_env(NUMBA_DISABLE_JIT="1"),
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0 and out.stdout.split() == [str(3.0 * 15 + 7 * 19 + 11 * 23)], \
        out.stderr


def kernels_in_this_process(_: object) -> dict:
    """Run in a worker: which kernels are compiled (or loaded) in it, and the collector's
    state."""
    import gc

    from vsexp.geometry import jit

    return {"compiled": sorted(k.name for k in jit.KERNELS if k.signatures),
            "collecting": gc.isenabled(), "frozen": gc.get_freeze_count() > 100_000}


def test_workers_start_with_the_cached_kernels_loaded_by_their_fork_server():
    """The fork server loads every kernel numba's cache holds (and compiles none:
    `test_tiers.test_the_fork_server_loads_what_the_cache_holds_and_compiles_nothing`)."""
    from multiprocessing import forkserver

    from vsexp.geometry import jit
    from vsexp.run.pool import SupervisedPool

    with jit.forced("compiled"):  # in the cache (compiled once per machine)
        kernels.compose_exp(np.tile(np.eye(4), (2, 1, 1)), np.zeros((2, 6)), np.empty((2, 4, 4)))
    # a fork server an earlier test of this process started may predate that cache entry (on
    # an empty cache, where another test process compiles it): the pool starts a fresh one
    forkserver._forkserver._stop()
    with SupervisedPool(1, kernels_in_this_process) as pool:
        [(_, got)] = list(pool.run([("k", None)]))
    assert "kernels.compose_exp" in got.pop("compiled")
    assert got == {"collecting": True, "frozen": True}


def imports_of_a_chunk(task: runner.ChunkTask) -> tuple[str | None, list[str]]:
    """Run in a worker: one chunk, and the modules imported while it ran."""
    before = set(sys.modules)
    out = runner.execute_chunk(task)
    return out.error, sorted(set(sys.modules) - before)


def test_a_workers_first_chunk_imports_nothing_heavy(tmp_path):
    """scipy's rotations and pyarrow's pandas conversion are imported on first use; the fork
    server has imported them, so no worker pays for them in its first chunk (0.2 s each)."""
    from vsexp.run.pool import SupervisedPool

    plan = runner.make_plan(load_experiment(_small(tmp_path)), tmp_path / "results", 3)
    tasks = execute._Tasks(plan, plan.todo())
    with SupervisedPool(1, imports_of_a_chunk) as pool:
        [(_, (error, imported))] = list(pool.run([("first", tasks.get(plan.todo()[0].id))]))
    assert error is None
    heavy = [m for m in imported if m.split(".")[0] in ("scipy", "numba", "vsexp")
             or m == "pyarrow.pandas_compat"]
    assert heavy == [], imported


# --- a run in this process -----------------------------------------------------------------------


LAWS = {"points": [], "pbvs": ["controller.type=pbvs", "controller.eterm=0.001"],
        "lines": ["target.type=circle", "target.n=3", "target.radius=0.5",
                  "target.pose=SE3(0,0,3)", "desired.pose=SE3(0,0,1)",
                  "controller.type=ibvs_lines", "controller.eterm=0.001"]}


@pytest.mark.parametrize("law", LAWS)
def test_a_small_run_runs_here_with_the_results_and_store_of_a_worker(tmp_path, law):
    exp = load_experiment(_small(tmp_path), LAWS[law])
    # two chunks, one after the other here
    here = runner.run(exp, tmp_path / "here", workers=None, chunk_size=3)
    worker = runner.run(exp, tmp_path / "worker", workers=1, chunk_size=3)
    assert here.ok and worker.ok and here.ran == worker.ran == 6
    m_here, m_worker = _manifest(tmp_path / "here"), _manifest(tmp_path / "worker")
    assert m_here["sessions"][-1]["workers"] == 0 and m_worker["sessions"][-1]["workers"] == 1
    # bit for bit the same rows, traces included, in the same parts and chunk layout
    runs, traces = frames(tmp_path / "here", "t_here")
    assert len(traces) and not runs["status"].eq("error").any()
    assert_same_results((runs, traces), frames(tmp_path / "worker", "t_here"))

    def layout(results: Path) -> list[str]:
        return sorted(str(p.relative_to(results)) for p in results.rglob("*") if p.is_file())

    assert layout(tmp_path / "here") == layout(tmp_path / "worker")
    volatile = ("seconds", "peak_mib")
    for m in (m_here, m_worker):
        for c in m["chunks"].values():
            for k in volatile:
                c.pop(k)
    assert m_here["chunks"] == m_worker["chunks"] and m_here["state"] == "complete"


def test_a_failing_chunk_here_is_an_error_chunk_as_on_a_worker(tmp_path):
    exp = load_experiment(_small(tmp_path))
    got = {}
    for name, workers in (("here", None), ("worker", 1)):
        res = runner.run(exp, tmp_path / name, workers=workers,
                         worker=faulty(raise_=["000-00000"]))
        assert res.failed == [("000-00000", f"RuntimeError: {faults.MESSAGE}")]
        m = _manifest(tmp_path / name)
        assert m["state"] == "failed" and m["sessions"][-1]["workers"] == (workers or 0)
        assert "Traceback" in m["chunks"]["000-00000"].pop("detail")
        got[name] = frames(tmp_path / name, "t_here")[0], m["chunks"]
    assert got["here"][0]["status"].eq("error").all()
    assert_same_results((got["here"][0],), (got["worker"][0],))
    assert got["here"][1] == got["worker"][1]


def test_which_runs_run_here(tmp_path):
    """Here: the workers left to vsexp, no time limit, chunks to compute whose bounds add up to
    little; anything else starts workers (the CLI passes workers=None only without
    --workers)."""
    exp = load_experiment(_small(tmp_path))
    plan = runner.make_plan(exp, tmp_path)
    assert len(plan.todo()) == 1 and runner.runs_here(plan, plan.todo(), "local", None)
    assert not runner.runs_here(plan, plan.todo(), "dask", None)
    assert not runner.runs_here(plan, plan.todo(), "local", 60.0)
    assert not runner.runs_here(plan, [], "local", None)
    # 7 episodes x 1000 steps x 5 ms: a bound of 35.6 s, over the limit, in one chunk or three
    long = load_experiment(_small(tmp_path / "long", count=7, niter=1000))
    for size in (None, 3):
        p = runner.make_plan(long, tmp_path, chunk_size=size)
        assert sum(runner.chunk_bound(p, c) for c in p.todo()) > runner.IN_PROCESS_BOUND_S
        assert not runner.runs_here(p, p.todo(), "local", None)
    assert runner.runs_here(p, p.todo()[:1], "local", None)  # resuming: 3 episodes are left
    # told before planning: the long run starts its fork server early, the small one not
    assert not timing._may_run_here(long, None, None) and timing._may_run_here(long, 3, None)
    assert timing._may_run_here(exp, None, None) and not timing._may_run_here(exp, None, 60.0)
    for kw, workers in (({"workers": 1}, 1), ({"workers": None, "chunk_timeout": 60.0}, 1),
                        ({"workers": None, "chunk_size": 3}, 0), ({"workers": 2}, 1)):
        res = runner.run(exp, tmp_path / "r", force=True, **kw)
        assert res.ok and _manifest(tmp_path / "r")["sessions"][-1]["workers"] == workers
    res = runner.run(long, tmp_path / "long_r", workers=None, chunk_size=3)
    assert res.ok and _manifest(tmp_path / "long_r")["sessions"][-1]["workers"] == min(
        3, runner.max_workers() // runner.WORKERS_PER_CPU)


# --- the command line, in real processes ---------------------------------------------------------

# `vsexp run` as the program runs it, then what this process holds: its live child processes
# (none: no fork server, no resource tracker, no worker) and which kernels were compiled.
CLI_HERE = """
import json, os, sys
from pathlib import Path
from vsexp.cli import main
try:
    main(sys.argv[1:], standalone_mode=False)
except SystemExit as e:
    assert not e.code, e.code
from vsexp.geometry import jit
children = []
for stat in Path("/proc").glob("[0-9]*/stat"):
    fields = stat.read_text().rsplit(")", 1)[1].split()
    if int(fields[1]) == os.getpid() and fields[0] != "Z":
        children.append(stat.parent.name)
print(json.dumps({"children": children,
                  "compiled": [k.name for k in jit.KERNELS if k.signatures],
                  "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}))
"""


def test_a_two_episode_run_starts_no_process_and_compiles_no_kernel(tmp_path):
    path = _small(tmp_path, count=2, history="'none'")
    args = ["run", str(path), "--results", str(tmp_path / "results"), "--quiet"]
    env = {k: v for k, v in cli_env().items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", CLI_HERE, *args], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    # one BLAS thread, as in a worker (numpy was imported after the run set it)
    # its kernels ran interpreted: none compiled, nor loaded from the cache (`test_tiers`)
    assert got == {"children": [], "compiled": [], "blas_threads": "1"}, out.stdout
    assert _manifest(tmp_path / "results")["sessions"][-1]["workers"] == 0
    # with --workers, the same run goes to a worker
    out = subprocess.run([sys.executable, "-m", "vsexp.cli", *args, "--force", "-w", "1"],
                         env=cli_env(), cwd=tmp_path, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert _manifest(tmp_path / "results")["sessions"][-1]["workers"] == 1


@pytest.mark.parametrize("group", [True, False], ids=["group", "parent"])
def test_ctrl_c_while_the_chunk_runs_here(tmp_path, group):
    # one episode of 4000 steps, every step recorded (the generic step): about a second here,
    # within the bound (4000 x 5 ms = 20 s)
    path = _small(tmp_path, count=1, niter=4000, eterm=0.0, history="'full'")
    results = tmp_path / "results"
    manifest = results / "t_here" / "manifest.json"
    for _ in range(5):  # until a Ctrl-C lands before the run ends (a loaded machine)
        proc = subprocess.Popen([sys.executable, "-m", "vsexp.cli", "run", str(path),
                                 "--results", str(results), "--force", "-q"], env=cli_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True, cwd=ROOT)
        deadline = time.monotonic() + 120
        while not (manifest.exists() and '"running"' in manifest.read_text()):
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() < deadline, "the run did not start"
            time.sleep(0.005)
        assert _children(proc.pid) == []  # the chunk runs in the process itself
        (os.killpg(proc.pid, signal.SIGINT) if group else proc.send_signal(signal.SIGINT))
        out = proc.communicate(timeout=60)[0]
        if proc.returncode == 0:  # it had already finished: try again
            continue
        assert proc.returncode == 130, out
        lines = out.strip().splitlines()
        assert lines[-1] == INTERRUPTED and "Traceback" not in out, out
        m = _manifest(results)
        assert m["state"] == "interrupted" and m["sessions"][-1]["ended"]
        assert m["chunks"]["000-00000"]["state"] == "pending"
        assert not store.Store(results, "t_here").part_ids("runs")
        return
    pytest.fail("no Ctrl-C landed before the run ended")
