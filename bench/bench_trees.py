"""Engine throughput of reference commits against the working tree, measured in the same run.

Run by `make bench`. Each reference commit is extracted with `git archive REV | tar -x` into
`bench/out/trees/<sha>/` (kept, so numba's on-disk cache of its kernels, which is keyed by the
source path, is reused on the next run); a commit this repository does not hold (a shallow
clone) is named and its section skipped. Each round starts one fresh worker process per tree
(PYTHONPATH set to the tree, the same interpreter), all on one core (the parent pins itself with
`os.sched_setaffinity` and its children inherit it), and sends every case to each tree in turn,
the trees' order alternating from case to case and round to round, so that the machine's load
drifts over all trees alike (with `--repeat`, several measurements per round, each tree's in
turn). A worker runs a case once to warm up (numba compiles what it has not cached), then times
`Servo.run()` alone, over as many runs as take `MIN_TIME` seconds (a single episode is run many
times) per measurement. The tables give the median episode-steps per second over every
measurement, and the range of the ratios of the measurements taken side by side (what the
machine's noise does to one); the interpreter's start and imports are not timed. The runs are
timed by the worker's CPU time (`--clock cpu`, the default: the machine is shared, and time
spent waiting for the core while another process has it is not the engine's) or by the wall
clock (`--clock wall`); the engine is single-threaded (its thread pools are set to one thread),
so on an idle core the two agree.

Only the public notebook API is used (`vsexp.CentralCamera`, `vsexp.IBVS`, `PBVS`, `IBVSLines`,
`IBVSEllipse`, `IBVSPhotometric`, `Result.steps`), as both the trees before and after the
feature-and-law redesign have it; each worker checks that it imported the tree it was given.
Each run also reports the steps its episodes took: the trees must agree on them for the ratio to
compare the same work, and a mismatch is printed.

The optional ViSP baseline (`bench/visp_ibvs.cpp`, C++ vpServo on the same 4-point task) is
built and run where ViSP's development files are installed, and skipped with the reason where
not. Tables are printed and written as Markdown to `bench/out/trees.md`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import visp_baseline  # bench/visp_baseline.py, beside this file

from results import record  # bench/results.py: the table of every case

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
OUT = HERE / "out"

# The commit before the feature-and-law redesign (issue 12: every law at least 0.95 of it) and
# the tree before the speed work (issue 13's ratios are against it).
REDESIGN_BASE = "cbb3566"
SPEED_BASE = "f1208ac"
B1_TARGET = 30_000.0  # episode-steps/s for one point-IBVS episode (issue 13)
VISP_TARGET = 40.0  # point IBVS at B = 8192 against ViSP's vpServo (issue 13)
MIN_TIME = 0.2  # s of timed runs per measurement: a single episode takes milliseconds
WARMUP_B = 64  # episodes of the warm-up run: enough to compile every path of the law


@dataclass(frozen=True)
class Case:
    """One benchmark: a constructor of the notebook API, a batch size, its keyword arguments,
    and the ratio new/old each reference commit's issue asks of it (None: reported only)."""

    name: str
    law: str
    B: int
    options: dict
    speed_target: float | None = None


CASES = [
    Case("ibvs current true", "IBVS", 8192, {"jacobian": "current"}, 2.0),
    Case("ibvs desired true", "IBVS", 8192, {"jacobian": "desired"}),
    Case("ibvs mean true", "IBVS", 8192, {"jacobian": "mean"}),
    Case("ibvs second_order true", "IBVS", 8192, {"jacobian": "second_order"}),
    Case("ibvs current constant", "IBVS", 8192, {"depth": 3.0}),
    Case("ibvs current estimate", "IBVS", 8192, {"depth": "estimate"}),
    Case("ibvs B=1", "IBVS", 1, {}),
    Case("pbvs", "PBVS", 1024, {}, 3.0),
    Case("lines", "IBVSLines", 1024, {}, 1.0),
    Case("ellipse", "IBVSEllipse", 256, {}, 1.0),
    Case("photometric", "IBVSPhotometric", 16, {}, 1.0),  # 576 intensities per episode
]
QUICK_B = {8192: 1024, 1024: 256, 256: 64, 16: 4, 1: 1}


# ---------------------------------------------------------------- the worker (inside a tree)

