"""Runner benchmark: `vsexp run` against the engine alone, each a whole process, in one run.

The sweep: N point-IBVS episodes from random starts around the chapter's (4 points, true depth,
eterm = 0 so every episode takes exactly 200 steps), summary only. Four kinds of process, each
timed from its start to its exit (Python, imports, loading, the episodes, everything):

- engine, 1 process: a plain Python process that loads the experiment, builds its episodes
  batch by batch through the sweep's columns and the same assembly the workers use
  (`sweep.expansion(exp).chunk`, `assembly.assemble`) and calls `engine.simulate` on each batch
  of ENGINE_BATCH episodes: no plan, no pool, no store;
- engine, 2 processes: two such processes at once, one on each half of the episodes (the
  machine's own two-process speed-up, p1 / p2);
- `vsexp run` on 1 worker and on 2 workers (`python -m vsexp.cli run ... --force --quiet`:
  planning, the advice, the pool, the Parquet parts, the manifest), default chunk size.

Targets (issue 13): 1 worker within 10 % of the engine's whole process (c1 / p1 at most 1.10);
2 workers reach at least 90 % of the machine's two-process speed-up, i.e. the runner's speed-up
over the engine's one process, p1 / c2, is at least 0.9 x p1 / p2 (ratio p2 / c2 >= 0.90).

A worker's overhead per chunk (issue 27): one chunk of OVERHEAD_CHUNK episodes, point IBVS and
PBVS, run by `execute_chunk` in a plain process as a worker runs it (started as the fork server
starts its workers, `run.preload`: the cached kernels loaded; warm: a chunk first), CPU
time (`time.process_time`, so other processes' load counts less); the compiled steps' time is
measured around the engine's compiled stepper (point IBVS) or, for a law that has none (PBVS:
every step is the generic one, numpy around compiled kernels), around its steps after the
first; the overhead is everything else the chunk costs (assembling the episodes, the generic
step 0 with its exact condition number, the summary, the Arrow tables), printed part by part
(what bounds it: the chunk's table and seeds, the defaults filled, the structures, the
assembly, step 0, the summary, the runs and traces tables, and the rest: the engine's own
bookkeeping and the worker's). Target: overhead at most 15 % of the compiled steps' time.

The machine is shared, so only ratios measured in the same run mean anything: the kinds run in
interleaved rounds and the best of each is kept. The issue's sweep is 100,000 episodes x 200
steps (`--episodes 100000`, the default); every kind's time grows linearly with N, while the
fixed start-ups (imports, the pool) do not, so a smaller N is a harder test of the runner.
Usage: `python bench/bench_runner.py [--episodes N] [--repeats R]`; `bench/out/` holds the
experiment file and the results.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from results import record  # bench/ is the script's folder: on the path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
NITER = 200
ENGINE_BATCH = 8192
"""Episodes per engine call in the plain engine process: where the engine's cost per
episode-step has flattened (README, Performance)."""

EXPERIMENT = """\
name = "bench_runner"
description = "Runner benchmark: point IBVS from random starts, {niter} steps, summary only."
seed = 7

[controller]
type = "ibvs"
eterm = 0.0
niter = {niter}

[sweep.random]
count = {episodes}
"initial.pose" = {{ perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }}
"""


OVERHEAD_CHUNK = 8192
OVERHEAD_TARGET = 0.15
OVERHEAD_LAWS = ("ibvs", "pbvs")

OVERHEAD_PROCESS = """\
import json, sys, time
from vsexp.run.threads import single_threaded
single_threaded()
import vsexp.run.preload  # as the workers' fork server starts: every cached kernel loaded
import vsexp.control.engine as engine
from vsexp.config.spec import load_experiment
from vsexp.run import runner
from vsexp.run.runner.execute import _Tasks
from vsexp.run.runner.worker import execute_chunk

