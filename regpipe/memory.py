"""How much memory this process may still take, and the check that a large allocation fits before it is made.

Sizes that come from data and parameters (a decompressed file, an n x n graph, n x k neighbour tables) are
checked here first: a size that cannot fit is one InputError naming what needed it, not a process the kernel
kills or an allocator abort.  Available means the smaller of the machine's free memory (MemAvailable) and what an
address-space limit (ulimit -v, a container's child limit) leaves this process.
"""

from __future__ import annotations

import os

from regpipe.errors import InputError

__all__ = ["address_space_used", "available_bytes", "check_fits", "gigabytes"]


def address_space_used() -> int | None:
    """Bytes of address space this process holds now (VmSize; Linux), or None where the platform does not say."""
    try:
        with open("/proc/self/status") as status:
            return next(int(line.split()[1]) * 1024 for line in status if line.startswith("VmSize:"))
    except (OSError, ValueError, StopIteration):
        return None


def available_bytes() -> int | None:
    """Bytes this process can still allocate, or None where the platform does not say (then nothing is refused)."""
    found = []
    try:
        with open("/proc/meminfo") as info:
            found += [int(line.split()[1]) * 1024 for line in info if line.startswith("MemAvailable:")]
    except (OSError, ValueError, IndexError):
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            pass
    try:
        import resource

        limit = resource.getrlimit(resource.RLIMIT_AS)[0]
        used = address_space_used()
        if limit != resource.RLIM_INFINITY and used is not None:
            found.append(max(limit - used, 0))
    except (ImportError, OSError, ValueError):
        pass
    return min(found) if found else None


def gigabytes(nbytes: float) -> str:
    return f"{nbytes / 2**30:.3g} GB"


def check_fits(nbytes: int, what: str) -> None:
    """An InputError when ``nbytes`` is more than :func:`available_bytes`: ``{what} needs 3.2 GB, more than the
    1.1 GB of memory available``."""
    free = available_bytes()
    if free is not None and nbytes > free:
        raise InputError(f"{what} needs {gigabytes(nbytes)}, more than the {gigabytes(free)} of memory available")