def se3_exp(xi) -> np.ndarray:
    """The exponential map of twists xi (..., 6) = (v, w) as transforms (..., 4, 4), for start
    poses and the plain-loop baseline: written here, so that the bench needs nothing from a
    tree but its public API."""
    xi = np.asarray(xi, dtype=float)
    v, w = xi[..., :3], xi[..., 3:]
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    W = np.zeros((*w.shape[:-1], 3, 3))
    W[..., 0, 1], W[..., 0, 2], W[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    W = W - np.swapaxes(W, -1, -2)
    small = th < 1e-8
    t = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(t) / t)
    b = np.where(small, 0.5, (1 - np.cos(t)) / t**2)
    c = np.where(small, 1 / 6, (t - np.sin(t)) / t**3)
    I3 = np.eye(3)
    T = np.zeros((*w.shape[:-1], 4, 4))
    T[..., :3, :3] = I3 + a * W + b * W @ W
    T[..., :3, 3] = ((I3 + b * W + c * W @ W) @ v[..., None])[..., 0]
    T[..., 3, 3] = 1.0
    return T


def trans_rz(x: float, y: float, z: float, angle: float) -> np.ndarray:
    """SE3(x, y, z) · Rz(angle)."""
    return se3_exp([0, 0, 0, 0, 0, angle]) + np.pad(np.array([[x], [y], [z]]), ((0, 1), (3, 0)))


def start_poses(law: str, B: int) -> np.ndarray:
    """B start poses (B, 4, 4): each constructor's default start, perturbed per episode by a
    fixed seed (the same in both trees), as `bench_engine.py` perturbs them."""
    rng = np.random.default_rng(0)
    if law in ("IBVS", "PBVS"):
        T0, scale = trans_rz(1, 1, -3, 0.6), [0.2, 0.2, 0.2, 0.05, 0.05, 0.2]
    elif law == "IBVSPhotometric":
        T0, scale = trans_rz(0.05, -0.05, -1.1, 0.1), [0.01] * 6
    else:
        T0, scale = trans_rz(0.5, 0.4, -1, 0.4), [0.05] * 6
    return T0 @ se3_exp(rng.normal(scale=scale, size=(B, 6)))


def measure(case: Case, B: int, warm_up: bool) -> list:
    """One measurement of `run()` alone, [wall s, CPU s, steps, runs]: as many runs as take
    `MIN_TIME`, after a warm-up run (whatever numba compiles on first call) if asked for."""
    import vsexp

    cam = vsexp.CentralCamera()
    make = getattr(vsexp, case.law)

    def servo(n: int):
        return make(cam, pose0=start_poses(case.law, n), record="none", **case.options)

    if warm_up:
        servo(min(B, WARMUP_B)).run()
    wall, cpu, steps, k = 0.0, 0.0, 0, 0
    while wall < MIN_TIME:
        s = servo(B)
        t0, c0 = time.perf_counter(), time.process_time()
        r = s.run()
        wall, cpu = wall + time.perf_counter() - t0, cpu + time.process_time() - c0
        steps, k = steps + int(np.sum(r.steps)), k + 1
    return [wall, cpu, steps, k]


def serve() -> None:
    """The worker: name the vsexp it imported, then answer one request a line on stdin,
    {"case", "B"}, with one measurement {"run": [wall s, CPU s, steps, runs]} on stdout; the
    first request for a case warms it up."""
    import vsexp

    by_name = {c.name: c for c in CASES}
    warm: set[str] = set()
    print(json.dumps({"vsexp": str(Path(vsexp.__file__).resolve().parent.parent)}), flush=True)
    for line in sys.stdin:
        q = json.loads(line)
        run = measure(by_name[q["case"]], q["B"], q["case"] not in warm)
        warm.add(q["case"])
        print(json.dumps({"run": run}), flush=True)


# ---------------------------------------------------------------- the parent

def resolve(rev: str) -> str | None:
    """The full sha of `rev` in this repository, or None where it does not hold it."""
    p = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", "--quiet",
                        f"{rev}^{{commit}}"], capture_output=True, text=True)
    return p.stdout.strip() if p.returncode == 0 else None


def extract(sha: str, out: Path) -> Path:
    """The tree of commit `sha` in <out>/trees/<sha> (extracted once, then reused)."""
    dest = out / "trees" / sha
    if (dest / "vsexp" / "__init__.py").exists():
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=dest.parent, prefix=".extract-"))
    git = subprocess.Popen(["git", "-C", str(REPO), "archive", sha, "vsexp"],
                           stdout=subprocess.PIPE)
    subprocess.run(["tar", "-x", "-C", str(tmp)], stdin=git.stdout, check=True)
    git.stdout.close()
    if git.wait() != 0:
        raise RuntimeError(f"git archive {sha} failed")
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest


