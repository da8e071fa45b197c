"""`vsexp plan` of enormous sweeps: wall time and peak resident memory of the whole process.

Sweeps of 10^6 and 10^7 episodes, each written two ways: a linspace of gains (one axis of n
values, checked and hashed without materialising n Python objects) and a 10-value grid with
n/10 repeats. Each `vsexp plan` runs in its own process, which reports its own peak RSS.
Target (issue 9, item 10): 10^7 episodes in under 30 s and under 2 GB.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIZES = (1_000_000, 10_000_000)
SHAPES = {
    "linspace of n gains": '[sweep.grid]\n"controller.gain" = {{ linspace = [0.01, 0.2, {n}] }}\n',
    "10 gains x n/10 repeats": '[sweep]\nrepeats = {r}\n[sweep.grid]\n"controller.gain" = '
                               '{{ linspace = [0.01, 0.2, 10] }}\n',
}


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
    print("plan benchmark: `vsexp plan` of enormous sweeps (whole process: Python, imports, "
          "loading, checks, the plan)")
    print(f"{'sweep':<26} {'episodes':>12} {'time':>8} {'peak RSS':>10}")
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        for n in SIZES:
            for shape, text in SHAPES.items():
                path = Path(tmp) / "big.toml"
                path.write_text('name = "bench_plan"\n' + text.format(n=n, r=n // 10))
                seconds, mib, code = plan(path, Path(tmp) / "results")
                ok &= code == 0 and (n < 10_000_000 or (seconds < 30 and mib < 2048))
                print(f"{shape:<26} {n:>12,} {seconds:>7.1f}s {mib:>7.0f} MiB"
                      + ("" if code == 0 else f"  exit {code}"))
    print("target for 10^7 episodes (under 30 s, under 2 GB):", "met" if ok else "NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
