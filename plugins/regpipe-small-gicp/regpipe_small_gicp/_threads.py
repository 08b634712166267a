"""Thread counts: small_gicp runs on one thread unless told otherwise; regpipe's adapters default to all cores."""

from __future__ import annotations

import os

import attrs
from regpipe.kit import MAX_THREADS  # small_gicp crashes (segfault) on absurd thread counts


def all_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))  # the cores this process may use, not the machine's
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


#: A thread count: None or 1..MAX_THREADS.
threads = attrs.validators.optional([attrs.validators.ge(1), attrs.validators.le(MAX_THREADS)])


def threads_field(doc: str = "threads (None: all cores)", default: int | None = None):
    """A thread count: None (all cores) or 1..MAX_THREADS.

    Not regpipe.kit.thread_count, whose -1 means all cores: small_gicp's adapters say None for that.
    """
    return attrs.field(default=default, validator=threads, metadata={"doc": doc})


def resolve(num_threads: int | None) -> int:
    return all_cores() if num_threads is None else num_threads
