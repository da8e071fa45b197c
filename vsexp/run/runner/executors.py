"""Chunks run on local worker processes (`_local_outputs`, through `run.pool`) or on Dask
(`_dask_outputs`, its client and its timeouts), each yielding the chunks' outputs as they end."""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator
from typing import Any

from vsexp.common.errors import VsexpError
from vsexp.run.runner.worker import ChunkOutput, ChunkTask, Worker, execute_chunk


def _local_outputs(tasks: Iterator[ChunkTask], workers: int,
                   limit: Callable[[str], float | None] | None = None,
                   worker: Worker = execute_chunk) -> Iterator[ChunkOutput]:
    from vsexp.run.pool import SupervisedPool, TaskFailed

    with SupervisedPool(workers, worker) as pool:
        for cid, out in pool.run(((t.chunk_id, t) for t in tasks), limit):
            yield ChunkOutput(cid, error=out.message) if isinstance(out, TaskFailed) else out


DASK_TIMEOUT_ENV = "VSEXP_DASK_TIMEOUT"
DEFAULT_DASK_TIMEOUT = 10.0
"""Seconds to wait for a Dask scheduler to answer: a reachable one answers in milliseconds, so a
longer wait only delays the message; `VSEXP_DASK_TIMEOUT` sets another value."""


@contextlib.contextmanager
def _dask_client(workers: int, scheduler: str | None) -> Iterator[Any]:
    """A Dask client of `scheduler`, or of a LocalCluster of `workers` processes; closed (and the
    cluster stopped) on exit. Connects at once, so a run can fail before it writes anything."""
    try:
        import logging

        from distributed import Client, LocalCluster
    except ImportError:
        raise VsexpError("--executor dask needs Dask: pip install 'vsexp[dask]'") from None
    cluster = None
    if scheduler:
        timeout = _dask_timeout()
        try:
            client = Client(scheduler, timeout=timeout)
        except ValueError as e:  # not an address
            raise VsexpError(f"--scheduler {scheduler}: {e}") from None
        except OSError as e:
            raise VsexpError(f"cannot reach the Dask scheduler {scheduler} within {timeout:g} s "
                             f"({_os_reason(e)}); is `dask scheduler` running there? "
                             f"({DASK_TIMEOUT_ENV} sets the wait)") from None
    else:
        # no dashboard; the scheduler's HTTP server on any free loopback port, not on 8787
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR,
                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
        client = Client(cluster)
    # a lost scheduler is reported per chunk (`_dask_outputs`), not by the client's tracebacks
    client_log = logging.getLogger("distributed.client")
    level = client_log.level
    client_log.setLevel(logging.CRITICAL)
    try:
        yield client
    finally:
        client.close(timeout=DEFAULT_DASK_TIMEOUT)
        if cluster is not None:
            cluster.close(timeout=DEFAULT_DASK_TIMEOUT)
        client_log.setLevel(level)


def _os_reason(e: BaseException | None) -> str:
    """The first system error message in the chain of `e` (Dask wraps them in a timeout)."""
    while e is not None:
        if isinstance(e, OSError) and e.strerror:
            return e.strerror
        e = e.__cause__ or e.__context__
    return "no answer"


def _dask_timeout() -> float:
    raw = os.environ.get(DASK_TIMEOUT_ENV)
    if raw is None:
        return DEFAULT_DASK_TIMEOUT
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise VsexpError(f"{DASK_TIMEOUT_ENV}={raw!r}: expected a number of seconds above 0")
    return value


def _dask_outputs(tasks: Iterator[ChunkTask], client: Any, worker: Worker = execute_chunk,
                  limit: Callable[[str], float] | None = None) -> Iterator[ChunkOutput]:
    """Each chunk's output as it finishes on the cluster of `client`; a chunk whose worker died
    (once more than Dask's `allowed-failures` allow) or whose cluster went away is an error, and
    so is one still unfinished `limit(chunk id)` seconds after it was sent (a stopped or hung
    worker): it is cancelled. At most as many chunks are out as the cluster has threads, so a
    chunk's clock runs from about when it starts."""
    from distributed import wait

    todo, out = iter(tasks), {}  # future -> (chunk id, deadline)

    def send() -> str | None:
        """Send chunks up to the cluster's threads; why not, if the cluster is gone."""
        try:
            slots = max(1, sum(client.nthreads().values()))
        except Exception as e:
            return _one_line(e)
        while len(out) < slots and (t := next(todo, None)) is not None:
            fut = client.submit(worker, t, pure=False, key=f"vsexp-{t.chunk_id}-"
                                f"{os.getpid()}-{time.time_ns()}")
            out[fut] = (t.chunk_id, time.monotonic() + limit(t.chunk_id) if limit else math.inf)
        return None

    lost = send()
    while out:
        soonest = min(deadline for _, deadline in out.values())
        wait_s = None if soonest == math.inf else max(0.0, soonest - time.monotonic())
        try:
            done = wait(list(out), timeout=wait_s, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            done = set()
        except Exception:  # the cluster went away: each future out holds why
            done = set(out)
        for fut in done:
            cid, _ = out.pop(fut)
            try:
                yield fut.result()
            except Exception as e:  # a worker died or the cluster went away: one line, detail
                text = str(e).strip()
                yield ChunkOutput(cid, error=_one_line(e), detail=text or None)
            fut.release()
        now = time.monotonic()
        for fut, (cid, deadline) in list(out.items()):
            if deadline <= now and not fut.done():
                del out[fut]
                fut.cancel()
                yield ChunkOutput(cid, error=f"worker timed out after {limit(cid):g} s (its "
                                  "Dask worker stopped or hung); the chunk was cancelled")
        lost = lost or send()
    for t in todo if lost else ():  # never sent: the cluster had gone
        yield ChunkOutput(t.chunk_id, error=f"not sent: the Dask cluster went away ({lost})")


def _one_line(e: BaseException) -> str:
    """An exception as one line: its type and its message's first line."""
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0]}" if text else type(e).__name__
