"""Taking over a stale lock is atomic: real processes racing for it, never two holders.

Before: three processes that found the same stale lock each judged it stale and unlinked the
lock in place, which could already be the first taker's fresh one; two held it at once in 5 of
60 trials.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

from runner_helpers import cli_env

TRIALS = 40
PERIOD = 0.25  # s between trials: every racer tries at the same instant of each

# Each racer: at each trial's instant, take the lock; a holder marks itself in held/<trial>.<pid>,
# holds for a while (the others try meanwhile), then releases, and plants the next trial's stale
# lock: one naming a process that is gone.
RACER = """\
import json, os, socket, sys, time
from pathlib import Path
from vsexp.common.errors import VsexpError
from vsexp.store import store as st
results, start, trials, period, dead = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), \
    float(sys.argv[4]), int(sys.argv[5])
s = st.Store(results, "exp")
held = Path(results) / "held"
for i in range(trials):
    time.sleep(max(0.0, start + i * period - time.time()))
    lock = st.ExperimentLock(s.root / ".lock", say=lambda text: None)
    try:
        lock.acquire()
    except VsexpError:
        continue
    (held / f"{i}.{os.getpid()}").touch()
    time.sleep(period * 0.4)
    lock.release()
    (s.root / ".lock").write_text(json.dumps({"pid": dead, "host": socket.gethostname()}))
"""


def test_three_processes_taking_a_stale_lock_at_once_never_both_hold_it(tmp_path):
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    root = tmp_path / "exp"
    root.mkdir()
    (tmp_path / "held").mkdir()
    (root / ".lock").write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname()}))
    start = time.time() + 3
    procs = [subprocess.Popen([sys.executable, "-c", RACER, str(tmp_path), str(start),
                               str(TRIALS), str(PERIOD), str(gone.pid)], env=cli_env(),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for _ in range(3)]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    holders: dict[int, int] = {}
    for mark in (tmp_path / "held").iterdir():
        trial = int(mark.name.split(".")[0])
        holders[trial] = holders.get(trial, 0) + 1
    assert max(holders.values()) == 1, {t: n for t, n in holders.items() if n > 1}
    assert len(holders) >= TRIALS * 0.9  # a stale lock is taken over, almost every trial


def test_a_killed_holder_leaves_a_lock_the_next_run_takes_at_once(tmp_path):
    """The kernel drops a killed process's lock: its file, naming a gone pid, is taken over."""
    from vsexp.store import store as st

    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom vsexp.store import store as st\n"
         "lock = st.Store(sys.argv[1], 'exp').lock()\nlock.acquire()\nprint('held', flush=True)\n"
         "time.sleep(600)\n", str(tmp_path)], env=cli_env(), stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "held\n"
    s = st.Store(tmp_path, "exp")
    assert s.lock().holder()["pid"] == holder.pid
    holder.kill()
    holder.wait()
    notes: list[str] = []
    lock = st.ExperimentLock(s.root / ".lock", say=notes.append)
    with lock:
        assert json.loads((s.root / ".lock").read_text())["pid"] != holder.pid
    assert notes == [f"note: taking over the stale lock {s.root / '.lock'}: its process "
                     f"{holder.pid} is gone"]
    assert not (s.root / ".lock").exists()
