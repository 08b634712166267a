"""The warm-kdtree index: a kd-tree with tight node boxes, seeded by hints (kernels in _warm_kdtree.pyx).

Each node stores the bounding box of its own points (not the cell its splits
define), so a query far from a surface prunes whole subtrees that a plain
kd-tree would open; each leaf also stores a box along its points' principal
axes, thin across a flat patch of surface, which rules out most leaves near a
far query before their points are read.

Every search starts in one leaf: the hint's (last iteration's answer, inside
ICP), or else the leaf cell the query falls in.  Its nearest point bounds the
nearest distance exactly; the search then climbs towards the root, searching
the sibling subtrees still in reach, and stops once the ball of the best
distance lies inside the current subtree's box.  With a good hint that happens
a level or two up.  The answer is exact whatever the hint was.

``query_knn`` searches the same way for the k nearest, with the k-th best
distance so far as the radius that prunes subtrees and ends the climb; each
query's k best are kept in a small sorted buffer (its rows of the answer).
``query_neighbourhoods`` (a normal's neighbourhood: the nearest k within a
radius, but never fewer than the nearest m) prunes at the k-th best or, while
fewer than m lie within the radius, at the m-th: one search where a bounded
one and a second for the short rows would be two.
Both are one search routine (``_search``): the 1-NN query is its k = 1 case,
with the best so far kept in a register.

The kernels are C, compiled from Cython when regpipe is installed, so a first
run compiles nothing; they release the GIL and run on threads, by ranges of
queries (regpipe.kit.threads).
"""

from __future__ import annotations

import math

import attrs
import numpy as np

from regpipe.component import Component
from regpipe.errors import PluginError
from regpipe.hookspecs import hookimpl
from regpipe.kit.index_checks import check_hint, check_k, check_max_distance, check_points, check_target
from regpipe.kit.threads import run_ranges
from regpipe.kit.validators import at_least_one, thread_count

try:
    from regpipe.builtins.indexes import _warm_kdtree as kernels
except ImportError as exc:  # a source tree whose extension was never built: say so when the index is used
    kernels, _NOT_BUILT = None, (f"warm-kdtree: regpipe's compiled kernels are not built here ({exc}); build them "
                                 "with `pip install -e .` in regpipe's source folder")

TOP_LEVELS = 6  # levels split in turn before the subtrees below them are built on threads
PARALLEL_BUILD = 50_000  # points from which the subtrees are built on threads (below, a thread's start costs more)


def build_tree(points: np.ndarray, depth: int, workers: int):
    """A complete tree of the given depth; node k's children are 2k+1 and 2k+2.

    Node k at level d holds sorted rows [k' n >> d, (k'+1) n >> d) with k' its
    rank in the level, so leaves need no storage of their ranges.  The top
    levels are split in turn, then each of their subtrees is built whole by one
    thread.
    """
    n = len(points)
    order = np.arange(n, dtype=np.int64)
    sorted_points = np.array(points, dtype=np.float64, order="C")  # split in place into leaf order
    internal = (1 << depth) - 1
    boxes = np.empty((2 * internal + 1, 6))
    split_dim = np.zeros(max(internal, 1), np.int64)
    split_value = np.zeros(max(internal, 1))
    top = min(depth, TOP_LEVELS)
    if top > 0:
        kernels.split_levels(sorted_points, order, boxes, split_dim, split_value, depth, 0, top - 1, 0, 1)
    subtrees = 1 << top
    run_ranges(lambda first, last: kernels.split_levels(sorted_points, order, boxes, split_dim, split_value, depth,
                                                        top, depth, first, last),
               subtrees, workers=workers, grain=1 if n >= PARALLEL_BUILD else subtrees)
    leaf_of = np.empty(n, np.int64)  # by target row: the leaf holding it, where a search hinted with it starts
    kernels.leaves_of(order, depth, leaf_of)
    frames = np.empty((1 << depth, 18))
    run_ranges(lambda first, last: kernels.oriented_boxes(sorted_points, depth, frames, first, last), 1 << depth,
               workers=workers, grain=256)
    cells = kernels.cells(split_dim, split_value, depth)
    return order, leaf_of, boxes, cells, frames, split_dim, split_value, sorted_points


