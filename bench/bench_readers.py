"""Readers of an enormous store: the peak resident memory of each reading command.

A synthetic store of n runs (10^6 and 10^7) is written in the store's own format (the runs
schema, a manifest recording every chunk, each part's metadata), faster than simulating: two
swept settings (a gain of 10 values and one random pose text per episode), every metric, the
goal's list columns, an [expect] table grouped by the gain. Then each reader runs in its own
process, which reports its own peak RSS (VmHWM): `vsexp ls`, `show`, `check`,
`check` of an experiment without [expect], `query` (a group-by over every run, and over a pose
part), `vsexp plot` (a band of steps by the gain), `vsexp report NAME` (its automatic
figures: status bars and metric bands by the gain, the convergence domain of its random poses)
and `vsexp report --all` (both experiments' figures, then the page).
Targets (issue 21, item 20): every reader under 1 GB at 10^6 runs and under 2 GB at 10^7.
Usage: `python bench/bench_readers.py [--sizes 1000000 10000000] [--only show check]
[--store DIR]` (`--store`: keep each size's store in DIR/<n>, and reuse it when there, as the
10^7 store takes minutes to write).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from results import record  # bench/ is the script's folder: on the path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SIZES = (1_000_000, 10_000_000)
TARGET_MB = {1_000_000: 1000, 10_000_000: 2000}
CHUNK = 65_536
NAME, BARE = "big", "big_bare"

# Each reader reports its own peak (VmHWM, reset at exec: `wait4`'s maxrss would carry over
# this process's own peak at the fork).
HWM = ("import atexit, sys\n"
       "def peak():\n"
       "    kb = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')]\n"
       "    sys.stderr.write(f'\\nVmHWM {kb[0]}\\n')\n"
       "atexit.register(peak)\n")
CLI = HWM + "from vsexp.cli import main\nmain(sys.argv[1:], prog_name='vsexp')\n"


def write_store(results: Path, name: str, n: int, expect: bool) -> None:
    """A store of `n` runs in the store's format, written a chunk at a time."""
    import numpy as np
    import pyarrow as pa

    from vsexp.store import store as st
    from vsexp.store.manifest import Manifest

    s = st.Store(results, name)
    swept = {"controller.gain": pa.float64(), "initial.pose": pa.string()}
    schema = st.runs_schema(swept)
    rng = np.random.default_rng(0)
    chunks = {}
    for c, start in enumerate(range(0, n, CHUNK)):
        m = min(CHUNK, n - start)
        cid = f"000-{c:05d}"
        index = np.arange(start, start + m)
        xyz = rng.normal(size=(m, 3)).round(12)
        poses = [f"SE3({x!r},{y!r},{z!r})*SE3.RPY(0,0,0.6)" for x, y, z in xyz.tolist()]
        columns = {"episode_id": pa.array([f"draw={i}" for i in index.tolist()]),
                   "episode_index": pa.array(index), "seed": pa.array(index.astype(np.uint64)),
                   "group": pa.array(["0"] * m), "controller.gain": pa.array(
                       0.01 + 0.01 * (index % 10)), "initial.pose": pa.array(poses),
                   "status": pa.array(np.where(index % 7 == 0, "max_iter", "converged"))}
        stars = pa.array([[312.0, 312.0, 712.0, 712.0]] * m, pa.list_(pa.float64()))
        for f in schema:
            if f.name in columns:
                continue
            if pa.types.is_list(f.type):
                columns[f.name] = stars
            elif pa.types.is_string(f.type):
                columns[f.name] = pa.nulls(m, pa.string())
            elif pa.types.is_integer(f.type):
                columns[f.name] = pa.array(rng.integers(0, 200, m), f.type)
            else:
                columns[f.name] = pa.array(rng.random(m), f.type)
        table = pa.Table.from_pydict(columns, schema=schema)
        s.write_part("runs", cid, st.with_metadata(table, {"chunk": cid, "spec_hash": "bench"}))
        chunks[cid] = {"state": "done", "episodes": m, "group": "0", "first_index": start,
                       "last_index": start + m - 1, "traces": False}
    checks = [{"name": "converged_fraction", "min": 0.5, "max": None, "by": ["controller.gain"],
               "status": None, "where": {}, "claim": ""},
              {"name": "median.steps", "min": None, "max": 1000.0, "by": [], "status": None,
               "where": {"controller.gain": [0.05]}, "claim": ""}] if expect else []
    s.write_manifest(Manifest.from_json({
        "schema_version": st.SCHEMA_VERSION, "name": name, "spec_hash": "bench",
        "state": "complete", "episodes": n, "total_episodes": n,
        "layout": {"chunk_size": CHUNK, "limit": None}, "chunks": chunks,
        "swept": list(swept), "group_by": ["controller.gain"],
        "resolved": {"base": {"initial.pose": "SE3(1,1,-3)*SE3.RPY(0,0,0.6)"}},
        "expect": {"checks": checks, "compare": []}}))