def child_env(tree: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS"):
        env[var] = "1"  # one core: no thread pool competing with itself
    return env


class Worker:
    """A fresh interpreter whose `import vsexp` finds `tree`, answering requests of `serve`."""

    def __init__(self, name: str, tree: Path):
        self.name, self.tree = name, tree
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--serve"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env(tree),
            cwd=str(tree))
        where = Path(self._reply()["vsexp"])
        if where != tree.resolve():
            self.close()
            raise RuntimeError(f"{name}: the worker imported vsexp from {where}, not {tree}")

    def _reply(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            err = self.proc.stderr.read()[-3000:]
            raise RuntimeError(f"the worker for {self.name} ({self.tree}) ended: {err}")
        return json.loads(line)

    def run(self, case: Case, B: int) -> list:
        self.proc.stdin.write(json.dumps({"case": case.name, "B": B}) + "\n")
        self.proc.stdin.flush()
        return self._reply()["run"]

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def pin_one_core() -> int:
    """Pin this process (and so its children) to one core of those it may use: the last."""
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def _fmt(x: float | None) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:,.0f}"


def markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join([*lines, *("| " + " | ".join(r) + " |" for r in rows)])


def plain(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(x) for x in col) for col in zip(header, *rows, strict=True)]
    fmt = lambda r: "  ".join(x.ljust(w) if i == 0 else x.rjust(w)  # noqa: E731
                              for i, (x, w) in enumerate(zip(r, widths, strict=True)))
    return "\n".join([fmt(header), *(fmt(r) for r in rows)])


