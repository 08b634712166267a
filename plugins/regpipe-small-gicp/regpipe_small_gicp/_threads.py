"""Thread counts: small_gicp runs on one thread unless told otherwise; regpipe's adapters default to all cores."""

from __future__ import annotations

import os

import attrs

#: small_gicp crashes (segfault) on absurd thread counts; more than this is a typo.
MAX_THREADS = 1024


def all_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))  # the cores this process may use, not the machine's
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def threads_field(doc: str = "threads (None: all cores)"):
    return attrs.field(default=None, validator=attrs.validators.optional([attrs.validators.ge(1), attrs.validators.le(MAX_THREADS)]), metadata={"doc": doc})


def resolve(num_threads: int | None) -> int:
    return all_cores() if num_threads is None else num_threads
