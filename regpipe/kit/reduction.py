"""The pair reduction the ICP registrars share: walk the pairs, let a per-pair factor add to the sums.

An ICP iteration pairs moved source point i with target row ``j = rows[i]``
(-1: no pair) and then needs sums over the pairs: moments for a closed-form
fit, normal equations for a Gauss-Newton step.  What differs between
variants is one pair's contribution (the *factor*: point-to-point,
point-to-plane, plane-to-plane); the walk is the same, and lives here once
(:func:`reduce_pairs`).  It splits the pairs into chunks, checks every row
(rows outside [-1, len(target)) are an index's broken answer: counted,
never read), hands each pair to the factor and keeps each chunk's partial
sums; :func:`sum_pairs` runs the chunks on threads and adds the partial sums
in chunk order, so the totals do not depend on the thread count.

A factor is a numba function, ``@njit(inline="always")`` so that it is
compiled into the walk's loop::

    def factor(acc, source, i, target, j, data) -> bool:
        '''Add pair (source row i, target row j)'s terms into acc; True if the pair counts.'''

``acc`` is the chunk's accumulator, a float64 array of the reduction's
``width``; ``data`` is whatever the factor needs besides the two point arrays
(normals, a centre, a kernel's scale: an array or a tuple), handed through
untouched.  A pair the factor rejects (no normal, weight 0) returns False
and should add nothing.  A factor needing scratch space (a Jacobian) makes it
with :func:`local_array`, which costs nothing per pair.

The walk is inlined into a compiled entry point of your own, with the factor
named there and ``width`` a constant; it takes the partial sums, the counts
and the range of chunks last, and releases the GIL, so :func:`sum_pairs` can
run ranges of chunks on threads::

    @njit(nogil=True, cache=True)
    def my_chunks(moved, target, rows, centre, partial, counts, first, last):
        reduce_pairs(my_factor, 7, moved, target, rows, centre, partial, counts, first, last)

    totals, kept, broken = sum_pairs(my_chunks, 7, len(rows), moved, target, rows, centre)

Why threads, not ``parallel=True``: a serial kernel compiles in about half
the time, and Python's threads sleep when idle, where an OpenMP pool spins
on cores another library needs (regpipe.runtime).

Why not pass the factor as an argument of one compiled, cached function:
numba specialises on the factor's dispatcher type, but a dispatcher type in
a signature makes ``cache=True`` miss in every new process (the cache index
compares dispatchers by identity), so each process would compile again, and
add a file to the cache each time.  The entry point's signature holds only
arrays and numbers, so its cache is loaded as any other kernel's.  (numba's
cache checks only the entry point's own source file: after editing this
module or a factor in another file, clear ``NUMBA_CACHE_DIR`` or touch the
entry point's file.)

Why a stack accumulator: a ``np.zeros`` one lives on the heap, where the
compiler cannot rule out that the factor's stores change the point arrays
it reads, so every pair loads and stores every sum; an accumulator from
:func:`local_array` cannot alias them, and the sums stay in registers (for
point-to-point, the same machine code as hand-written scalar sums).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

from regpipe.kit.threads import run_ranges

__all__ = ["MAX_CHUNKS", "MIN_CHUNK", "PARALLEL_PAIRS", "chunk_count", "local_array", "reduce_pairs", "sum_pairs",
           "upper_to_symmetric"]

#: Pairs per chunk at least, and chunks at most: a chunk's partial sums are one row of the partials.
MIN_CHUNK = 256
MAX_CHUNKS = 64
#: Fewer pairs than this are summed on the calling thread: below it a thread's start costs more than it saves.
PARALLEL_PAIRS = 16_384


@intrinsic
def local_array(typingctx, size, dtype):
    """``local_array(size, dtype)``: an uninitialised 1-D array on the stack of the compiled function calling it.

    ``size`` must be a constant in the source (a literal number); ``dtype`` a numba-typeable number class
    (``np.float64``, ``np.int64``).  Allocated once per call of the enclosing compiled function (a call
    inside a loop reuses the same memory), so it is free to call per pair; the compiler can keep its entries
    in registers.  Valid only while that function runs: never return it or keep it past the call (copy it
    out instead).
    """
    if not isinstance(size, types.IntegerLiteral) or size.literal_value < 1:
        return None
    if not isinstance(dtype, types.NumberClass):
        return None
    count, item = size.literal_value, dtype.instance_type
    array_type = types.Array(item, 1, "C")

    def codegen(context, builder, signature, args):
        data = cgutils.alloca_once(builder, context.get_value_type(item), size=count)
        array = make_array(array_type)(context, builder)
        itemsize = context.get_constant(types.intp, context.get_abi_sizeof(context.get_value_type(item)))
        populate_array(array, data=data, shape=[context.get_constant(types.intp, count)], strides=[itemsize],
                       itemsize=itemsize, meminfo=None)
        return array._getvalue()

    return array_type(size, dtype), codegen


@njit(inline="always")
def reduce_pairs(factor, width, source, target, rows, data, partial, counts, first, last):
    """Chunks ``first..last-1`` of the pairs (source row i, target row rows[i]), of ``len(partial)`` chunks.

    Chunk c's sums of what the factor added go to ``partial[c]`` (``width``,
    a constant, entries), the number of pairs it returned True for to
    ``counts[c, 0]`` and the number of rows outside [-1, len(target)) to
    ``counts[c, 1]`` (skipped; -1 is "no pair").  Chunks split the pairs
    evenly; an empty chunk sums to zeros.
    """
    m = rows.shape[0]
    n = target.shape[0]
    chunks = partial.shape[0]
    for c in range(first, last):
        acc = local_array(width, np.float64)
        for t in range(width):
            acc[t] = 0.0
        count = 0
        bad = 0
        for i in range(c * m // chunks, (c + 1) * m // chunks):
            j = rows[i]
            if j < 0 or j >= n:
                if j != -1:
                    bad += 1
                continue
            if factor(acc, source, i, target, j, data):
                count += 1
        for t in range(width):
            partial[c, t] = acc[t]
        counts[c, 0] = count
        counts[c, 1] = bad


def chunk_count(pairs: int) -> int:
    """Chunks for ``pairs`` pairs: at least :data:`MIN_CHUNK` pairs each, at most :data:`MAX_CHUNKS` of them."""
    return max(1, min(pairs // MIN_CHUNK, MAX_CHUNKS))


def sum_pairs(kernel: Callable, width: int, pairs: int, *args, workers: int = -1) -> tuple[np.ndarray, int, int]:
    """``kernel(*args, partial, counts, first, last)`` over the chunks of ``pairs`` pairs: (totals, kept, broken).

    ``kernel`` is a compiled entry point calling :func:`reduce_pairs` (and releasing the GIL, ``nogil=True``);
    from :data:`PARALLEL_PAIRS` pairs on, ranges of chunks run on up to ``workers`` threads (-1: all cores).
    The partial sums are added in chunk order, so the totals are the same on any number of threads.
    """
    chunks = chunk_count(pairs)
    partial = np.empty((chunks, width))
    counts = np.empty((chunks, 2), np.int64)
    if pairs < PARALLEL_PAIRS:
        kernel(*args, partial, counts, 0, chunks)
    else:
        run_ranges(lambda first, last: kernel(*args, partial, counts, first, last), chunks, workers=workers, grain=1)
    totals = partial[0].copy()
    for row in partial[1:]:
        totals += row
    return totals, int(counts[:, 0].sum()), int(counts[:, 1].sum())


def upper_to_symmetric(values: np.ndarray, size: int) -> np.ndarray:
    """A size x size matrix from the row-major flat ``values`` whose upper triangle (diagonal included) holds the
    sums: the lower triangle is copied from it (what a factor summing only ``b >= a`` leaves)."""
    return np.asarray(values)[_mirrored(size)]


@functools.cache
def _mirrored(size: int) -> np.ndarray:
    """For each entry (r, c) of a size x size matrix, the flat index of (min, max): one gather mirrors it."""
    rows, columns = np.indices((size, size))
    return np.minimum(rows, columns) * size + np.maximum(rows, columns)
