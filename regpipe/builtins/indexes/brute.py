"""The brute-force index: every query against every target point, in a blocked numba kernel.

The kernel keeps a block of queries in vector registers and streams the
targets past them, so each target coordinate loaded serves a whole block and
the loop is pure arithmetic.  It records, per query, only the smallest squared
distance of each tile of targets and which tile held it; the winning tile is
then scanned again to find the row.  Distances are computed as
``(q - t).(q - t)`` directly, never as ``|q|^2 - 2 q.t + |t|^2``, so no
cancellation can pick a wrong neighbour.  Scratch memory is a few arrays the
size of one batch of queries, never a query x target matrix.  The k-NN kernel
(``query_knn``) streams tiles of targets past blocks of queries the same way,
keeping each query's k best in a small sorted buffer.
"""

from __future__ import annotations

import math

import attrs
import numba
import numpy as np
from numba import njit, prange

from regpipe.kit.index_checks import check_hint, check_k, check_max_distance, check_points, check_target, mark_misses
from regpipe.kit.knn import offer
from regpipe.component import Component
from regpipe.hookspecs import hookimpl
from regpipe.kit.validators import positive
from regpipe.kit.warmup import exercise_index

#: Queries per block: the kernel's inner loop runs over one block, vectorised.
QUERY_BLOCK = 64
#: Most query-target pairs one kernel call compares (well under a second): between calls the interpreter runs,
#: so Ctrl-C and SIGTERM stop a query of the Dragon against itself within a second.
BATCH_PAIRS = 1 << 30
#: Targets per tile: the granularity at which the winning tile is remembered.
TILE = 2048


@njit(parallel=True, cache=True, fastmath={"contract"})
def _tile_minima(queries_t, tx, ty, tz, n_splits, best, best_tile):
    """For each query and each of ``n_splits`` target ranges: smallest squared distance and its tile.

    ``queries_t`` is 3 x M with M a multiple of QUERY_BLOCK; ``best`` and
    ``best_tile`` are n_splits x M.
    """
    m = queries_t.shape[1]
    n = tx.shape[0]
    n_tiles = (n + TILE - 1) // TILE
    tiles_per_split = (n_tiles + n_splits - 1) // n_splits
    n_blocks = m // QUERY_BLOCK
    for task in prange(n_blocks * n_splits):
        block, split = task // n_splits, task % n_splits
        q0 = block * QUERY_BLOCK
        qx = queries_t[0, q0 : q0 + QUERY_BLOCK]
        qy = queries_t[1, q0 : q0 + QUERY_BLOCK]
        qz = queries_t[2, q0 : q0 + QUERY_BLOCK]
        out = best[split, q0 : q0 + QUERY_BLOCK]
        out_tile = best_tile[split, q0 : q0 + QUERY_BLOCK]
        for j in range(QUERY_BLOCK):
            out[j] = np.inf
            out_tile[j] = -1
        tile_min = np.empty(QUERY_BLOCK)
        first = split * tiles_per_split
        for tile in range(first, min(first + tiles_per_split, n_tiles)):
            for j in range(QUERY_BLOCK):
                tile_min[j] = np.inf
            for i in range(tile * TILE, min(n, tile * TILE + TILE)):
                x = tx[i]
                y = ty[i]
                z = tz[i]
                for j in range(QUERY_BLOCK):
                    dx = qx[j] - x
                    dy = qy[j] - y
                    dz = qz[j] - z
                    d = dx * dx + dy * dy + dz * dz
                    tile_min[j] = d if d < tile_min[j] else tile_min[j]
            for j in range(QUERY_BLOCK):
                if tile_min[j] < out[j]:
                    out[j] = tile_min[j]
                    out_tile[j] = tile


