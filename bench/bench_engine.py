"""Engine throughput in episode-steps per second, against a plain one-episode loop baseline.

Run by `make bench`. Throughput is reported as absolute numbers and as ratios against the
baseline measured in the same run (the machines are shared and noisy): the baseline is the same
point-IBVS law (4 points, true depth, current Jacobian, no history) written as a plain Python
loop over one episode with numpy 2-vectors and `np.linalg.pinv`, the way a first textbook
implementation reads. It uses only the public API (`vsexp.IBVS`, ...), so it measures whatever
the tree has; bench/bench_trees.py compares trees. The table is also written as Markdown to
`bench/out/engine.md`. EKF-PBVS is reported as a ratio to PBVS at B = 1024 on one core, with
its target (`EKF_TARGET`: the exit code is 1 where it is missed). The camera on a Panda arm and
on the pan/tilt head are reported at B = 1 and B = 8192 on one core as ratios to free-flying
point IBVS from the same starts, the Panda's at B = 8192 with its target (`ARM_TARGET`).
The engine against today's (`TODAY`, issue 27): point IBVS at B = 8192 (`TODAY_TARGET`) and
the other laws (no slower), each tree in a worker process of its own on one core, measured in
turn in this run (`against_today`). Every case is also recorded to the bench table
(`bench/results.py`).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from bench_trees import child_env, extract, markdown, resolve, se3_exp, start_poses, trans_rz

import vsexp
from results import record  # bench/results.py: the table of every case
from vsexp import IBVS, PBVS, IBVSEllipse, IBVSLines

cam = vsexp.CentralCamera()
OUT = Path(__file__).resolve().parent / "out"


def _poses(B: int) -> np.ndarray:
    return start_poses("IBVS", B)


def baseline(n_episodes: int = 5, niter: int = 200) -> tuple[float, int]:
    """The plain loop: one episode at a time, one step at a time. Returns (seconds, steps)."""
    P = np.array([[-0.25, -0.25, 0], [-0.25, 0.25, 0], [0.25, 0.25, 0], [0.25, -0.25, 0.0]])
    pstar = 512 + 200 * np.array([[-1, -1], [-1, 1], [1, 1], [1, -1.0]])
    fp = 800.0
    total = 0
    t0 = time.perf_counter()
    for T in _poses(n_episodes):
        for _ in range(niter):
            Ti = np.linalg.inv(T)
            Pc = (Ti[:3, :3] @ P.T).T + Ti[:3, 3]
            uv = fp * Pc[:, :2] / Pc[:, 2:3] + 512
            e = (pstar - uv).ravel()
            if np.linalg.norm(e) < 0.5:
                break
            rows = []
            for (u, v), Z in zip(uv - 512, Pc[:, 2], strict=True):
                rows.append([-fp / Z, 0, u / Z, u * v / fp, -(fp**2 + u**2) / fp, v])
                rows.append([0, -fp / Z, v / Z, (fp**2 + v**2) / fp, -u * v / fp, -u])
            vel = 0.08 * np.linalg.pinv(np.array(rows)) @ e
            T = T @ se3_exp(vel)
            total += 1
    return time.perf_counter() - t0, total


def measure(make, B: int, repeat: int) -> tuple[float, int]:
    """Best-of-repeat seconds and the episode-steps actually simulated."""
    best = np.inf
    for _ in range(repeat):
        servo = make(B)
        t0 = time.perf_counter()
        r = servo.run()
        best = min(best, time.perf_counter() - t0)
    return best, int(np.sum(r.steps))


LAWS = {
    "ibvs": lambda B: IBVS(cam, pose0=_poses(B), record="none"),
    "pbvs": lambda B: PBVS(cam, pose0=_poses(B), record="none"),
    "ekf_pbvs": lambda B: PBVS(cam, pose0=_poses(B), record="none",
                               settings={"controller.law": "ekf_pbvs"}),
    "lines": lambda B: IBVSLines(cam, pose0=_near(B), record="none"),
    "ellipse": lambda B: IBVSEllipse(cam, pose0=_near(B), record="none"),
    # the sampled loop (`vsexp.control.loop`): two frames of latency and a first-order robot of
    # one sample period, on the generic step (the compiled steps serve the ideal loop alone)
    "latency": lambda B: IBVS(cam, pose0=_poses(B), record="none", settings=LATENCY),
    # a stereo pair (`vsexp.control.rig_ibvs`): both cameras' points stacked after their
    # mounts' adjoints, the triangulated depth, on the generic step
    "stereo": lambda B: IBVS(cam, pose0=_poses(B), record="none", depth="stereo",
                             settings={"controller.law": "rig", "rig.baseline": 0.2}),
}
LATENCY = {"loop.latency": 2, "loop.period": 0.02, "robot.tau": 0.02}
LATENCY_TARGET = 1 / 3
"""The latency loop's throughput at B = 1024, at least this fraction of PBVS's (issue 24)."""


def _near(B: int) -> np.ndarray:
    """The lines' and ellipse's default start, perturbed per episode."""
    d = np.random.default_rng(1).normal(scale=0.05, size=(B, 6))
    return trans_rz(0.5, 0.4, -1, 0.4) @ se3_exp(d)


def points(n: int):
    """Point IBVS on an n × n grid of the chapter's 0.5 m square, goal 1 m in front."""
    return lambda B: IBVS(cam, P=vsexp.mkgrid(n, 0.5), pose0=_poses(B),
                          posef=trans_rz(0, 0, 1, 0), record="none")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    ap.add_argument("--today-only", action="store_true",
                    help="only the comparison with today's engine (`TODAY`)")
    ap.add_argument("--rounds", type=int, default=5,
                    help="rounds of the comparison with today's engine (default 5)")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--first-runs", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve()
        return
    if args.first_runs:
        first_runs(args.first_runs)
        return
    if args.today_only:
        raise SystemExit(int(against_today(2 if args.quick else args.rounds, args.quick)[0]))
    sizes = [1, 64, 1024] if args.quick else [1, 64, 1024, 8192]
    repeat = 1 if args.quick else 3

    t, n = baseline()
    base = n / t
    header = ["law", "B", "episode-steps/s", "x baseline", "us/ep-step"]
    rows = []
    rate: dict[tuple[str, int], float] = {}

    def row(law: str, B: int, t: float, n: int, keep: bool = True) -> None:
        rate[law, B] = n / t
        rows.append([law, str(B), f"{n / t:,.0f}", f"{n / t / base:.1f}", f"{1e6 * t / n:.3f}"])
        print(f"{law:10} {B:>6} {n / t:>16,.0f} {n / t / base:>11.1f} {1e6 * t / n:>11.3f}",
              flush=True)
        if keep:  # (the arm's rows are recorded by its own lines)
            record("bench_engine", f"{law}, B = {B}",
                   f"{n / t:,.0f} episode-steps/s ({n / t / base:.1f}x the plain loop)")

    title = f"baseline: plain one-episode loop, point IBVS: {base:,.0f} episode-steps/s"
    print(title)
    print(f"{'law':10} {'B':>6} {'episode-steps/s':>16} {'x baseline':>11} {'us/ep-step':>11}")
    for B in sizes:
        row("ibvs", B, *measure(LAWS["ibvs"], B, repeat))
    for B in (1, 256) if args.quick else (1, 8192):  # the stereo pair (issue 25)
        row("stereo", B, *measure(LAWS["stereo"], B, repeat))
        from results import record  # bench/results.py: the table of every case

        record("bench_engine", f"stereo pair IBVS, B = {B}",
               f"{rate['stereo', B]:,.0f} episode-steps/s ({rate['stereo', B] / base:.1f} x "
               "the plain loop)")
    B = 256 if args.quick else 1024
    for law in ("pbvs", "lines", "ellipse"):
        row(law, B, *measure(LAWS[law], B, repeat))
    for k in (2, 4, 8):  # cost against the number of features (2 per point)
        row(f"ibvs {k * k}pt", B, *measure(points(k), B, repeat))
    row("ibvs ideal", B, *measure(LAWS["ibvs"], B, repeat))  # the same run's ideal loop
    row("latency", B, *measure(LAWS["latency"], B, repeat))
    to_ideal, to_pbvs = (rate["latency", B] / rate[law, B] for law in ("ibvs ideal", "pbvs"))
    verdict = "met" if to_pbvs >= LATENCY_TARGET else "MISSED"
    latency = (f"latency loop (latency 2, first-order robot) at B = {B}: {to_ideal:.2f} x the "
               f"ideal loop's throughput, {to_pbvs:.2f} x PBVS's (target >= "
               f"{LATENCY_TARGET:.2f}: {verdict})")
    print(latency)
    record("bench_engine", f"latency loop against PBVS, B = {B}", f"{to_pbvs:.2f}x",
           f">= {LATENCY_TARGET:.2f}x", verdict == "met")
    missed = ekf_against_pbvs(1024, repeat, row) or verdict != "met"
    arm_lines = robots_against_free([1, 256 if args.quick else 8192], repeat,
                                    lambda *a: row(*a, keep=False))
    missed = missed or arm_lines[-1].endswith("MISSED")
    today_missed, today = against_today(2 if args.quick else args.rounds, args.quick)
    missed = missed or today_missed
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {peak:,.0f} MiB")
    OUT.mkdir(exist_ok=True)
    (OUT / "engine.md").write_text(f"<!-- make bench: bench/bench_engine.py -->\n\n{title}; "
                                   f"peak resident memory {peak:,.0f} MiB\n\n"
                                   f"{markdown(header, rows)}\n\n{latency}\n\n"
                                   + "\n".join(arm_lines) + f"\n\n{today}\n")
    if missed:
        raise SystemExit(1)