stepped = [0.0]
made = engine.compiled_stepper
def timed_stepper(*args, **kw):  # the compiled steps, timed around the stepper the engine calls
    stepper = made(*args, **kw)
    if stepper is None:
        return None
    def timed(*a):
        t = time.process_time()
        try:
            return stepper(*a)
        finally:
            stepped[0] += time.process_time() - t
    return timed
engine.compiled_stepper = timed_stepper
generic = engine._step
parts = {}
def timed_step(loop, state, w, tr, idx, k):  # a law without compiled steps (PBVS): its steps
    t = time.process_time()                  # after the first, each a call of generic kernels
    try:
        return generic(loop, state, w, tr, idx, k)
    finally:
        if k > 0:
            stepped[0] += time.process_time() - t
        else:
            parts["step 0"] = parts.get("step 0", 0.0) + time.process_time() - t
engine._step = timed_step

def timed(owner, name, part):  # the overhead's parts, each timed where the worker calls it
    f = getattr(owner, name)
    def g(*a, **kw):
        t = time.process_time()
        try:
            return f(*a, **kw)
        finally:
            parts[part] = parts.get(part, 0.0) + time.process_time() - t
    setattr(owner, name, g)
import vsexp.config.sweep.expansion
from vsexp.run import batch
from vsexp.run.runner import worker
chunk_type = sys.modules["vsexp.config.sweep.expansion"].EpisodeChunk
timed(chunk_type, "table", "chunk table"); timed(chunk_type, "seeds", "seeds")
timed(batch, "_table", "defaults"); timed(batch, "_structures", "structures")
timed(batch, "assemble", "assembly"); timed(batch, "summary_frame", "summary")
timed(worker, "_runs_table", "runs table"); timed(batch, "history_table", "traces")

path, size, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
plan = runner.make_plan(load_experiment(path), sys.argv[4], size, None, 1.0)
chunks = plan.todo()
tasks = _Tasks(plan, chunks)
assert execute_chunk(tasks.get(chunks[1].id)).error is None  # warm: loaded, first calls made
best = None
for _ in range(repeats):
    stepped[0] = 0.0
    parts.clear()
    t = time.process_time()
    out = execute_chunk(tasks.get(chunks[0].id))
    total = time.process_time() - t
    assert out.error is None, out.error
    if stepped[0] <= 0:
        raise SystemExit("the chunk ran no compiled steps")
    if best is None or total - stepped[0] < best[0] - best[1]:
        best = (total, stepped[0], dict(parts))
print(json.dumps({"total": best[0], "steps": best[1], "parts": best[2]}))
"""


def chunk_overhead(law: str, out: Path, repeats: int) -> tuple[float, float, dict]:
    """(CPU seconds of one warm chunk of OVERHEAD_CHUNK episodes in `execute_chunk`, of its
    compiled steps, of each part of its overhead), the least overhead of `repeats`, in a fresh
    process."""
    path = out / f"bench_overhead_{law}.toml"
    path.write_text(EXPERIMENT.format(episodes=2 * OVERHEAD_CHUNK, niter=NITER)
                    .replace('type = "ibvs"', f'type = "{law}"')
                    .replace('name = "bench_runner"', f'name = "bench_overhead_{law}"'))
    done = subprocess.run([sys.executable, "-c", OVERHEAD_PROCESS, str(path),
                           str(OVERHEAD_CHUNK), str(repeats), str(out / "results")],
                          env=_env(), capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"the overhead process failed:\n{done.stderr}")
    r = json.loads(done.stdout.splitlines()[-1])
    return r["total"], r["steps"], r["parts"]


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


ENGINE_PROCESS = """\
import sys, time
t0 = time.perf_counter()
import numpy as np
from vsexp.run.assembly import assemble
from vsexp.control.engine import simulate
from vsexp.config.params import defaults
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import expansion

