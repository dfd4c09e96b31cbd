"""The figures' process pool: runs in worker processes (one per core), started by ``spawn``,
each a signal-aware process of its own.

A worker turns Ctrl-C and the terminating signals into the end of the run it is in (ended
KILLED, its results so far kept) and exits between runs; it also ends itself when the process
that started it is gone. :func:`execute` yields the runs as they finish and, on any exception
of its caller (Ctrl-C included), ends every worker before the exception propagates.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from experiments.results import Record, Task
from pmoloc.tracking.provenance import command_line, export_command

_in_run = False  #: a pool worker is inside a run (a signal then ends the run first)


def _worker_task(run: Callable[[Task], Record], task: Task) -> Record:
    """``run(task)`` in a pool worker: an interrupted worker (Ctrl-C, SIGTERM: the run is
    ended KILLED first) exits instead of taking the next task."""
    global _in_run
    _in_run = True
    try:
        return run(task)
    except KeyboardInterrupt:
        sys.stderr.flush()
        os._exit(130)
    finally:
        _in_run = False


def _worker_signal(signum: int, frame: Any) -> None:
    """A pool worker's signal handler: inside a run, as Ctrl-C (the run ends KILLED, its
    results so far kept); between runs there is nothing to save, so the worker just exits."""
    from pmoloc import signals

    if _in_run:
        raise signals.ctrl_c(signum)
    os._exit(128 + signum)


def _watch_parent(parent: int) -> None:
    """End this worker when the process that started it is gone (reparented): first as a
    signal would (the run in progress ends KILLED), then for certain."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30.0)
        os._exit(130)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _init_worker(command: str, parent: int) -> None:
    """A worker's set-up, before its first run: the figure's command line for its runs' tags,
    one thread, its signal handlers, and the watch on the process that started it."""
    from pmoloc import signals

    export_command(command)  # the worker's runs carry the command that started the figure
    signals.redeliver_swallowed()  # a signal handled inside a finaliser is not lost
    os.environ["OMP_NUM_THREADS"] = "1"  # one core per worker (OpenMP pools started later)
    for signum in (signal.SIGINT, *signals.TERMINATING):  # SIGINT: ignored while spawning
        if signum == signal.SIGINT or signal.getsignal(signum) != signal.SIG_IGN:
            signal.signal(signum, _worker_signal)
    _watch_parent(parent)


def _stop_pool(pool: ProcessPoolExecutor, grace_s: float = 10.0) -> None:
    """End a pool's workers now: SIGTERM (each ends its run KILLED and exits), then SIGKILL
    for any still alive after ``grace_s``."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)


def execute(
    tasks: Sequence[Task], jobs: int, run: Callable[[Task], Record]
) -> Iterator[tuple[Task, Record | BaseException]]:
    """``run`` each of ``tasks`` on ``jobs`` processes (in-process if 1), yielding as they
    finish; ``run`` is a module-level function (a worker imports it by name). On any exception
    (Ctrl-C, SIGTERM, an error of the caller) the workers are ended before it propagates: none
    outlives this call."""
    if jobs <= 1:
        for task in tasks:
            try:
                yield task, run(task)
            except Exception as exc:  # a bad override, an environment error: one run's failure
                yield task, exc
        return
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding torch threads
    pool = ProcessPoolExecutor(
        min(jobs, max(len(tasks), 1)),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(command_line(), os.getpid()),
    )
    pending: dict[Future, Task] = {}
    try:
        # the workers start with SIGINT ignored (inherited through exec), so that a Ctrl-C
        # while they import is not a traceback from each; their initializer takes it over
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            pending.update({pool.submit(_worker_task, run, t): t for t in tasks})
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                task = pending.pop(fut)
                exc = fut.exception()
                yield task, exc if exc is not None else fut.result()
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def progress(done: int, total: int, text: str) -> None:
    """One line of progress on stderr, redrawn in place."""
    width = 24
    filled = int(width * done / max(total, 1))
    bar = "#" * filled + "-" * (width - filled)
    print(f"\r[{bar}] {done}/{total} {text:<60}", end="", file=sys.stderr, flush=True)