EKF_TARGET = 1 / 3
"""EKF-PBVS's episode-steps per second over PBVS's, at least (issue 24)."""


def ekf_against_pbvs(B: int, repeat: int, row) -> bool:
    """EKF-PBVS against PBVS on the same B starts, measured in turn in this run on one core
    (the process pinned to one CPU for the pair): adds their rows, prints the ratio of their
    rates and returns whether it missed `EKF_TARGET`."""
    import os

    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(cpus)})
    best = {"pbvs": (np.inf, 0), "ekf_pbvs": (np.inf, 0)}
    try:  # interleaved, best of `repeat` each: a burst of load on the shared machine hits both
        for _ in range(repeat):
            for law in best:
                best[law] = min(best[law], measure(LAWS[law], B, 1))
    finally:
        os.sched_setaffinity(0, cpus)
    for law, (t, n) in best.items():
        row(f"{law} 1cpu", B, t, n)
    rates = {law: n / t for law, (t, n) in best.items()}
    ratio = rates["ekf_pbvs"] / rates["pbvs"]
    missed = ratio < EKF_TARGET
    print(f"ekf_pbvs / pbvs episode-steps per second at B = {B}, one core: {ratio:.2f} "
          f"(target >= {EKF_TARGET:.2f}){': MISSED' if missed else ''}", flush=True)
    record("bench_engine", f"EKF-PBVS against PBVS, B = {B}, one core", f"{ratio:.2f}x",
           f">= {EKF_TARGET:.2f}x", not missed)
    return missed