@attrs.frozen
class WarmKDTreeIndex:
    """kd-tree with tight node boxes (compiled, all cores); uses hints as starting bounds."""

    leafsize: int = attrs.field(default=16, validator=at_least_one, metadata={"doc": "points per leaf (at most)"})
    workers: int = attrs.field(default=-1, validator=thread_count,
                               metadata={"doc": "threads for the build and the queries (-1: all cores)"})

    def build(self, points: np.ndarray) -> BuiltWarmKDTree:
        if kernels is None:
            raise PluginError(_NOT_BUILT)
        points = check_target(points, "warm-kdtree build")
        depth = max(0, math.ceil(math.log2(len(points) / self.leafsize)))
        order, leaf_of, boxes, cells, frames, split_dim, split_value, sorted_points = build_tree(points, depth,
                                                                                                 self.workers)
        return BuiltWarmKDTree(self, len(points), kernels.SearchTree(
            sorted_points, order, leaf_of, boxes, cells, frames, split_dim, split_value, depth))


@attrs.frozen(eq=False)
class BuiltWarmKDTree:
    """A :class:`WarmKDTreeIndex` built on one target: the compiled search over the arrays :func:`build_tree` makes
    (the target rows in leaf order and their rows, each row's leaf, the nodes' boxes and cells, the leaves' oriented
    boxes, the split planes)."""

    index: WarmKDTreeIndex
    targets: int  # number of target points
    search: object = attrs.field(repr=False)  # the SearchTree, which holds the arrays

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        """Exact 1-NN of each point; a hint's leaf is where its search starts."""
        queries = check_points(points, "warm-kdtree query")
        bound = check_max_distance(max_distance)
        hint = check_hint(hint, len(queries), self.targets)  # a C-contiguous int64 array, or None
        hint = _NO_HINT if hint is None else hint
        distances = np.empty(len(queries))
        indices = np.empty(len(queries), dtype=np.int64)
        search = self.search.query
        run_ranges(lambda first, last: search(queries, bound, hint, distances, indices, first, last), len(queries),
                   workers=self.index.workers)
        return distances, indices

    def query_knn(self, points: np.ndarray, k: int, max_distance: float | None = None):
        """Exact k nearest neighbours of each point: M x k distances (ascending) and rows, inf / -1 past the bound."""
        return self._knn(points, k, max_distance, 0, "warm-kdtree query_knn")

    def query_neighbourhoods(self, points: np.ndarray, k: int, radius: float, least: int):
        """The nearest ``k`` of each point within ``radius``, and always its nearest ``least`` however far: M x k
        distances (ascending) and rows, inf / -1 for the rest; one search (regpipe.kit.surface's neighbourhoods)."""
        return self._knn(points, k, radius, least, "warm-kdtree query_neighbourhoods")

    def _knn(self, points: np.ndarray, k: int, max_distance: float | None, least: int, what: str):
        queries = check_points(points, what)
        k = check_k(k)
        bound = check_max_distance(max_distance)
        least = min(check_k(least), k) if least else 0
        distances = np.empty((len(queries), k))
        rows = np.empty((len(queries), k), dtype=np.int64)
        search = self.search.query_knn
        run_ranges(lambda first, last: search(queries, bound, distances, rows, first, last, least), len(queries),
                   workers=self.index.workers, grain=256)
        return distances, rows


def built_tree(points: np.ndarray):
    """A k-d tree of ``points`` for regpipe's own searches outside the pipeline's index (a source's spacing or
    normals): warm-kdtree's, or the kit's scipy one where these kernels are not built."""
    from regpipe.kit.kdtree import KDTreeIndex

    return (KDTreeIndex() if kernels is None else WarmKDTreeIndex()).build(points)


_NO_HINT = np.empty(0, dtype=np.int64)


@hookimpl
def regpipe_components():
    return [Component("index", "warm-kdtree", WarmKDTreeIndex)]
