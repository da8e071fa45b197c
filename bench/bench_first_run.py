"""The first run on a fresh install: the README's first `vsexp run` with an empty numba cache.

`vsexp run experiments/smoke/ibvs_depth.toml` (six episodes, "A first session") into a fresh
results folder, in fresh processes, interleaved: with an empty `NUMBA_CACHE_DIR` (a new one each
time), and the same run with a warm cache, one that holds every kernel the run calls (compiled
into it once here, before timing). Target (issue 20): the cold run's median wall time at most
3x the warm run's. Also shown, once and without a target: the same first run with every kernel
compiled whatever its calls' size (`jit.BUDGET_S = 0`), which is what every first run cost
before small calls ran interpreted, and each process's CPU time (user + system, its children
included), which the machine's load disturbs less than wall time.

Usage: `python bench/bench_first_run.py [--reps 5] [--no-compiled]`. The vsexp measured is the
one `python` imports; the experiment file is the repository's own.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import record  # bench/ is the script's folder: on the path

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENT = ROOT / "experiments" / "smoke" / "ibvs_depth.toml"
VSEXP = [sys.executable, "-c", "import sys; sys.argv[0] = 'vsexp'; "
         "from vsexp.cli import main; sys.exit(main())"]
COMPILED = [sys.executable, "-c", "import sys; sys.argv[0] = 'vsexp'; "
            "from vsexp.geometry import jit; jit.BUDGET_S = 0.0; "
            "from vsexp.cli import main; sys.exit(main())"]
TARGET = 3.0


def timed(argv: list[str], cwd: Path, cache: Path) -> tuple[float, float, str]:
    """Wall and CPU seconds of one process (its children too), and its stderr."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(argv, cwd=cwd, capture_output=True, text=True,
                       env={**os.environ, "NUMBA_CACHE_DIR": str(cache)})
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        sys.exit(f"bench_first_run: {' '.join(argv[3:])} failed ({r.returncode}):\n{r.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, r.stderr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--reps", type=int, default=5, help="runs of each (median)")
    parser.add_argument("--no-compiled", action="store_true",
                        help="skip the run that compiles every kernel")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="vsexp_bench_first_") as tmp:
        root = Path(tmp)
        run = ["run", str(EXPERIMENT), "--quiet"]
        warm = root / "warm_cache"
        timed([*COMPILED, *run, "--results", str(root / "warming")], root, warm)
        times: dict[str, list[tuple[float, float]]] = {"cold": [], "warm": []}
        said: set[str] = set()
        for i in range(args.reps):
            for kind in ("cold", "warm"):
                cache = root / f"cold_cache_{i}" if kind == "cold" else warm
                wall, cpu, err = timed([*VSEXP, *run, "--results", str(root / f"{kind}{i}")],
                                       root, cache)
                times[kind].append((wall, cpu))
                said.update(line for line in err.splitlines() if line.startswith("vsexp:"))
        compiled = None
        if not args.no_compiled:
            compiled = timed([*COMPILED, *run, "--results", str(root / "compiled")], root,
                             root / "compiled_cache")
    cold, warm_s = (statistics.median(w for w, _ in times[k]) for k in ("cold", "warm"))
    cpu = {k: statistics.median(c for _, c in times[k]) for k in times}
    ratio = cold / warm_s
    print(f"first run of {EXPERIMENT.relative_to(ROOT)} (6 episodes), median of {args.reps} "
          "interleaved runs each")
    print(f"  empty numba cache: {cold:.2f} s wall, {cpu['cold']:.2f} s CPU")
    print(f"  warm numba cache:  {warm_s:.2f} s wall, {cpu['warm']:.2f} s CPU")
    print(f"  ratio {ratio:.2f} (target <= {TARGET:g}): {'met' if ratio <= TARGET else 'MISSED'}")
    record("bench_first_run", "first run, empty numba cache / warm", f"{ratio:.2f}x",
           f"<= {TARGET:g}x", ratio <= TARGET)
    if said:
        print("  the runs said: " + " | ".join(sorted(said)))
    if compiled is not None:
        print(f"  the same first run compiling every kernel it calls (jit.BUDGET_S = 0): "
              f"{compiled[0]:.1f} s wall, {compiled[1]:.1f} s CPU, once")
    if ratio > TARGET:
        sys.exit(1)


if __name__ == "__main__":
    main()
