"""The million-episode sweep: `vsexp run` on 2 workers against the engine alone on one core, and
how the sweep's cost and the parent's memory grow from 10^5 to 10^7 episodes (issue 27).

The sweep is bench_runner's: point IBVS from random starts around the chapter's (4 points, true
depth, eterm = 0 so every episode takes exactly 200 steps), summary only.

- The sweeps: 10^5, 10^6 and 10^7 episodes through the real CLI (`python -m vsexp.cli run ...
  --workers 2 --force --quiet`, results under a temporary folder in /tmp), each timed from its
  process's start to its exit (imports, planning, the advice, the pool, the Parquet parts, the
  manifest: everything). The process is the CLI run in-process by a small wrapper that reports
  its own peak resident memory (Linux's VmHWM: the parent alone; the workers are forked by the
  fork server, not by it) and its own CPU seconds, and those of the processes below it (the
  fork server and the workers, read from /proc every 0.2 s: the last 0.2 s of each is missed).
- The engine alone, in one plain process, single-threaded: the episodes of the 10^6 sweep
  built through the sweep's columns and the same assembly the workers use, then
  `engine.simulate` timed alone (no plan, no pool, no store) on batches of 8192. By default on
  a sample of ENGINE_SAMPLE batches spread evenly over the 10^6 episodes, scaled to all of them:
  every episode takes exactly 200 steps and each batch is an independent call of the same cost
  per episode-step, so the engine's episode-steps per second on the sample is its rate on the
  sweep (`--engine-full` times every batch).

Targets (issue 27): the 10^6 sweep's episode-steps per second at least 1.5x the single-core
engine's (the machine's ceiling is 2x), start-up included; the cost linear in the episodes (the
10^7 sweep's seconds per episode at most 1.10x the 10^6 sweep's: the 10^5 sweep's is reported,
its fixed start-up weighs more there); the parent's peak memory at 10^7 under 1 GB (10^9 bytes).
On a shared machine only the CPU figures (printed beside the wall ones) are fair; the memory
does not depend on the load. The 10^7 sweep takes about 5 minutes on 2 quiet cores
(`--no-huge` leaves it out). Usage: `python bench/bench_scale.py [--sizes N ...] [--no-huge]
[--engine-full]`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_runner import ENGINE_BATCH, EXPERIMENT, NITER, _env

from results import record  # bench/ is the script's folder: on the path

HERE = Path(__file__).resolve().parent
SIZES = (100_000, 1_000_000, 10_000_000)
BASE = 1_000_000
"""The sweep the engine is compared with, and the linearity's reference."""
ENGINE_SAMPLE = 24
"""Batches of ENGINE_BATCH the engine baseline times by default (about 2 x 10^5 episodes)."""
RATIO_TARGET = 1.5
LINEAR_TARGET = 1.10
MEMORY_TARGET = 1e9

SWEEP_PROCESS = """\
import json, os, resource, sys, threading, time
t0 = time.perf_counter()
tick, me, seen = os.sysconf("SC_CLK_TCK"), os.getpid(), {}
def descendants_cpu():  # every 0.2 s: the CPU seconds of each process below this one
    while True:
        parents, cpu = {}, {}
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parents[int(pid)], cpu[int(pid)] = int(f[1]), (int(f[11]) + int(f[12])) / tick
        for pid, c in cpu.items():
            p = parents.get(pid)
            while p and p != me:
                p = parents.get(p)
            if p == me:
                seen[pid] = max(seen.get(pid, 0.0), c)
        time.sleep(0.2)
threading.Thread(target=descendants_cpu, daemon=True).start()
from vsexp.cli import main
try:
    main(sys.argv[2:], prog_name="vsexp")
except SystemExit as e:
    code = e.code or 0
else:
    code = 0
wall = time.perf_counter() - t0
own = resource.getrusage(resource.RUSAGE_SELF)
kb = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM")][0]
with open(sys.argv[1], "w") as f:
    json.dump({"code": code, "wall": wall, "peak_kb": kb, "cpu": own.ru_utime + own.ru_stime,
               "children_cpu": sum(seen.values())}, f)
"""

ENGINE_PROCESS = """\
import json, sys, time
from vsexp.run.threads import single_threaded
single_threaded()
import numpy as np
from vsexp.run.assembly import assemble
from vsexp.control.engine import simulate
from vsexp.config.params import defaults
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import expansion

path, batch, sample = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
exp = load_experiment(path)
ex = expansion(exp)
n = len(ex)
starts = list(range(0, n, batch))
if 0 < sample < len(starts):  # evenly spread over the sweep
    starts = [starts[i * len(starts) // sample] for i in range(sample)]
steps = episodes = 0
wall = cpu = 0.0
for start in starts:
    chunk = ex.chunk(np.arange(start, min(n, start + batch)))
    table = chunk.table()
    for key, value in defaults().items():
        if key not in table:
            table[key] = [value] * len(table)
    a = assemble(table, chunk.seeds())
    t, c = time.perf_counter(), time.process_time()
    steps += int(simulate(a.law, a.episodes, a.options).steps.sum())
    wall += time.perf_counter() - t
    cpu += time.process_time() - c
    episodes += len(table)
print(json.dumps({"episodes": episodes, "steps": steps, "wall": wall, "cpu": cpu, "total": n}))
"""


def write_sweep(folder: Path, n: int) -> Path:
    path = folder / f"bench_scale_{n}.toml"
    path.write_text(EXPERIMENT.format(episodes=n, niter=NITER)
                    .replace('name = "bench_runner"', 'name = "bench_scale"'))
    return path


