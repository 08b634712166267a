"""Ranges of work on threads, for compiled kernels that release the GIL (Cython ``nogil``, numba ``nogil=True``).

A kernel that works on rows ``first..last-1`` without the GIL runs in parallel by calling it on disjoint ranges
from several threads. Python threads that wait on a lock sleep at once, so this pool never spins on cores another
library needs (an OpenMP pool does, see regpipe.runtime), and it starts nothing until the first parallel call.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

__all__ = ["available_cores", "run_ranges", "threads_for"]

_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_lock = threading.Lock()


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, where the platform tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def threads_for(workers: int) -> int:
    """Threads for ``workers`` (-1: every available core; else at least 1)."""
    return available_cores() if workers == -1 else max(1, int(workers))


def _executor(helpers: int) -> ThreadPoolExecutor:
    """The shared pool, with at least ``helpers`` threads (it grows, never shrinks)."""
    global _pool, _pool_size
    with _lock:
        if _pool is None or _pool_size < helpers:
            _pool = ThreadPoolExecutor(helpers, thread_name_prefix="regpipe-kernel")
            _pool_size = helpers
        return _pool


def run_ranges(kernel: Callable[[int, int], object], total: int, *, workers: int = -1, grain: int = 2048) -> None:
    """Call ``kernel(first, last)`` on ranges covering ``0..total-1``, on up to ``workers`` threads.

    Work under ``2 * grain`` rows runs on the calling thread: below that a thread's start costs more than it saves.
    The calling thread works too; each thread takes the next of four ranges per thread until none is left, so one
    slow range (a hard region of space) does not hold the others up. The first exception raised in a range is
    raised here, after every thread has stopped.
    """
    threads = 1 if total < 2 * grain else min(threads_for(workers), total // grain)
    if threads <= 1:
        if total > 0:
            kernel(0, total)
        return
    pieces = min(4 * threads, total)
    ranges = iter([(total * i // pieces, total * (i + 1) // pieces) for i in range(pieces)])
    take = threading.Lock()

    def work() -> None:
        while True:
            with take:
                piece = next(ranges, None)
            if piece is None:
                return
            kernel(*piece)

    helpers = [_executor(threads - 1).submit(work) for _ in range(threads - 1)]
    error = None
    try:
        work()
    except BaseException as raised:  # noqa: BLE001 - raised below, once the helpers have stopped
        error = raised
        with take:  # the helpers stop after their current range
            for _ in ranges:
                pass
    for helper in helpers:
        try:
            helper.result()
        except BaseException as raised:  # noqa: BLE001
            error = error or raised
    if error is not None:
        raise error