ARM_TARGET = 1 / 3
"""The Panda loop's episode-steps per second at B = 8192 over free-flying point IBVS's from the
same starts, at least (issue 25)."""


def _near_goal(B: int) -> np.ndarray:
    """Starts about the default desired camera pose SE3(0,0,-1), within the Panda's reach."""
    d = np.random.default_rng(2).normal(scale=0.05, size=(B, 6))
    return trans_rz(0, 0, -1, 0) @ se3_exp(d)


ROBOTS = {
    "free": lambda B: IBVS(cam, pose0=_near_goal(B), record="none"),
    "panda": lambda B: IBVS(cam, pose0=_near_goal(B), record="none",
                            settings={"robot.arm": "panda"}),
    # exercise 5's head: one point 2 m ahead, to a pixel far from the principal point
    "pan_tilt": lambda B: IBVS(cam, P=np.array([[0.2, -0.1, 0.0]]),
                               pose0=np.repeat(trans_rz(0, 0, -2, 0)[None], B, axis=0),
                               pstar=[[900.0, 880.0]], record="none",
                               settings={"controller.law": "pan_tilt"}),
}


def measure_cpu(make, B: int) -> tuple[float, int]:
    """`measure` once, in the process's CPU seconds rather than wall seconds (the shared
    machine's other jobs take wall time from a pinned process, not CPU time)."""
    servo = make(B)
    t0 = time.process_time()
    r = servo.run()
    return time.process_time() - t0, int(np.sum(r.steps))


