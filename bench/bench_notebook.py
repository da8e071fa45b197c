"""The notebook batch: building `vsexp.IBVS(...)` (and `PBVS`, `IBVSLines`, `IBVSEllipse`) for
B = 8192 episodes against running it, in one process, single-threaded.

Each constructor is given B start poses (the chapter's start of its law perturbed per episode,
`bench_engine`'s starts) and `record="none"` (summary only: the engine at its fastest, so the
hardest ratio); everything else is its default, as a notebook calls it. Building is the
constructor's call (the arguments checked, the table of settings, `run.assembly.assemble`),
running is `.run()`. Both are timed in CPU seconds (`time.process_time`: other processes' load
counts less) in interleaved rounds after one warm round, and the least of each is kept.

Target (issue 27): building at most 20 % of running (ratio <= 0.20), for each law. Where a law
misses it, the build's profile (its costliest functions, by their own time) is printed, which
says what bounds it. Usage: `python bench/bench_notebook.py [--episodes B] [--repeats R]`.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time

from vsexp.run.threads import single_threaded

single_threaded()  # before numpy is first imported: one BLAS thread, one core

from bench_trees import start_poses  # noqa: E402

import vsexp  # noqa: E402
from results import record  # noqa: E402  (bench/ is the script's folder: on the path)

TARGET = 0.20
cam = vsexp.CentralCamera()
LAWS = {
    "point IBVS": lambda T0: vsexp.IBVS(cam, pose0=T0, record="none"),
    "PBVS": lambda T0: vsexp.PBVS(cam, pose0=T0, record="none"),
    "lines": lambda T0: vsexp.IBVSLines(cam, pose0=T0, record="none"),
    "ellipse": lambda T0: vsexp.IBVSEllipse(cam, pose0=T0, record="none"),
}
STARTS = {"point IBVS": "IBVS", "PBVS": "PBVS", "lines": "IBVS_l", "ellipse": "IBVS_e"}


def measure(make, T0, repeats: int) -> tuple[float, float]:
    """(least build CPU seconds, least run CPU seconds) of `repeats` rounds after a warm one."""
    make(T0).run()  # warm: imports, kernels loaded, first calls made
    build = run = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        servo = make(T0)
        t1 = time.process_time()
        servo.run()
        t2 = time.process_time()
        build, run = min(build, t1 - t), min(run, t2 - t1)
    return build, run


def profile(make, T0, lines: int = 12) -> str:
    """The build's costliest functions by their own time."""
    pr = cProfile.Profile()
    pr.enable()
    make(T0)
    pr.disable()
    out = io.StringIO()
    pstats.Stats(pr, stream=out).sort_stats("tottime").print_stats(lines)
    return out.getvalue()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=8192)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    B = args.episodes
    print(f"notebook batch: B = {B:,} episodes, record='none', one core, CPU seconds, least "
          f"of {args.repeats}; baseline: the same batch's .run()")
    print(f"| {'law':<12} | {'build (s)':>9} | {'run (s)':>8} | {'ratio':>6} | target | met |")
    print(f"| {'-' * 12} | {'-' * 8}: | {'-' * 7}: | {'-' * 5}: | ------ | --- |")
    missed = []
    for law, make in LAWS.items():
        T0 = start_poses(STARTS[law], B)
        build, run = measure(make, T0, args.repeats)
        ratio = build / run
        met = ratio <= TARGET
        print(f"| {law:<12} | {build:>9.3f} | {run:>8.3f} | {ratio:>6.3f} | <= {TARGET:.2f} | "
              f"{'yes' if met else 'NO':<3} |", flush=True)
        record("bench_notebook", f"notebook build / run, {law} (B = {B:,})",
               f"{ratio:.3f} ({build:.3f} s against {run:.3f} s)", f"<= {TARGET:.2f}", met)
        if not met:
            missed.append((law, make, T0))
    for law, make, T0 in missed:
        print(f"\n{law}: the build's profile (what bounds it)\n{profile(make, T0)}")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