path, part, parts, batch = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
t1 = time.perf_counter()
exp = load_experiment(path)
ex = expansion(exp)
n = len(ex)
lo, hi = n * part // parts, n * (part + 1) // parts
steps, engine = 0, 0.0
for start in range(lo, hi, batch):
    chunk = ex.chunk(np.arange(start, min(hi, start + batch)))
    table = chunk.table()
    for key, value in defaults().items():
        if key not in table:
            table[key] = [value] * len(table)
    a = assemble(table, chunk.seeds())
    t = time.perf_counter()
    steps += int(simulate(a.law, a.episodes, a.options).steps.sum())
    engine += time.perf_counter() - t
print(f"{t1 - t0:.6f} {engine:.6f} {steps}")
"""


def engine_alone(path: Path, parts: int) -> tuple[float, float, float, int]:
    """`parts` plain engine processes at once, each on its share of the episodes: the wall
    seconds from their start to the last one's exit, the slowest one's imports and engine
    seconds, and the episode-steps."""
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", ENGINE_PROCESS, str(path), str(i),
                               str(parts), str(ENGINE_BATCH)], stdout=subprocess.PIPE,
                              text=True, env=_env()) for i in range(parts)]
    outs = [p.communicate()[0].split() for p in procs]
    wall = time.perf_counter() - t0
    if any(p.returncode for p in procs):
        raise SystemExit("an engine process failed")
    return (wall, max(float(o[0]) for o in outs), max(float(o[1]) for o in outs),
            sum(int(o[2]) for o in outs))


def through_cli(path: Path, results: Path, workers: int) -> tuple[float, dict]:
    """Wall seconds of one fresh `vsexp run` process, from its start to its exit, and its
    manifest."""
    cmd = [sys.executable, "-m", "vsexp.cli", "run", str(path), "--results", str(results),
           "--workers", str(workers), "--force", "--quiet"]
    # output to a file, not a pipe: the time is the command's, until its process exits (the
    # fork server winding down after it would hold a pipe open a little longer)
    with open(path.parent / "cli.log", "w+") as log:
        t0 = time.perf_counter()
        done = subprocess.run(cmd, env=_env(), stdout=log, stderr=subprocess.STDOUT)
        seconds = time.perf_counter() - t0
        log.seek(0)
        if done.returncode:
            raise SystemExit(f"vsexp run failed:\n{log.read()}")
    return seconds, json.loads((results / "bench_runner" / "manifest.json").read_text())


def stored_steps(results: Path) -> int:
    sys.path.insert(0, str(ROOT))
    from vsexp.store import store

    runs, _ = store.load("bench_runner", results=results)
    return int(runs["steps"].sum())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3, help="best of R for every measurement")
    ap.add_argument("--overhead-only", action="store_true",
                    help="only the worker's overhead per chunk (no sweeps)")
    args = ap.parse_args()

    out = HERE / "out"
    out.mkdir(exist_ok=True)
    overhead, where = [], []
    for law in OVERHEAD_LAWS:
        total, steps, parts = chunk_overhead(law, out, args.repeats)
        label = "point IBVS" if law == "ibvs" else law.upper()
        overhead.append((f"worker overhead per chunk, {label} (s)", total - steps, steps,
                         (total - steps) / steps, f"<= {OVERHEAD_TARGET:.2f}",
                         (total - steps) / steps <= OVERHEAD_TARGET))
        parts["rest"] = total - steps - sum(parts.values())  # the engine's own, the worker's
        where.append(f"{label}, the overhead's {total - steps:.3f} s: " + ", ".join(
            f"{k} {v:.3f}" for k, v in sorted(parts.items(), key=lambda kv: -kv[1])))
    if args.overhead_only:
        status = _table(overhead, f"worker overhead: one warm chunk of {OVERHEAD_CHUNK:,} "
                        f"episodes x {NITER} steps in one process, CPU seconds, least of "
                        f"{args.repeats}; baseline: the chunk's compiled steps")
        print("\n".join(where))
        return status
    path = out / "bench_runner.toml"
    path.write_text(EXPERIMENT.format(episodes=args.episodes, niter=NITER))
    results = out / "results"
    kinds = ("p1", "p2", "c1", "c2")
    samples: dict[str, list[float]] = {k: [] for k in kinds}
    detail: dict[str, list[tuple[float, ...]]] = {"p1": [], "c1": [], "c2": []}
    steps = 0
    for _ in range(args.repeats):  # interleaved rounds: a burst of load hits every kind alike
        for parts in (1, 2):
            wall, imports, engine, steps = engine_alone(path, parts)
            samples[f"p{parts}"].append(wall)
            if parts == 1:
                detail["p1"].append((wall, imports, engine))
            wall, manifest = through_cli(path, results, parts)
            samples[f"c{parts}"].append(wall)
            chunks = manifest["chunks"].values()
            detail[f"c{parts}"].append((wall, sum(c.get("seconds", 0) for c in chunks),
                                        max(c.get("peak_mib", 0) or 0 for c in chunks),
                                        len(manifest["chunks"])))
    if stored_steps(results) != steps:
        raise SystemExit("the CLI stored other results than the engine ran")
    best = {k: min(v) for k, v in samples.items()}
    spread = max(max(v) / min(v) for v in samples.values())
    p1, p2, c1, c2 = (best[k] for k in kinds)
    machine, runner = p1 / p2, p1 / c2
    rows = [
        ("vsexp run, 1 worker (s)", c1, p1, c1 / p1, "<= 1.10", c1 / p1 <= 1.10),
        ("2-process speed-up: vsexp run, 2 workers", runner, machine, runner / machine,
         ">= 0.90", runner / machine >= 0.90),
        ("vsexp run, 2 workers (s)", c2, p2, c2 / p2, "", None),
        ("2 workers / 1 worker (runner's own scaling)", c1 / c2, machine, c1 / c2 / machine,
         "", None),
    ]
    status = _table(rows + overhead,
                    f"runner benchmark: {args.episodes:,} point-IBVS episodes x {NITER} steps "
                    f"({steps:,} episode-steps), summary only; best of {args.repeats} "
                    f"(slowest/fastest of a kind up to {spread:.2f}x), {os.cpu_count()} CPUs; "
                    f"baselines: the engine alone as whole processes (batches of "
                    f"{ENGINE_BATCH}); the worker's overhead per chunk of {OVERHEAD_CHUNK:,} "
                    "in CPU seconds against its compiled steps")
    print("\n".join(where))
    wall, imports, engine = min(detail["p1"])
    print(f"engine process, 1: {wall:.2f} s = {imports:.2f} s imports + {engine:.2f} s in "
          f"simulate + {wall - imports - engine:.2f} s loading and building the episodes; "
          f"{steps / engine / 1e6:.3f} M episode-steps/s in simulate")
    for k, label in (("c1", "1 worker"), ("c2", "2 workers")):
        wall, inside, peak, n = min(detail[k])
        print(f"vsexp run, {label}: {wall:.2f} s, {n} chunks, {inside:.2f} s inside the workers' "
              f"chunks, peak worker memory {peak:.0f} MiB")
    return status


def _table(rows: list[tuple], title: str) -> int:
    """Print `title` and the rows (measure, value, baseline, ratio, target, met) as Markdown;
    0 if every row with a target met it, else 1."""
    print(title)
    print(f"| {'measure':<42} | {'value':>8} | {'baseline':>8} | {'ratio':>6} | {'target':>7} "
          "| met |")
    print(f"| {'-' * 42} | {'-' * 8}: | {'-' * 8}: | {'-' * 6}: | {'-' * 7} | --- |")
    for name, value, base, ratio, target, met in rows:
        print(f"| {name:<42} | {value:>8.2f} | {base:>8.2f} | {ratio:>6.3f} | {target:>7} | "
              f"{'' if met is None else 'yes' if met else 'NO':<3} |")
        if met is not None:
            record("bench_runner", name.replace(" (s)", ""),
                   f"{ratio:.3f} ({value:.2f} against {base:.2f})", target, met)
    return 0 if all(r[-1] for r in rows if r[-1] is not None) else 1


if __name__ == "__main__":
    sys.exit(main())
