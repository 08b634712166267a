"""The brute-force index: every query against every target point, in a blocked numba kernel.

The kernel keeps a block of queries in vector registers and streams the
targets past them, so each target coordinate loaded serves a whole block and
the loop is pure arithmetic.  It records, per query, only the smallest squared
distance of each tile of targets and which tile held it; the winning tile is
then scanned again to find the row.  Distances are computed as
``(q - t).(q - t)`` directly, never as ``|q|^2 - 2 q.t + |t|^2``, so no
cancellation can pick a wrong neighbour.  Scratch memory is a few arrays the
size of one batch of queries, never a query x target matrix.
"""

from __future__ import annotations

import attrs
import numba
import numpy as np
from numba import njit, prange

from regpipe.kit.validators import positive
from regpipe.kit.index_checks import check_hint, check_max_distance, check_points, check_target, mark_misses
from regpipe.warmup import exercise_index

#: Queries per block: the kernel's inner loop runs over one block, vectorised.
QUERY_BLOCK = 64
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
        """Compile the build and query kernels (see regpipe.warmup)."""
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
        batch = int(self.index.memory_mib * 2**20 // per_query) // QUERY_BLOCK * QUERY_BLOCK
        batch = max(QUERY_BLOCK, batch)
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
