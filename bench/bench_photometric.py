"""Servoing on rendered images, on one core: whole-image photometric servoing on ViSP's scene
(experiments/exercises/visp_photometric.toml, 320 x 240, 66,000 intensities an episode) and
rendered-disc point servoing (`ibvs_discs`), at B = 1 and the fastest batch size (of `SIZES`
and `DISC_SIZES`), with each run's peak memory, against ViSP's own photometric example (the
anchor, `visp_photometric.cpp`) measured in the same run.

Run by `make bench`. Each measurement is a fresh process pinned to one core (its thread pools
set to one thread), which starts as a worker does (`run.preload`: its modules and every kernel
the numba cache holds, so that no small call runs interpreted), runs the batch once to warm up
(numba compiles or loads what it needs), then times `run.batch.run_chunk` on B copies of the
episode (the worker's own call: the engine, its tables), and reports its CPU and wall seconds,
the passes its episodes took and its peak resident memory (VmHWM, warm-up included). Rates are
passes per CPU second (the machine is shared: time waiting for the core is not the program's);
the wall clock is printed beside them.
ViSP's example is built against the installed ViSP (Debian's libvisp-vs-dev and
libvisp-robot-dev, which `make bench` installs where it can) and run on the same core; where
it cannot be built the reason is printed and the ratios are left out. Where ViSP's Klimt image
(visp-images-data) is absent, the photometric case runs visp_photometric_camera.toml, ViSP's
scene on a bundled photograph, and the anchor is skipped (its texture is Klimt's).

The issue's targets (issue 26): photometric passes per second at least 10 times ViSP's at the
fastest batch size, and 3 times at B = 1; the exit code is 1 where one is missed. The table is
also written as Markdown to `bench/out/photometric.md`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import visp_baseline  # bench/visp_baseline.py, beside this file: the one build of ViSP programs
from bench_trees import markdown, plain

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
SOURCE = HERE / "visp_photometric.cpp"
BINARY = OUT / "visp_photometric"
KLIMT = Path("/usr/share/visp-images-data/ViSP-images/Klimt/Klimt.pgm")
MODULES = ["-lvisp_vs", "-lvisp_visual_features", "-lvisp_robot", "-lvisp_core"]
MISSING = ("ViSP's development files are not installed (Debian: apt-get install libvisp-vs-dev "
           "libvisp-robot-dev)")
SIZES = (1, 4, 8, 16, 64)
DISC_SIZES = (1, 4, 16)
TARGET_FAST, TARGET_ONE = 10.0, 3.0
THREADS = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                             "NUMBA_NUM_THREADS")}
DISCS = {"controller.type": "ibvs_discs", "target.type": "circle", "target.n": 10,
         "target.radius": 0.3, "render.width": 512, "render.height": 512,
         "initial.pose": "SE3(0.05,-0.03,-1.2)*SE3.Rz(0.3)"}
"""The rendered-disc case: ten discs on a circle of 0.3 m (the contract's target), the default
1024 x 1024 camera rendered at 512 x 512, from 1.2 m and 0.3 rad off the goal 1 m ahead."""

CHILD = r"""
import json, os, resource, sys, time
import numpy as np
import vsexp.run.preload  # noqa: F401  (as a worker starts: its modules, the cached kernels)
case, B, toml = sys.argv[1], int(sys.argv[2]), sys.argv[3]
from vsexp.run.batch import run_chunk
if case == "photometric":
    from vsexp.config.spec import load_experiment
    from vsexp.config.sweep import expansion
    chunk = expansion(load_experiment(toml)).chunk(np.zeros(1, dtype=np.int64))
    table, seeds = chunk.table(), chunk.seeds()
else:
    import pandas as pd
    from vsexp.config.params import defaults
    table, seeds = pd.DataFrame([{**defaults(), **json.loads(toml)}]), np.zeros(1, np.uint64)
run_chunk(table, seeds)  # warm up: numba compiles or loads the kernels
batch = table.iloc[[0] * B].reset_index(drop=True)
c0, t0 = time.process_time(), time.perf_counter()
runs = run_chunk(batch, np.repeat(seeds, B)).runs
cpu, wall = time.process_time() - c0, time.perf_counter() - t0
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(json.dumps({"cpu": cpu, "wall": wall, "passes": int(runs.steps.sum()),
                  "steps": int(runs.steps.max()), "status": sorted(set(runs.status)),
                  "err_t": float(runs.pose_err_t.max()), "peak_mib": hwm / 1024}))
"""


def _core() -> int:
    """The core every measurement is pinned to: the last one this process may use."""
    return max(os.sched_getaffinity(0))


def measure(case: str, B: int, arg: str) -> dict:
    """One measurement in a fresh pinned process (see the module docstring)."""
    env = {**os.environ, **THREADS, "PYTHONPATH": str(ROOT)}
    core = _core()
    p = subprocess.run([sys.executable, "-c", CHILD, case, str(B), arg], capture_output=True,
                       text=True, env=env, cwd=ROOT,
                       preexec_fn=lambda: os.sched_setaffinity(0, {core}))
    if p.returncode != 0:
        raise SystemExit(f"bench_photometric: {case} at B = {B} failed: {p.stderr[-800:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def visp(repeats: int) -> dict | str:
    """ViSP's example `repeats` times on the pinned core: its CPU and wall seconds a pass, its
    passes and final pose error, or why it cannot run."""
    if not KLIMT.exists():
        return f"{KLIMT} is missing (Debian: apt-get install visp-images-data)"
    if (why := visp_baseline.build(SOURCE, BINARY, MODULES, MISSING)) is not None:
        return why
    out = visp_baseline.run(BINARY, f"{KLIMT} 400 {repeats}\n", _core())
    if isinstance(out, str):
        return out
    passes, wall, cpu, render, err_t, err_r, version = out
    n = int(passes) * repeats
    return {"passes": int(passes), "cpu_ms": 1e3 * float(cpu) / n,
            "wall_ms": 1e3 * float(wall) / n, "render_ms": 1e3 * float(render) / n,
            "err_t": float(err_t), "err_r": float(err_r), "version": version}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)),
                    help="batch sizes of the photometric case (comma-separated)")
    ap.add_argument("--disc-sizes", default=",".join(map(str, DISC_SIZES)),
                    help="batch sizes of the disc case (comma-separated; none: '')")
    ap.add_argument("--visp-repeats", type=int, default=3)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    disc_sizes = [int(s) for s in args.disc_sizes.split(",") if s]
    klimt = KLIMT.exists()
    toml = str(ROOT / "experiments" / "exercises" /
               ("visp_photometric.toml" if klimt else "visp_photometric_camera.toml"))
    anchor = visp(args.visp_repeats)
    header = ["case", "B", "passes", "ms/pass (cpu)", "ms/pass (wall)", "passes/s (cpu)",
              "x ViSP", "peak MiB"]
    rows, rates, status = [], {}, 0
    for case, arg, batches in (("photometric", toml, sizes),
                               ("discs", json.dumps(DISCS), disc_sizes)):
        for B in batches:
            m = measure(case, B, arg)
            ms = 1e3 * m["cpu"] / m["passes"]
            rates[case, B] = 1e3 / ms
            ratio = (f"{rates[case, B] * anchor['cpu_ms'] / 1e3:.1f}"
                     if case == "photometric" and isinstance(anchor, dict) else "")
            rows.append([case, str(B), f"{m['steps']} ({', '.join(m['status'])})",
                         f"{ms:.3f}", f"{1e3 * m['wall'] / m['passes']:.3f}",
                         f"{rates[case, B]:,.0f}", ratio, f"{m['peak_mib']:,.0f}"])
            print("  ".join(rows[-1]), flush=True)  # as it goes (the table follows)
    lines = [plain(header, rows), ""]
    if isinstance(anchor, dict):
        rows.append([f"ViSP {anchor['version']} example", "1", str(anchor["passes"]),
                     f"{anchor['cpu_ms']:.3f}", f"{anchor['wall_ms']:.3f}",
                     f"{1e3 / anchor['cpu_ms']:,.0f}", "1.0", ""])
        lines = [plain(header, rows), "",
                 f"ViSP's rendering alone: {anchor['render_ms']:.3f} ms a pass (wall); its "
                 f"final pose error {anchor['err_t']:.2e} m, {anchor['err_r']:.2e} rad"]
        B_fast = max(sizes, key=lambda B: rates["photometric", B])
        fast = rates["photometric", B_fast] * anchor["cpu_ms"] / 1e3
        for what, got, target in ((f"the fastest batch (B = {B_fast})", fast, TARGET_FAST),
                                  *([("B = 1", rates["photometric", 1] * anchor["cpu_ms"] / 1e3,
                                      TARGET_ONE)] if 1 in sizes else [])):
            ok = got >= target
            status |= not ok
            from results import record  # bench/results.py: the table of every case

            record("bench_photometric", f"photometric at {what} against ViSP's example",
                   f"{got:.1f}x its passes/s", f">= {target:g}x", ok)
            lines.append(f"photometric at {what}: {got:.1f} x ViSP's passes per second "
                         f"(target {target:g} x): {'met' if ok else 'MISSED'}")
    else:
        lines.append(f"ViSP's anchor skipped: {anchor}")
    if not klimt:
        lines.append("Klimt is absent: the photometric case ran on the bundled 'camera' photo")
    text = "\n".join(lines)
    print(text)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "photometric.md").write_text(
        "# Servoing on rendered images, one core\n\n" + markdown(header, rows) + "\n\n"
        + "\n".join(lines[2:]) + "\n")
    return status


if __name__ == "__main__":
    sys.exit(main())
