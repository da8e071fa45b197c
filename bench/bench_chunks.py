"""The parent's cost per episode of a run: planning a sweep and preparing every chunk it sends.

For sweeps of 10^5 and 10^6 episodes, each in its own process (which reports its own peak
resident memory), written three ways: the parts of a pose swept on a grid (each episode's pose
built of its parts), a random pose (`perturb`, a different pose per episode), and a grid of gains
with repeats (no pose swept). It times, in microseconds per episode:

- load: reading and validating the experiment (`load_experiment`: the sweep's checks);
- plan: `runner.make_plan` (the plan's columns, groups, chunks);
- chunks: every chunk's task as the runner makes it and sends it to a worker (`_Tasks`, then
  pickled as the pool and Dask send it): ids, seeds, columns, poses as matrices;
- rows: the baseline, measured in the same process on the first chunks: the same chunks' rows
  as `sweep.expand` makes them (ids, seeds, every column as the runs table stores it: a pose as
  its text), the table the parent used to send.

Target (issue 13): plan + chunks at most 5 us per episode; the plan streams, so the peak memory
grows with the plan's columns, not with per-episode Python objects.
Usage: `python bench/bench_chunks.py [--sizes 100000 1000000]`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import record  # bench/ is the script's folder: on the path

ROOT = Path(__file__).resolve().parents[1]
TARGET_US = 5.0
BASELINE_CHUNKS = 40  # chunks timed the baseline way: enough for a per-episode figure
SHAPES = {
    "pose parts": '[sweep.grid]\n"initial.pose.yaw" = {{ linspace = [0, 0.5, {a}] }}\n'
                  '"initial.pose.z" = {{ linspace = [-3, -2, 10] }}\n',
    "random poses": '[sweep.random]\ncount = {n}\n"initial.pose" = {{ perturb = '
                    '"SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }}\n',
    "gains x repeats": '[sweep]\nrepeats = {a}\n[sweep.grid]\n"controller.gain" = '
                       '{{ linspace = [0.01, 0.2, 10] }}\n',
}


def child(path: Path) -> None:
    """Child mode: time load, plan, chunks and the baseline; print one JSON line."""
    import pickle

    from vsexp.config.spec import load_experiment
    from vsexp.config.sweep import expansion
    from vsexp.run import runner
    from vsexp.run.runner import execute

    t0 = time.perf_counter()
    exp = load_experiment(path)
    t1 = time.perf_counter()
    plan = runner.make_plan(exp, path.parent / "results")
    t2 = time.perf_counter()
    tasks = execute._Tasks(plan, plan.todo())
    sent = 0
    for task in tasks.each():
        sent += len(pickle.dumps(task, protocol=pickle.HIGHEST_PROTOCOL))
    t3 = time.perf_counter()
    ex = expansion(exp)
    index = plan.episodes["episode_index"].to_numpy()
    sample = plan.chunks[:BASELINE_CHUNKS]
    t4 = time.perf_counter()
    for c in sample:
        ex.rows(index[c.rows])
    t5 = time.perf_counter()
    n, m = len(plan.episodes), sum(c.size for c in sample)
    status = Path("/proc/self/status").read_text().splitlines()
    peak = [line.split()[1] for line in status if line.startswith("VmHWM")]
    print(json.dumps({"load": (t1 - t0) / n * 1e6, "plan": (t2 - t1) / n * 1e6,
                      "chunks": (t3 - t2) / n * 1e6, "rows": (t5 - t4) / m * 1e6,
                      "bytes": sent / n, "peak_mib": int(peak[0]) / 1024}))


def measure(text: str) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench_chunks.toml"
        path.write_text(text)
        r = subprocess.run([sys.executable, __file__, "--child", str(path)], cwd=ROOT,
                           capture_output=True, text=True)
        if r.returncode:
            sys.stderr.write(r.stderr)
            raise SystemExit(f"bench_chunks: the child failed ({r.returncode})")
        return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return 0
    print("chunk benchmark: the parent's cost per episode (us), each sweep in its own process")
    print(f"{'sweep':<16} {'episodes':>10} {'load':>7} {'plan':>7} {'chunks':>7} "
          f"{'rows':>7} {'ratio':>6} {'plan+chunks':>11} {'sent':>7} {'peak RSS':>9}")
    ok = True
    for n in args.sizes:
        for shape, body in SHAPES.items():
            text = ('name = "bench_chunks"\n[initial]\npose = "SE3(1,1,-3)*SE3.Rz(0.6)"\n'
                    + body.format(n=n, a=n // 10))
            r = measure(text)
            parent = r["plan"] + r["chunks"]
            ok &= parent <= TARGET_US
            record("bench_chunks", f"parent's plan + chunks, {n:,} episodes, {shape}",
                   f"{parent:.2f} us/episode", f"<= {TARGET_US:g} us", parent <= TARGET_US)
            print(f"{shape:<16} {n:>10,} {r['load']:>7.2f} {r['plan']:>7.2f} {r['chunks']:>7.2f} "
                  f"{r['rows']:>7.2f} {r['chunks'] / r['rows']:>6.2f} {parent:>11.2f} "
                  f"{r['bytes']:>5.0f} B {r['peak_mib']:>5.0f} MiB")
    print("ratio: chunks / rows, the same chunks made the columnar way over the text rows "
          "`expand` makes, timed in the same process; sent: pickled bytes per episode")
    print(f"target (plan + chunks at most {TARGET_US:g} us per episode):",
          "met" if ok else "NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