def robots_against_free(sizes: list[int], repeat: int, row) -> list[str]:
    """The Panda loop and the pan/tilt head against free-flying point IBVS at each B, measured
    in turn in this run on one core, in CPU seconds (interleaved, best of `repeat`): adds their
    rows and returns the ratio lines, the last the Panda's at the largest B with its verdict.
    Each ratio is recorded (bench/results.py), the Panda's at the largest B with its target.
    Where a Panda step's time goes (B = 8192, one core of the loaded 2-core machine,
    2026-12-25), on the fused lanes (`control.fused_arm`) with the Jacobian's lane loops
    vectorised: some 1.1 us in all (0.17-0.19x over runs; 1.2-1.5 us and 0.15-0.17x in runs
    interleaved with those before, 4.2 us on the generic step), against 0.2 us for
    free-flying point IBVS (`control.fused`) in the same runs: the arm's step on the lanes
    (`arm_kernels.lanes_step`) about 0.6 us per lane (the C library's sine and cosine of 7
    joints 0.08, 4 camera chains 0.03-0.04 each, 3 Jacobians 0.03 each, 3 Cholesky factors
    0.045 and solves 0.02 each, the condition bounds 0.02), the inverse kinematics of the
    starts (`arm.solve` on the compiled chain) some 0.1 us per episode-step
    of these 68-step episodes, the point-IBVS lanes the rest."""
    import os

    from results import record  # bench/results.py: the table of every case

    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(cpus)})
    lines = []
    try:
        for B in sizes:
            best = {name: (np.inf, 0) for name in ROBOTS}
            for _ in range(repeat):
                for name, make in ROBOTS.items():
                    best[name] = min(best[name], measure_cpu(make, B))
            for name, (t, n) in best.items():
                row(f"{name} 1cpu", B, t, n)
            rates = {name: n / t for name, (t, n) in best.items()}
            for name in ("pan_tilt", "panda"):
                ratio = rates[name] / rates["free"]
                line = (f"{name} / free-flying point IBVS episode-steps per second at B = {B}, "
                        f"one core: {ratio:.3f}")
                held = name == "panda" and sizes[-1] == B
                if held:
                    line += (f" (target >= {ARM_TARGET:.2f}: "
                             f"{'met' if ratio >= ARM_TARGET else 'MISSED'})")
                print(line, flush=True)
                record("bench_engine", f"{name} / free-flying point IBVS, B = {B}, one core",
                       f"{ratio:.3f}x", f">= {ARM_TARGET:.2f}x" if held else "",
                       ratio >= ARM_TARGET if held else None)
                lines.append(line)
    finally:
        os.sched_setaffinity(0, cpus)
    return lines



# ------------------------------------------------- the engine against today's (issue 27)

TODAY = "593daf4"
"""The commit whose engine issue 27's ratios are against ("today": before step 0 ran in the
fused kernel)."""
TODAY_TARGET = 1.3
"""Point IBVS at B = 8192: episode-steps per second at least this many times today's."""
NO_SLOWER = 0.97
"""Every other law: at least this fraction of today's rate ("no slower", less the spread of a
same-run ratio on the shared machine: some 3 %)."""
FRESH = "fresh process, "
"""The prefix of the first-run cases' names (`first_runs`)."""
TODAY_CASES = {
    # name: (constructor, B, keyword arguments, target); random starts (`start_poses`)
    "point IBVS eterm 0": ("IBVS", 8192, {"eterm": 0.0, "niter": 200}, TODAY_TARGET),
    "point IBVS": ("IBVS", 8192, {"niter": 200}, TODAY_TARGET),
    "PBVS": ("PBVS", 1024, {}, NO_SLOWER),
    "lines": ("IBVSLines", 1024, {}, NO_SLOWER),
    "ellipse": ("IBVSEllipse", 1024, {}, NO_SLOWER),
}


