"""Workers that fail on purpose, for the runner and Dask tests: real failures in real processes.

`Faulty(kill=..., stop=..., raise_=...)` is passed to `runner.run(worker=...)` in place of
`runner.execute_chunk`; it reaches the worker processes pickled by reference (this module is
importable there: pytest puts tests/ on `sys.path`, which the fork server and Dask's spawned
workers inherit). For a chunk id it names it fails as asked; every other chunk it runs as
`execute_chunk` does. Production code has no such hook.
"""

from __future__ import annotations

import dataclasses
import os
import signal
from collections.abc import Iterable
from dataclasses import dataclass

from vsexp.run import runner

KILLED_EXIT_CODE = 70
"""The exit code of a worker `kill` ends (any code but 0 would do; 70 is EX_SOFTWARE)."""
MESSAGE = "fault injected by tests/faults.py"


@dataclass(frozen=True)
class Faulty:
    """A chunk worker: `kill` chunks end their worker process at once (as if killed), `stop`
    chunks make it stop itself with SIGSTOP (as if stopped from outside, a hang), `raise_`
    chunks raise inside the chunk's work (caught and reported as `execute_chunk` reports
    any exception)."""

    kill: frozenset[str] = frozenset()
    stop: frozenset[str] = frozenset()
    raise_: frozenset[str] = frozenset()

    def __call__(self, task: runner.ChunkTask) -> runner.ChunkOutput:
        if task.chunk_id in self.kill:
            os._exit(KILLED_EXIT_CODE)
        if task.chunk_id in self.stop:
            os.kill(os.getpid(), signal.SIGSTOP)
        if task.chunk_id in self.raise_:
            return runner.execute_chunk(dataclasses.replace(task, chunk=_Unreadable()))
        return runner.execute_chunk(task)


def faulty(kill: Iterable[str] = (), stop: Iterable[str] = (),
           raise_: Iterable[str] = ()) -> Faulty:
    return Faulty(frozenset(kill), frozenset(stop), frozenset(raise_))


class _Unreadable:
    """An episode table that raises when the worker reads it, inside `execute_chunk`'s own
    error handling, so the error is caught and reported by production code."""

    def table(self) -> None:
        raise RuntimeError(MESSAGE)