def sweep(path: Path, results: Path) -> dict:
    """One `vsexp run` of `path` on 2 workers, in a fresh process: its wall and CPU seconds, its
    children's CPU seconds, its peak RSS (kB) and the episode-steps stored."""
    report = results.parent / "sweep.json"
    cmd = [sys.executable, "-c", SWEEP_PROCESS, str(report), "run", str(path), "--results",
           str(results), "--workers", "2", "--force", "--quiet"]
    with open(results.parent / "cli.log", "w+") as log:
        t0 = time.perf_counter()
        done = subprocess.run(cmd, env=_env(), stdout=log, stderr=subprocess.STDOUT)
        wall = time.perf_counter() - t0
        log.seek(0)
        r = json.loads(report.read_text()) if report.exists() else {"code": done.returncode}
        if done.returncode or r["code"]:
            raise SystemExit(f"vsexp run failed:\n{log.read()}")
    m = json.loads((results / "bench_scale" / "manifest.json").read_text())
    if m["state"] != "complete":
        raise SystemExit(f"the sweep ended {m['state']}")
    r.update(process_wall=wall, chunks=len(m["chunks"]),
             inside=sum(c.get("seconds", 0) for c in m["chunks"].values()),
             steps=_stored_steps(results))
    return r


def _stored_steps(results: Path) -> int:
    sys.path.insert(0, str(HERE.parent))
    import pyarrow.compute as pc

    from vsexp.store import store

    s = store.Store(results, "bench_scale")
    return int(sum(pc.sum(c).as_py() or 0 for c in s.column_chunks(s.read_manifest(), "steps")))


def engine_alone(path: Path, sample: int) -> dict:
    """The engine alone on (a sample of) the episodes of `path`, one single-threaded process."""
    done = subprocess.run([sys.executable, "-c", ENGINE_PROCESS, str(path), str(ENGINE_BATCH),
                           str(sample)], env=_env(), capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"the engine process failed:\n{done.stderr}")
    return json.loads(done.stdout.splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--no-huge", action="store_true", help="leave out the 10^7 sweep")
    ap.add_argument("--engine-full", action="store_true",
                    help="time the engine on every batch of the 10^6 sweep, not a sample")
    args = ap.parse_args()
    sizes = sorted(n for n in args.sizes if not (args.no_huge and n >= 10_000_000))
    base = BASE if BASE in sizes else sizes[len(sizes) // 2]
    rows, runs = [], {}
    with tempfile.TemporaryDirectory(prefix="bench_scale-", dir="/tmp") as tmp:
        folder = Path(tmp)
        for n in sizes:
            path = write_sweep(folder, n)
            runs[n] = sweep(path, folder / f"results_{n}")
            r = runs[n]
            print(f"{n:>12,} episodes: {r['process_wall']:8.1f} s wall, "
                  f"{r['steps'] / r['process_wall'] / 1e6:6.2f} M episode-steps/s; CPU: parent "
                  f"{r['cpu']:.1f} s, children {r['children_cpu']:.1f} s; {r['chunks']} chunks "
                  f"({r['inside']:.1f} s inside them); parent peak "
                  f"{r['peak_kb'] / 1024:.0f} MiB", flush=True)
            if n == base:
                eng = engine_alone(path, 0 if args.engine_full else ENGINE_SAMPLE)
                rate, cpu_rate = eng["steps"] / eng["wall"], eng["steps"] / eng["cpu"]
                print(f"engine alone, one core: {eng['episodes']:,} of {eng['total']:,} episodes "
                      f"timed, {rate / 1e6:.2f} M episode-steps/s wall, {cpu_rate / 1e6:.2f} M "
                      "per CPU second", flush=True)
                mine = r["steps"] / r["process_wall"]
                ratio = mine / rate
                rows.append((f"sweep of {n:,} on 2 workers / the single-core engine "
                             "(episode-steps/s)", f"{ratio:.2f}x ({mine / 1e6:.2f} M against "
                             f"{rate / 1e6:.2f} M)", f">= {RATIO_TARGET}x", ratio >= RATIO_TARGET))
                cpu = r["cpu"] + r["children_cpu"]
                cost = cpu / r["steps"] * cpu_rate
                rows.append((f"sweep of {n:,}: CPU seconds per episode-step / the engine's",
                             f"{cost:.2f} (parent {r['cpu']:.1f} s, workers "
                             f"{r['children_cpu']:.1f} s): on 2 idle cores at most "
                             f"{2 / cost:.2f}x the engine", "", None))
        per = {n: runs[n]["process_wall"] / n for n in sizes}
        largest = sizes[-1]
        for n in sizes:
            rows.append((f"seconds per episode, {n:,} episodes",
                         f"{per[n] * 1e6:.1f} us ({per[n] / per[base]:.2f}x {base:,}'s)", "", None))
        if largest > base:
            grow = per[largest] / per[base]
            rows.append((f"cost grows linearly: per episode at {largest:,} / at {base:,}",
                         f"{grow:.2f}x", f"<= {LINEAR_TARGET:.2f}x", grow <= LINEAR_TARGET))
        peak = runs[largest]["peak_kb"] * 1024
        rows.append((f"parent's peak memory, {largest:,} episodes", f"{peak / 2**20:.0f} MiB",
                     "< 1 GB" if largest >= 10_000_000 else "",
                     peak < MEMORY_TARGET if largest >= 10_000_000 else None))
    print(f"\nscale benchmark: point IBVS x {NITER} steps, random starts, `vsexp run --workers 2`"
          f" against the engine alone on one core; {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.1f}")
    print("| case | figure | target | met |\n| --- | --- | --- | --- |")
    for case, figure, target, met in rows:
        print(f"| {case} | {figure} | {target} | {'' if met is None else 'yes' if met else 'NO'} |")
        record("bench_scale", case, figure, target, met)
    return 0 if all(r[-1] for r in rows if r[-1] is not None) else 1


if __name__ == "__main__":
    sys.exit(main())