def serve() -> None:
    """A worker: name the vsexp it imported, then answer one case name a line on stdin with
    [CPU s, episode-steps] of one `Servo.run()` (the build not timed), the first request for a
    case run once before, untimed. Every kernel compiles (or loads from the cache) at its first
    call (`jit.BUDGET_S = 0`: the steady state of a long sweep, not a first run's interpreted
    tier), in both trees alike."""
    import vsexp.geometry.jit as jit

    jit.BUDGET_S = 0.0
    warm: set[str] = set()
    print(json.dumps(str(Path(vsexp.__file__).resolve().parent.parent)), flush=True)
    for line in sys.stdin:
        name = json.loads(line)
        law, B, kw, _ = TODAY_CASES[name]
        make = getattr(vsexp, law)
        poses = start_poses("IBVS" if law in ("IBVS", "PBVS") else law, B)
        if name not in warm:
            make(cam, pose0=poses, record="none", **kw).run()
            warm.add(name)
        servo = make(cam, pose0=poses, record="none", **kw)
        t0 = time.process_time()
        r = servo.run()
        print(json.dumps([time.process_time() - t0, int(np.sum(r.steps))]), flush=True)


FIRST_RUNS = 4
"""Runs of a fresh process timed for the first-run comparison (`first_runs`)."""


def first_runs(name: str) -> None:
    """A fresh process's first `FIRST_RUNS` runs of a case, with the kernels' default tiers
    (`jit.BUDGET_S`: a call small enough runs interpreted, until the process has spent the
    budget; the numba cache is warm): prints the vsexp it imported, then [CPU s of every
    run(), episode-steps of one] (what a notebook, or a sweep's worker at its first chunks,
    sees)."""
    law, B, kw, _ = TODAY_CASES[name]
    make = getattr(vsexp, law)
    poses = start_poses("IBVS" if law in ("IBVS", "PBVS") else law, B)
    print(json.dumps(str(Path(vsexp.__file__).resolve().parent.parent)), flush=True)
    total, n = 0.0, 0
    for _ in range(FIRST_RUNS):
        servo = make(cam, pose0=poses, record="none", **kw)
        t0 = time.process_time()
        r = servo.run()
        total, n = total + time.process_time() - t0, int(np.sum(r.steps))
    print(json.dumps([total, n * FIRST_RUNS]), flush=True)


def _first_runs_in(tree: Path, cache: str | None, name: str) -> tuple[float, int]:
    """`first_runs` of case `name` in a fresh process whose vsexp is `tree`'s."""
    env = child_env(tree)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--first-runs", name],
                         env=env, cwd=str(tree), capture_output=True, text=True, check=True)
    where, result = out.stdout.splitlines()[:2]
    if Path(json.loads(where)) != tree.resolve():
        raise RuntimeError(f"the process imported vsexp from {where}, not {tree}")
    t, n = json.loads(result)
    return t, n