def bare(results: Path) -> None:
    """The same store without [expect], its parts hard links to the first one's."""
    from vsexp.store import store as st

    m = st.Store(results, NAME).read_manifest()
    s = st.Store(results, BARE)
    (s.root / "runs").mkdir(parents=True)
    for part in (results / NAME / "runs").iterdir():
        os.link(part, s.root / "runs" / part.name)
    s.write_manifest(dataclasses.replace(m, name=BARE, expect={"checks": [], "compare": []}))


def peak(args: list[str]) -> tuple[float, float, int]:
    """(seconds, peak RSS in MB, exit code) of one reader's process (its own VmHWM)."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, *args], stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    err, _, kb = r.stderr.rpartition("VmHWM ")
    if r.returncode:
        print(err.strip()[-500:], file=sys.stderr)
    return time.perf_counter() - t0, int(kb.split()[0]) * 1.024 / 1000, r.returncode


def readers(results: Path) -> dict[str, list[str]]:
    cli = ["-c", CLI]
    where = ["--results", str(results)]
    return {
        "ls": [*cli, "ls", *where],
        "show": [*cli, "show", NAME, *where],
        "check": [*cli, "check", NAME, *where],
        "check (no [expect])": [*cli, "check", BARE, *where],
        "query group-by": [*cli, "query", 'SELECT "controller.gain", count(*), median(steps) '
                           "FROM runs GROUP BY 1", *where],
        "query pose part": [*cli, "query", 'SELECT round("initial.pose.x"), count(*) FROM runs '
                            f"WHERE experiment = '{NAME}' GROUP BY 1", *where],
        "plot": [*cli, "plot", NAME, "--x", "controller.gain", "--y", "steps", "--out",
                 str(results / "plot.png"), *where],
        "report NAME": [*cli, "report", NAME, "--no-index", *where],
        "report --all": [*cli, "report", "--all", *where],
    }


WRITTEN = ".bench-store-written"  # beside a kept store's experiments once it is whole


@contextlib.contextmanager
def store_of(n: int, keep: Path | None) -> Iterator[Path]:
    """A results folder holding both experiments of n runs: a new temporary one, or `keep/<n>`
    (written there unless a whole one already is, then kept for the next run)."""
    if keep is None:
        with tempfile.TemporaryDirectory() as tmp:
            yield _written(Path(tmp), n)
        return
    results = keep / str(n)
    if not (results / WRITTEN).is_file():
        import shutil

        shutil.rmtree(results, ignore_errors=True)
        results.mkdir(parents=True)
        _written(results, n)
        (results / WRITTEN).write_text(f"{n}\n")
    else:
        print(f"(store of {n:,} runs reused from {results})")
    yield results


def _written(results: Path, n: int) -> Path:
    t0 = time.perf_counter()
    write_store(results, NAME, n, expect=True)
    bare(results)
    print(f"(store of {n:,} runs written in {time.perf_counter() - t0:.0f} s)")
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--only", nargs="+", metavar="READER", default=None,
                    help="Only these readers (their names as printed, such as show).")
    ap.add_argument("--store", type=Path, default=None, metavar="DIR",
                    help="Keep each size's store in DIR/<n> and reuse it when there.")
    args = ap.parse_args()
    print("readers benchmark: peak RSS of each reading command on a synthetic store")
    print(f"{'reader':<22} {'runs':>12} {'time':>8} {'peak RSS':>10} {'target':>8}")
    ok = True
    rows = []
    for n in args.sizes:
        with store_of(n, args.store) as results:
            target = TARGET_MB.get(n, 2000)
            for reader, cmd in readers(results).items():
                if args.only and reader not in args.only:
                    continue
                seconds, mb, code = peak(cmd)
                met = code == 0 and mb < target
                ok &= met
                record("bench_readers", f"reader `{reader}`, {n:,} runs", f"{mb:.0f} MB peak",
                       f"< {target} MB", met)
                rows.append({"reader": reader, "runs": n, "seconds": round(seconds, 2),
                             "peak_mb": round(mb), "target_mb": target, "ok": met})
                print(f"{reader:<22} {n:>12,} {seconds:>7.1f}s {mb:>7.0f} MB {target:>5} MB"
                      + ("" if met else "  MISSED" + (f" (exit {code})" if code else "")),
                      flush=True)
    out = ROOT / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "readers.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
