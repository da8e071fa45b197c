"""A local process pool that survives its workers dying.

`concurrent.futures.ProcessPoolExecutor` marks the whole pool broken when one worker dies, and every
pending task fails with it. Here each worker has its own pipe and runs one task at a time, so the
parent always knows which task a dead worker held: that task alone is reported as failed, a fresh
worker takes the dead one's place, and the other tasks go on. A task may carry a time limit: a
worker still busy with it when the limit passes (stopped, hung, or just too slow) is killed and
replaced the same way, so one stuck process never holds up the run.

Workers ignore SIGINT (Ctrl-C reaches the whole process group; the parent decides what to stop),
and so does the fork server, from its start: it inherits SIG_IGN, so a Ctrl-C while it imports
the engine prints no traceback there.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from vsexp.run.threads import WORKER_ENV, engine_env

_POLL_S = 1.0
VSEXP_WORKER_MODULES = ("vsexp.run.preload",)
"""What vsexp's workers need (`vsexp.run.preload`: their modules and compiled kernels); the fork
server loads it once so every worker starts warm."""


@dataclass
class TaskFailed:
    """What the pool yields for a task whose worker died before answering."""

    message: str


def _worker_main(conn: Connection, fn: Callable[[Any], Any]) -> None:
    """Run tasks from `conn` until told to stop or the parent goes away."""
    # Ctrl-C reaches the whole process group; the parent decides what to stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # what the fork server imported lives as long as the worker: the collector need not walk
    # it (a full collection of those objects cost the first chunk about half a second)
    gc.freeze()
    parent = os.getppid()
    while True:
        try:
            if not conn.poll(_POLL_S):
                if os.getppid() != parent:
                    return
                continue
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        key, payload = msg
        result = fn(payload)
        try:
            conn.send((key, result))
        except (BrokenPipeError, OSError):
            return


def _seconds(s: float | None) -> str:
    return f"{s:.0f}" if s is not None and s >= 10 else f"{s:g}"


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "worker process stopped answering"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"worker process killed by {name}"
    return f"worker process exited with code {code}"


class _Worker:
    def __init__(self, ctx: Any, fn: Callable[[Any], Any]) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, fn), daemon=True)
        spawn = ctx.get_start_method() == "spawn"  # forkserver children inherit the server's
        with _sigint_ignored() if spawn else contextlib.nullcontext():
            self.proc.start()
        child.close()
        self.key: Any = None
        self.limit: float | None = None  # the current task's time limit (s) and its deadline
        self.deadline = float("inf")

    def give(self, key: Any, payload: Any, limit: float | None) -> None:
        """Send one task, with its time limit in seconds (None: no limit)."""
        self.key, self.limit = key, limit
        self.deadline = time.monotonic() + limit if limit is not None else float("inf")
        with contextlib.suppress(OSError):  # a worker dead already: its sentinel says so
            self.conn.send((key, payload))

    def stop(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.send(None)
        self.proc.join(timeout=2)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self.conn.close()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Start processes in here to have them ignore SIGINT from their first instruction: they
    inherit SIG_IGN (and Python installs its KeyboardInterrupt handler only where SIGINT is not
    ignored). This thread holds a Ctrl-C back meanwhile (blocked, not lost) and gets it after;
    keep it short, as another thread of this process could receive the signal and drop it."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(
            signal, "pthread_sigmask"):
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    saved = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, saved)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _context(preload: tuple[str, ...] = VSEXP_WORKER_MODULES) -> Any:
    """The "forkserver" context (spawn where there is none), its server preloading `preload`."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    if preload:
        ctx.set_forkserver_preload(list(preload))
    return ctx


_warmed_in: int | None = None  # the process that started the fork server through `warm_up`