class _Tree:
    """A worker process (`serve`) whose `import vsexp` finds `tree`, its numba cache its own."""

    def __init__(self, tree: Path, cache: str | None):
        env = child_env(tree)
        if cache is not None:
            env["NUMBA_CACHE_DIR"] = cache
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     env=env, cwd=str(tree))
        where = Path(json.loads(self.proc.stdout.readline()))
        if where != tree.resolve():
            raise RuntimeError(f"the worker imported vsexp from {where}, not {tree}")

    def run(self, name: str) -> tuple[float, int]:
        self.proc.stdin.write(json.dumps(name) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("the worker ended")
        t, n = json.loads(line)
        return t, n

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def against_today(rounds: int, quick: bool) -> tuple[bool, str]:
    """Each case of `TODAY_CASES` in today's tree (`TODAY`, extracted by `bench_trees.extract`)
    and in this one, one worker process each, both pinned to one core (this process's last),
    in CPU seconds, the trees' order alternating from round to round: records each case's
    ratio of the median rates with its target, and returns (whether any missed, the Markdown
    table). A repository without the commit (a shallow clone) records the case as skipped."""
    from bench_trees import REPO

    sha = resolve(TODAY)
    if sha is None:
        msg = f"today's engine ({TODAY}) is not in this repository: its comparison is skipped"
        print(msg)
        record("bench_engine", f"point IBVS, B = 8192, against {TODAY}", "skipped: " + msg,
               f">= {TODAY_TARGET:g}x", None)
        return False, f"*{msg}*"
    old = extract(sha, OUT)
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(cpus)})
    names = list(TODAY_CASES)[:1] if quick else list(TODAY_CASES)
    rates: dict[tuple[str, str], list[float]] = {}
    try:
        trees = {"today": _Tree(old, str(old / ".numba")), "new": _Tree(REPO, None)}
        for r in range(rounds):
            for i, name in enumerate(names):
                order = ["today", "new"] if (r + i) % 2 == 0 else ["new", "today"]
                for tree in order:
                    t, n = trees[tree].run(name)
                    rates.setdefault((tree, name), []).append(n / t)
                    print(f"  round {r + 1}, {name}, {tree}: {n / t:,.0f} episode-steps/s",
                          flush=True)
        for w in trees.values():
            w.close()
        first = [n for n in names if n.startswith("point IBVS")]
        caches = {"today": (old, str(old / ".numba")), "new": (REPO, None)}
        for r in range(max(2, rounds // 2)):  # a fresh process per measurement: fewer rounds
            for i, name in enumerate(first):
                for tree in (["today", "new"] if (r + i) % 2 == 0 else ["new", "today"]):
                    t, n = _first_runs_in(*caches[tree], name)
                    rates.setdefault((tree, FRESH + name), []).append(n / t)
                    print(f"  round {r + 1}, {FRESH}{name}, {tree}: {n / t:,.0f} "
                          f"episode-steps/s", flush=True)
        names = names + [FRESH + n for n in first]
    finally:
        os.sched_setaffinity(0, cpus)
    header = ["case", "B", f"{TODAY} steps/s", "new steps/s", "ratio", "range", "target", "met"]
    rows, missed = [], False
    for name in names:
        B, target = (TODAY_CASES[name.removeprefix(FRESH)][i] for i in (1, 3))
        o, n = (statistics.median(rates[tree, name]) for tree in ("today", "new"))
        pairs = [b / a for a, b in zip(rates["today", name], rates["new", name], strict=True)]
        met = n / o >= target
        missed |= not met
        record("bench_engine", f"{name}, B = {B}, against {TODAY} (one core, CPU time)",
               f"{n:,.0f} episode-steps/s, {n / o:.2f}x", f">= {target:g}x", met)
        rows.append([name, str(B), f"{o:,.0f}", f"{n:,.0f}", f"{n / o:.2f}",
                     f"{min(pairs):.2f}–{max(pairs):.2f}", f">= {target:g}x",
                     "yes" if met else "NO"])
        print(f"{name} (B = {B}) against {TODAY}: {n / o:.2f}x (target >= {target:g}x)"
              f"{'' if met else ': MISSED'}", flush=True)
    title = (f"The engine against {TODAY}'s (issue 27): median episode-steps/s of {rounds} "
             f"rounds, each tree in its own process on one core, CPU time of `run()`; every "
             f"kernel compiled (loaded from the cache) at its first call, after a warm-up run "
             f"(the steady state of a long sweep), and, '{FRESH}...', the first "
             f"{FIRST_RUNS} runs of a fresh process with the kernels' default tiers (a "
             f"notebook's, or a sweep worker's first chunks: today's generic step 0 runs its "
             f"kernels interpreted until the process has spent `jit.BUDGET_S`)")
    return missed, f"### {title}\n\n{markdown(header, rows)}"


if __name__ == "__main__":
    main()
