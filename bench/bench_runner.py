"""Runner benchmark: what running a sweep through `vsexp run` costs on top of the engine itself.

A 10,000-episode point-IBVS sweep (random starts around the chapter's, 4 points, true depth, 200
steps each since eterm = 0, summary only) is run, all in this one invocation:

1. by the engine alone: `batch.run_chunk` on the same episodes in the same 1024-episode chunks, in
   one plain process, timing only the engine calls;
2. by the engine alone in two plain processes at once, each on half the chunks: the most any
   two-worker runner could reach on this machine;
3. end to end through the CLI (`python -m vsexp.cli run ... --force --quiet`, a fresh process:
   start-up, planning, worker pool, Parquet parts, manifest, [expect]) on 1 and on 2 workers.

It prints throughput in episode-steps per second and the ratios; the machine is shared, so only
ratios measured in the same run mean anything: the four kinds run in interleaved rounds and the
best of each is kept. Usage: `python bench/bench_runner.py [--episodes N] [--repeats R]`; the
folder `bench/out/` holds the experiment file and the results.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CHUNK = 1024
NITER = 200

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


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


def engine_part(path: Path, part: int, parts: int) -> None:
    """Child mode: run chunks part, part + parts, ... through the engine; print engine seconds."""
    from vsexp.config.spec import load_experiment
    from vsexp.config.sweep import episode_params, expand
    from vsexp.run.batch import run_chunk

    exp = load_experiment(path)
    table = expand(exp)
    records = table.to_dict("records")
    seeds = [int(s) for s in table["seed"]]
    starts = list(range(0, len(records), CHUNK))[part::parts]
    chunks = [([episode_params(exp, r) for r in records[s:s + CHUNK]], seeds[s:s + CHUNK])
              for s in starts]
    steps = 0
    t0 = time.perf_counter()
    for params, sd in chunks:
        steps += int(run_chunk(params, sd).runs["steps"].sum())
    print(f"{time.perf_counter() - t0:.6f} {steps}")


def engine_alone(path: Path, parts: int) -> tuple[float, float, int]:
    """`parts` plain engine processes at once: the engine seconds (the slowest process), the wall
    seconds from their start to their exit (Python, imports, loading the experiment, building
    the episodes and the engine: what running the engine without vsexp run costs), and the
    episode-steps."""
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, __file__, "--engine-part", f"{i}/{parts}",
                               str(path)], stdout=subprocess.PIPE, text=True, env=_env())
             for i in range(parts)]
    outs = [p.communicate()[0].split() for p in procs]
    wall = time.perf_counter() - t0
    if any(p.returncode for p in procs):
        raise SystemExit("an engine process failed")
    return max(float(o[0]) for o in outs), wall, sum(int(o[1]) for o in outs)


def through_cli(path: Path, results: Path, workers: int) -> tuple[float, float]:
    """Wall seconds of one fresh `vsexp run` process, from its start to its exit, and the sum of
    its chunks' seconds inside the workers (engine plus the worker's own table building)."""
    cmd = [sys.executable, "-m", "vsexp.cli", "run", str(path), "--results", str(results),
           "--workers", str(workers), "--chunk-size", str(CHUNK), "--force", "--quiet"]
    # output to a file, not a pipe: the time is the command's, until its process exits (the
    # fork server winding down after it would hold a pipe open a little longer)
    with open(path.parent / "cli.log", "w+") as log:
        t0 = time.perf_counter()
        done = subprocess.run(cmd, env=_env(), stdout=log, stderr=subprocess.STDOUT)
        seconds = time.perf_counter() - t0
        log.seek(0)
        if done.returncode:
            raise SystemExit(f"vsexp run failed:\n{log.read()}")
    manifest = json.loads((results / "bench_runner" / "manifest.json").read_text())
    return seconds, sum(c["seconds"] for c in manifest["chunks"].values())


def stored_steps(results: Path) -> int:
    sys.path.insert(0, str(ROOT))
    from vsexp.store import store

    runs, _ = store.load("bench_runner", results=results)
    return int(runs["steps"].sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=3, help="best of R for every measurement")
    ap.add_argument("--engine-part", default=None, help=argparse.SUPPRESS)
    ap.add_argument("experiment", nargs="?", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.engine_part:
        part, parts = (int(x) for x in args.engine_part.split("/"))
        engine_part(Path(args.experiment), part, parts)
        return

    out = HERE / "out"
    out.mkdir(exist_ok=True)
    path = out / "bench_runner.toml"
    path.write_text(EXPERIMENT.format(episodes=args.episodes, niter=NITER))
    results = out / "results"
    samples: dict[str, list[float]] = {"engine1": [], "engine2": [], "cli1": [], "cli2": [],
                                       "process1": [], "process2": []}
    in_workers: list[float] = []
    steps = 0
    for _ in range(args.repeats):  # interleaved rounds: a burst of load hits every kind alike
        for parts in (1, 2):
            seconds, wall, steps = engine_alone(path, parts)
            samples[f"engine{parts}"].append(seconds)
            samples[f"process{parts}"].append(wall)
            wall, chunks = through_cli(path, results, parts)
            samples[f"cli{parts}"].append(wall)
            if parts == 1:
                in_workers.append(chunks)
    assert stored_steps(results) == steps, "the CLI stored other results than the engine ran"
    best = {k: min(v) for k, v in samples.items()}
    spread = max(max(v) / min(v) for v in samples.values())

    e1, e2, c1, c2 = best["engine1"], best["engine2"], best["cli1"], best["cli2"]
    p1, p2 = best["process1"], best["process2"]
    rate = steps / 1e6
    print(f"runner benchmark: {args.episodes} point-IBVS episodes, {steps:,} episode-steps, "
          f"chunks of {CHUNK}, best of {args.repeats} (slowest/fastest of a kind up to "
          f"{spread:.2f}x), {os.cpu_count()} CPUs")
    print(f"  engine alone, 1 process      {e1:7.2f} s  {rate / e1:6.3f} M episode-steps/s; the "
          f"whole process {p1:.2f} s (its start-up: {p1 - e1:.2f} s)")
    print(f"  engine alone, 2 processes    {e2:7.2f} s  {rate / e2:6.3f} M episode-steps/s  "
          f"(machine's 2-process speed-up {e1 / e2:.2f}x); whole processes {p2:.2f} s")
    w1 = min(in_workers)
    print(f"  vsexp run, 1 worker          {c1:7.2f} s  {rate / c1:6.3f} M episode-steps/s")
    print(f"    runner cost: {c1 / e1 - 1:+.1%} of engine time, {c1 / p1 - 1:+.1%} of the "
          f"engine's whole process")
    print(f"    inside the worker {w1:.2f} s ({w1 / e1 - 1:+.1%} of engine time); the rest, "
          f"{c1 - w1:.2f} s, is start-up (Python, imports, loading and expanding the sweep, "
          "the worker's start), storing and shutdown")
    print(f"  vsexp run, 2 workers         {c2:7.2f} s  {rate / c2:6.3f} M episode-steps/s")
    print(f"    runner cost: {c2 / e2 - 1:+.1%} of 2-process engine time, {c2 / p2 - 1:+.1%} of "
          "the engine's whole processes")
    print(f"  2 workers / 1 worker         {c1 / c2:7.2f}x throughput (target >= 1.7; the "
          f"machine's ceiling here {e1 / e2:.2f}x, {p1 / p2:.2f}x for whole processes)")
    for label, base1, base2 in (("engine time", e1, e2), ("whole engine processes", p1, p2)):
        print(f"  target runner cost < 15% of {label}: 1 worker "
              f"{'met' if c1 / base1 - 1 < 0.15 else 'MISSED'}, 2 workers "
              f"{'met' if c2 / base2 - 1 < 0.15 else 'MISSED'}")

if __name__ == "__main__":
    main()