@njit(parallel=True, cache=True)
def _resolve(queries, targets, best, best_tile, distances, indices):
    """Pick each query's best tile over the splits, rescan it, write distance and row."""
    m = queries.shape[0]
    n = targets.shape[0]
    for j in prange(m):
        tile = best_tile[0, j]
        value = best[0, j]
        for s in range(1, best.shape[0]):
            if best[s, j] < value:
                value = best[s, j]
                tile = best_tile[s, j]
        qx, qy, qz = queries[j, 0], queries[j, 1], queries[j, 2]
        winner = tile * TILE
        smallest = np.inf
        for i in range(tile * TILE, min(n, tile * TILE + TILE)):
            dx = qx - targets[i, 0]
            dy = qy - targets[i, 1]
            dz = qz - targets[i, 2]
            d = dx * dx + dy * dy + dz * dz
            if d < smallest:
                smallest = d
                winner = i
        distances[j] = np.sqrt(smallest)
        indices[j] = winner


#: Targets per k-NN tile: a block of queries' squared distances to them fills QUERY_BLOCK x KNN_TILE scratch.
KNN_TILE = 256


@njit(parallel=True, cache=True, fastmath={"contract"})
def _knn(queries_t, tx, ty, tz, bound2, squared, rows):
    """The k = squared.shape[1] nearest targets of each query within ``bound2`` (squared), nearest first.

    ``queries_t`` is 3 x M' (M' >= M, a multiple of QUERY_BLOCK; padding lanes
    are never written).  Per block of queries and tile of KNN_TILE targets, the
    squared distances are computed in one vectorised pass into scratch; a
    second pass skips each target that is no nearer than any query's k-th best
    so far (a vectorised count) and otherwise inserts it into the sorted
    buffers of the queries it beats.  The buffers are the queries' own rows of
    ``squared`` and ``rows``; places left empty are (inf, -1).
    """
    m, k = squared.shape
    n = tx.shape[0]
    for block in prange(queries_t.shape[1] // QUERY_BLOCK):
        q0 = block * QUERY_BLOCK
        lanes = min(QUERY_BLOCK, m - q0)
        qx = queries_t[0, q0 : q0 + QUERY_BLOCK]
        qy = queries_t[1, q0 : q0 + QUERY_BLOCK]
        qz = queries_t[2, q0 : q0 + QUERY_BLOCK]
        worst = np.empty(QUERY_BLOCK)  # each query's k-th best so far (at most the bound); -inf: a padding lane
        for j in range(QUERY_BLOCK):
            worst[j] = bound2 if j < lanes else -np.inf
        for j in range(lanes):
            for t in range(k):
                squared[q0 + j, t] = np.inf
                rows[q0 + j, t] = -1
        tile = np.empty((KNN_TILE, QUERY_BLOCK))
        for t0 in range(0, n, KNN_TILE):
            t1 = min(n, t0 + KNN_TILE)
            for i in range(t0, t1):
                x = tx[i]
                y = ty[i]
                z = tz[i]
                out = tile[i - t0]
                for j in range(QUERY_BLOCK):
                    dx = qx[j] - x
                    dy = qy[j] - y
                    dz = qz[j] - z
                    out[j] = dx * dx + dy * dy + dz * dz
            for i in range(t0, t1):
                distances = tile[i - t0]
                nearer = 0
                for j in range(QUERY_BLOCK):
                    nearer += distances[j] < worst[j]
                if nearer == 0:
                    continue
                for j in range(QUERY_BLOCK):
                    d = distances[j]
                    if d < worst[j]:
                        best = squared[q0 + j]
                        offer(best, rows[q0 + j], d, i)
                        worst[j] = min(best[k - 1], bound2)
        for j in range(lanes):
            for t in range(k):
                squared[q0 + j, t] = math.sqrt(squared[q0 + j, t])


@attrs.frozen
class BruteForceIndex:
    """Exact search by comparing every query with every target point (numba, all cores).

    Blocked for cache and vectorised; memory is bounded by ``memory_mib``
    whatever the sizes, since queries are processed in batches.
    """

    memory_mib: float = attrs.field(
        default=256.0, validator=positive, metadata={"doc": "bound on the scratch memory of one query call"}
    )

    def build(self, points: np.ndarray) -> BuiltBruteForce:
        points = check_target(points, "brute build")
        return BuiltBruteForce(self, len(points), points, tuple(np.ascontiguousarray(points[:, k]) for k in range(3)))

    def warm_up(self) -> None:
        """Compile the build and query kernels (see regpipe.kit.warmup)."""
        exercise_index(self)


@attrs.frozen(eq=False)
class BuiltBruteForce:
    """A :class:`BruteForceIndex` built on one target: its points, and each coordinate as a column of its own."""

    index: BruteForceIndex
    targets: int  # number of target points
    points: np.ndarray = attrs.field(repr=False)  # N x 3, C-contiguous float64
    columns: tuple[np.ndarray, np.ndarray, np.ndarray] = attrs.field(repr=False)  # x, y, z, each contiguous

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        """Exact 1-NN of each point; ``hint`` is checked and not needed."""
        queries = check_points(points, "brute query")
        bound = check_max_distance(max_distance)
        check_hint(hint, len(queries), self.targets)
        m = len(queries)
        distances = np.empty(m)
        indices = np.empty(m, dtype=np.int64)
        n_tiles = -(-self.targets // TILE)
        # Split the targets too when there are too few query blocks to keep every core busy.
        threads = numba.get_num_threads()
        n_splits = int(min(n_tiles, max(1, -(-4 * threads // max(1, -(-m // QUERY_BLOCK))))))
        per_query = 8 * (3 + 2 * n_splits)  # transposed query + best value and tile per split
        batch = int(min(self.index.memory_mib * 2**20 // per_query, BATCH_PAIRS // self.targets))
        batch = max(QUERY_BLOCK, batch // QUERY_BLOCK * QUERY_BLOCK)
        for start in range(0, m, batch):
            chunk = queries[start : start + batch]
            padded = -(-len(chunk) // QUERY_BLOCK) * QUERY_BLOCK
            queries_t = np.empty((3, padded))
            queries_t[:, : len(chunk)] = chunk.T
            queries_t[:, len(chunk) :] = chunk[-1:].T  # padding lanes repeat a real query
            best = np.empty((n_splits, padded))
            best_tile = np.empty((n_splits, padded), dtype=np.int64)
            _tile_minima(queries_t, *self.columns, n_splits, best, best_tile)
            _resolve(chunk, self.points, best, best_tile, distances[start:], indices[start:])
        return mark_misses(distances, indices, bound)

    def query_knn(self, points: np.ndarray, k: int, max_distance: float | None = None):
        """Exact k nearest neighbours of each point: M x k distances (ascending) and rows, inf / -1 past the bound.

        Queries go in batches, their transposed copies within ``memory_mib`` as in ``query``; the k best of each
        query are kept in its rows of the answer itself (the answer's M x k arrays are the caller's).
        """
        queries = check_points(points, "brute query_knn")
        k = check_k(k)
        bound = check_max_distance(max_distance)
        m = len(queries)
        distances = np.empty((m, k))
        rows = np.empty((m, k), dtype=np.int64)
        bound2 = np.nextafter(bound * bound, np.inf)  # a hair past the bound, then mark_misses: at the bound counts
        # the transposed queries are the scratch memory_mib bounds (the kernel's own is a tile per running block)
        batch = int(min(self.index.memory_mib * 2**20 // 24, BATCH_PAIRS // self.targets))
        batch = max(QUERY_BLOCK, batch // QUERY_BLOCK * QUERY_BLOCK)
        for start in range(0, m, batch):
            chunk = queries[start : start + batch]
            padded = -(-len(chunk) // QUERY_BLOCK) * QUERY_BLOCK
            queries_t = np.empty((3, padded))
            queries_t[:, : len(chunk)] = chunk.T
            queries_t[:, len(chunk) :] = 0.0  # padding lanes: computed, never kept
            end = start + len(chunk)
            _knn(queries_t, *self.columns, bound2, distances[start:end], rows[start:end])
        return mark_misses(distances, rows, bound)


@hookimpl
def regpipe_components():
    return [Component("index", "brute", BruteForceIndex)]