def tree_table(label: str, cases: list[Case], runs: dict, steps: dict, old: str,
               new: str, ref: str, B: dict) -> tuple[list[str], list[list[str]]]:
    """Rows: case, B, old and new median episode-steps/s, their ratio, the range of the ratios
    of the measurements taken side by side (how far the machine's noise moves one), its
    target, met."""
    header = ["case", "B", f"{label} steps/s", "new steps/s", "ratio", "range", "target", "met"]
    rows = []
    for c in cases:
        o, n = statistics.median(runs[old, c.name]), statistics.median(runs[new, c.name])
        ratio = n / o
        pairs = [b / a for a, b in zip(runs[old, c.name], runs[new, c.name], strict=True)]
        if ref == REDESIGN_BASE:
            target, met = "≥ 0.95×", ratio >= 0.95
        elif ref != SPEED_BASE:
            target, met = "—", None
        elif c.name == "ibvs B=1":
            target, met = f"≥ {B1_TARGET:,.0f}/s", n >= B1_TARGET
        elif c.speed_target is not None:
            target, met = f"≥ {c.speed_target:g}×", ratio >= c.speed_target
        else:
            target, met = "—", None
        note = "" if steps[old, c.name] == steps[new, c.name] else " (steps differ)"
        if met is not None:
            record("bench_trees", f"{c.name}{note} against {label}",
                   f"{_fmt(n)} episode-steps/s, {ratio:.2f}x", target, met)
        rows.append([c.name + note, str(B[c.name]), _fmt(o), _fmt(n), f"{ratio:.2f}",
                     f"{min(pairs):.2f}–{max(pairs):.2f}", target,
                     "—" if met is None else ("yes" if met else "NO")])
    return header, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--refs", nargs="*", default=[REDESIGN_BASE, SPEED_BASE],
                    help="reference commits to compare the working tree with")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds, each with a fresh worker per tree (default 3)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="measurements per case, tree and round, trees interleaved (default 1)")
    ap.add_argument("--out", type=Path, default=OUT,
                    help="where the trees are extracted and trees.md is written (bench/out)")
    ap.add_argument("--quick", action="store_true", help="smaller batches, one round")
    ap.add_argument("--cases", nargs="*", help="only these cases (names as in the table)")
    ap.add_argument("--no-visp", action="store_true", help="skip the ViSP baseline")
    ap.add_argument("--clock", choices=["cpu", "wall"], default="cpu",
                    help="time the runs by the process's CPU time (default: robust to other "
                         "processes sharing the core) or by the wall clock")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve()
        return
    by_name = {c.name: c for c in CASES}

    cases = [by_name[n] for n in args.cases] if args.cases else CASES
    rounds = 1 if args.quick else args.rounds
    B = {c.name: QUICK_B[c.B] if args.quick else c.B for c in cases}
    cpu = pin_one_core()
    trees: dict[str, Path] = {}
    sections: list[str] = []
    for ref in args.refs:
        sha = resolve(ref)
        if sha is None:
            msg = (f"reference commit {ref} is not in this repository (a shallow clone?): its "
                   f"comparison is skipped; `git fetch --unshallow` brings it")
            print(msg)
            sections.append(f"*{msg}*")
            continue
        trees[ref] = extract(sha, args.out)
    names = [*trees, "new"]
    trees["new"] = REPO
    t_start = time.perf_counter()
    print(f"engine throughput, episode-steps/s by {args.clock} time, one core (cpu {cpu}), "
          f"{rounds} round(s) × {args.repeat} measurements per case and tree; trees: " +
          ", ".join(f"{k} = {v}" for k, v in trees.items()))
    runs: dict[tuple[str, str], list[float]] = {}
    visp_skip = "not asked for (--no-visp)" if args.no_visp else visp_baseline.build()
    visp_runs: list[tuple[float, int, str]] = []
    n_visp = 128 if args.quick else 1024  # ViSP runs one episode after another: B is moot
    steps: dict[tuple[str, str], set[int]] = {}
    for r in range(rounds):
        workers = {name: Worker(name, trees[name]) for name in names}
        for i, c in enumerate(cases):
            for j in range(args.repeat):
                order = names if (r + i + j) % 2 == 0 else names[::-1]
                for name in order:
                    wall, cpu, n, k = workers[name].run(c, B[c.name])
                    runs.setdefault((name, c.name), []).append(
                        n / (cpu if args.clock == "cpu" else wall))
                    steps.setdefault((name, c.name), set()).add(n // k)
        for w in workers.values():
            w.close()
        if visp_skip is None:
            got = visp_baseline.measure(start_poses("IBVS", n_visp))
            if isinstance(got, str):
                visp_skip = got
            else:
                wall, cpu, n, version = got
                visp_runs.append((cpu if args.clock == "cpu" else wall, n, version))
        print(f"  round {r + 1}/{rounds} done ({time.perf_counter() - t_start:.0f} s)",
              flush=True)
    med = {k: statistics.median(v) for k, v in runs.items()}
    for ref in names[:-1]:
        header, rows = tree_table(ref, cases, runs, steps, ref, "new", ref, B)
        issue = ("issue 12: the redesign keeps ≥ 0.95× the throughput before it"
                 if ref == REDESIGN_BASE else
                 "issue 13: the speed targets against the tree before the speed work"
                 if ref == SPEED_BASE else f"against {ref}")
        title = f"Old tree {ref} against the working tree ({issue})"
        print(f"\n{title}\n{plain(header, rows)}")
        sections.append(f"### {title}\n\n{markdown(header, rows)}")
    if CASES[0] in cases:
        sections.append(visp_section(visp_skip, visp_runs, n_visp, med["new", CASES[0].name],
                                     steps["new", CASES[0].name], B[CASES[0].name]))
    args.out.mkdir(parents=True, exist_ok=True)
    md = args.out / "trees.md"
    md.write_text(f"<!-- make bench: bench/bench_trees.py -->\n\nEpisode-steps per second "
                  f"by {args.clock} time on one core, median of {rounds} round(s) × "
                  f"{args.repeat} measurements per case and tree, trees interleaved.\n\n"
                  + "\n\n".join(sections) + "\n")
    print(f"\nwritten: {md} ({time.perf_counter() - t_start:.0f} s)")


def visp_section(skip: str | None, runs: list[tuple[float, int, str]], n_visp: int, new: float,
                 new_steps: set[int], B: int) -> str:
    """ViSP's vpServo on the same task against the working tree's point IBVS at B = 8192, with
    the mean steps per episode of each (the same task takes about the same steps)."""
    if skip is not None:
        msg = f"ViSP baseline skipped: {skip}"
        print(f"\n{msg}")
        return f"*{msg}*"
    rate = statistics.median(n / t for t, n, _ in runs)
    ratio = new / rate
    header = ["case", "ViSP steps/s", "new steps/s", "ratio", "target", "met",
              "steps/episode ViSP, new"]
    rows = [[CASES[0].name, _fmt(rate), _fmt(new), f"{ratio:.1f}", f"≥ {VISP_TARGET:g}×",
             "yes" if ratio >= VISP_TARGET else "NO",
             f"{runs[0][1] / n_visp:.1f}, {min(new_steps) / B:.1f}"]]
    record("bench_trees", f"{CASES[0].name} against ViSP's vpServo",
           f"{_fmt(new)} episode-steps/s, {ratio:.1f}x", f"≥ {VISP_TARGET:g}×",
           ratio >= VISP_TARGET)
    title = (f"Working tree against ViSP {runs[0][2]}'s vpServo "
             f"(C++, {n_visp} episodes one after another, {len(runs)} run(s), median)")
    print(f"\n{title}\n{plain(header, rows)}")
    return f"### {title}\n\n{markdown(header, rows)}"


if __name__ == "__main__":
    main()
