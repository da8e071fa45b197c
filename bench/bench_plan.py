"""`vsexp plan` of enormous sweeps: wall time and peak resident memory of the whole process.

Sweeps of 10^6 and 10^7 episodes, each written three ways: a linspace of gains (one axis of n
values, checked and hashed without materialising n Python objects), a 10-value grid with
n/10 repeats, and n random poses (`perturb`: a different pose per episode, which the plan holds
as numbers, 48 bytes a draw, never as text or matrices). Each `vsexp plan` runs in its own
process, which reports its own peak RSS, and the bytes per episode above the same process's
peak for a 1,000-episode sweep of the same shape (Python and the imports).
Targets: 10^7 episodes in under 30 s and under 2 GB (issue 9, item 10); issue 13: the parent
holds no per-episode Python objects, so its memory per episode stays a few dozen bytes.
Usage: `python bench/bench_plan.py [--sizes 1000000 10000000]`.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import record  # bench/ is the script's folder: on the path

SIZES = (1_000_000, 10_000_000)
SHAPES = {
    "linspace of n gains": '[sweep.grid]\n"controller.gain" = {{ linspace = [0.01, 0.2, {n}] }}\n',
    "10 gains x n/10 repeats": '[sweep]\nrepeats = {r}\n[sweep.grid]\n"controller.gain" = '
                               '{{ linspace = [0.01, 0.2, 10] }}\n',
    "n random poses": '[sweep.random]\ncount = {n}\n"initial.pose" = {{ perturb = '
                      '"SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }}\n',
}
SMALL = 1_000  # the sweep whose peak is the process's own (Python, imports, the experiment)


# The child reports its own peak resident memory: the script the memory test runs, one definition.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_sweep_limits import _PEAK  # noqa: E402


def plan(path: Path, results: Path) -> tuple[float, float, int]:
    """(seconds, peak RSS in MiB, exit code) of one `vsexp plan` process."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _PEAK, "plan", str(path), "--results",
                        str(results)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                       text=True)
    seconds = time.perf_counter() - t0
    err, _, kb = r.stderr.rpartition("VmHWM ")
    if r.returncode:
        print(err, file=sys.stderr)
    return seconds, int(kb.split()[0]) / 1024, r.returncode


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    args = ap.parse_args()
    print("plan benchmark: `vsexp plan` of enormous sweeps (whole process: Python, imports, "
          "loading, checks, the plan)")
    print(f"{'sweep':<26} {'episodes':>12} {'time':>8} {'peak RSS':>10} {'per episode':>12}")
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        for shape, text in SHAPES.items():
            def run(n: int, text: str = text) -> tuple[float, float, int]:
                path = Path(tmp) / "big.toml"
                path.write_text('name = "bench_plan"\n' + text.format(n=n, r=max(1, n // 10)))
                return plan(path, Path(tmp) / "results")

            base = run(SMALL)[1]
            for n in args.sizes:
                seconds, mib, code = run(n)
                ok &= code == 0 and (n < 10_000_000 or (seconds < 30 and mib < 2048))
                per = (mib - base) * 2**20 / n
                if n >= 10_000_000:
                    record("bench_plan", f"planning 10^7 episodes, {shape}",
                           f"{seconds:.1f} s, {mib:.0f} MiB", "< 30 s, < 2 GB",
                           code == 0 and seconds < 30 and mib < 2048)
                print(f"{shape:<26} {n:>12,} {seconds:>7.1f}s {mib:>7.0f} MiB {per:>9.0f} B"
                      + ("" if code == 0 else f"  exit {code}"))
    print("target for 10^7 episodes (under 30 s, under 2 GB):", "met" if ok else "NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