def warm_up(preload: tuple[str, ...] = VSEXP_WORKER_MODULES) -> None:
    """Start the fork server now, so its imports of `preload` overlap the caller's own work."""
    ctx = _context(preload)
    if ctx.get_start_method() != "forkserver":
        return
    from multiprocessing import forkserver, resource_tracker

    global _warmed_in
    if _warmed_in == os.getpid():  # started here already: no SIGINT window again
        forkserver.ensure_running()
        return
    # first, and outside `_sigint_ignored`: starting it unblocks SIGINT, which would then be lost
    resource_tracker.ensure_running()
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(engine_env())  # one BLAS thread a worker
    try:
        with _sigint_ignored():
            forkserver.ensure_running()
        _warmed_in = os.getpid()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class SupervisedPool:
    """`workers` processes running `fn(payload)`; `fn` must pickle by reference (a module-level
    function, or an instance of a module-level class), importable in the workers.

    Processes come from the "forkserver" start method, which forks them from a clean server that
    has already imported `preload`: workers start fast and do not inherit the parent's threads.
    """

    def __init__(self, workers: int, fn: Callable[[Any], Any],
                 preload: tuple[str, ...] = VSEXP_WORKER_MODULES) -> None:
        warm_up(preload)
        self._ctx = _context(preload)
        self._fn = fn
        self._workers = [_Worker(self._ctx, fn) for _ in range(max(1, workers))]

    def run(self, tasks: Iterable[tuple[Any, Any]],
            limit: Callable[[Any], float | None] | None = None) -> Iterator[tuple[Any, Any]]:
        """Yield (key, result) for every (key, payload) of `tasks` as each finishes, in any order.

        `tasks` is consumed lazily: one task is made ahead, while the workers compute, and a
        worker that finishes is given it before its result is yielded (and stored by the
        caller), so no worker waits for the parent. A task whose worker dies, or is still busy
        `limit(key)` seconds after the task was sent (None: no limit), yields a `TaskFailed`
        result; the worker is killed if need be and replaced, and the rest go on.
        """
        pending = iter(tasks)
        ahead: list[tuple[Any, Any]] = []  # the next task, made before a worker asks for it
        busy: dict[Connection, _Worker] = {}

        def make_ahead() -> None:
            if not ahead:
                ahead.extend(itertools.islice(pending, 1))

        def feed(w: _Worker) -> None:
            make_ahead()
            if ahead:
                key, payload = ahead.pop()
                busy[w.conn] = w
                w.give(key, payload, limit(key) if limit is not None else None)

        for w in self._workers:
            feed(w)
        make_ahead()
        while busy:
            sentinels = {w.proc.sentinel: w for w in busy.values()}
            first = min(w.deadline for w in busy.values())
            ready = wait([*busy, *sentinels],
                         None if first == float("inf") else max(0.0, first - time.monotonic()))
            finished: list[tuple[_Worker, Any, Any]] = []
            for obj in ready:
                w = busy.get(obj) if isinstance(obj, Connection) else sentinels.get(obj)
                if w is None or any(w is f[0] for f in finished):
                    continue
                try:
                    if w.conn.poll():
                        _, result = w.conn.recv()
                        finished.append((w, w.key, result))
                        continue
                except (EOFError, OSError):
                    pass
                w.proc.join(timeout=5)
                finished.append((w, w.key, TaskFailed(_describe_exit(w.proc.exitcode))))
            now = time.monotonic()
            for w in [w for w in busy.values() if w.deadline <= now
                      and not any(w is f[0] for f in finished)]:
                try:
                    if w.conn.poll():  # it answered just in time: the next wait picks it up
                        continue
                except (EOFError, OSError):  # it died just now: the next wait says so
                    continue
                w.proc.kill()  # SIGKILL ends a stopped process too
                w.proc.join()
                finished.append((w, w.key, TaskFailed(f"worker timed out after "
                                                      f"{_seconds(w.limit)} s")))
            for w, _, _ in finished:
                del busy[w.conn]
                if not w.proc.is_alive():
                    w.conn.close()
                    i = self._workers.index(w)
                    w = self._workers[i] = _Worker(self._ctx, self._fn)
                feed(w)
            for _, key, result in finished:
                yield key, result
            make_ahead()

    def close(self) -> None:
        for w in self._workers:
            w.stop()
        self._workers = []

    def terminate(self) -> None:
        for w in self._workers:
            w.proc.kill()
            w.proc.join()
            w.conn.close()
        self._workers = []

    def __enter__(self) -> SupervisedPool:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.terminate()
