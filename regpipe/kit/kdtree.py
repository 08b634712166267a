"""The reference exact index: scipy's cKDTree behind the NeighborIndex protocol.

It needs no compilation, so the kit's warm-up runs registrars on it and the
conformance checks compare other indexes with it; regpipe registers it as the
built-in ``kdtree`` (regpipe/builtins/indexes/kdtree.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import attrs
import numpy as np

from regpipe.kit.index_checks import check_hint, check_k, check_max_distance, check_points, check_target, mark_misses
from regpipe.kit.validators import at_least_one, thread_count

__all__ = ["KDTreeIndex", "BuiltKDTree"]


#: Answers (queries x k) from which a query runs on the index's ``workers``; below, on the calling thread.
PARALLEL_ANSWERS = 20_000

if TYPE_CHECKING:
    from scipy.spatial import cKDTree


@attrs.frozen
class KDTreeIndex:
    """scipy's cKDTree, queried on all cores (hints are not used)."""

    leafsize: int = attrs.field(default=16, validator=at_least_one, metadata={"doc": "points per leaf"})
    workers: int = attrs.field(default=-1, validator=thread_count, metadata={"doc": "query threads (-1: all cores)"})

    def build(self, points: np.ndarray) -> BuiltKDTree:
        points = check_target(points, "kdtree build")
        # balanced_tree=False builds by sliding midpoint: several times faster, same answers.
        from scipy.spatial import cKDTree  # here, not at import: scipy.spatial takes 0.3-0.5 s to import

        tree = cKDTree(points, leafsize=self.leafsize, balanced_tree=False, compact_nodes=False)
        return BuiltKDTree(self, len(points), tree)


@attrs.frozen(eq=False)
class BuiltKDTree:
    """A :class:`KDTreeIndex` built on one target: the cKDTree, queried with the index's ``workers``."""

    index: KDTreeIndex
    targets: int  # number of target points
    tree: cKDTree = attrs.field(repr=False)

    def _workers(self, answers: int) -> int:
        """The index's threads, or 1 for a small query: scipy starts new threads on every call (milliseconds)."""
        return self.index.workers if answers >= PARALLEL_ANSWERS else 1

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        """Exact 1-NN of each point; ``hint`` is checked and not used."""
        points = check_points(points, "kdtree query")
        bound = check_max_distance(max_distance)
        tree = self.tree
        check_hint(hint, len(points), tree.n)
        distances, indices = tree.query(points, k=1, distance_upper_bound=bound, workers=self._workers(len(points)))
        indices = indices.astype(np.int64, copy=False)
        indices[indices == tree.n] = -1
        return distances, indices

    def query_knn(self, points: np.ndarray, k: int, max_distance: float | None = None):
        """Exact k nearest neighbours of each point: M x k distances (ascending) and rows, inf / -1 past the bound."""
        points = check_points(points, "kdtree query_knn")
        k = check_k(k)
        bound = check_max_distance(max_distance)
        tree = self.tree
        m = len(points)
        if not m:
            return np.empty((0, k)), np.empty((0, k), dtype=np.int64)
        # a hair past the bound, then mark_misses: a target exactly at the bound counts, as in query
        upper = np.nextafter(bound, np.inf)
        distances, indices = tree.query(points, k=k, distance_upper_bound=upper, workers=self._workers(m * k))
        distances = np.ascontiguousarray(np.reshape(distances, (m, k)), dtype=np.float64)  # 1-D when k == 1
        indices = np.ascontiguousarray(np.reshape(indices, (m, k)), dtype=np.int64)
        indices[indices == tree.n] = -1  # missing: past the bound, or past the N-th neighbour
        distances[indices < 0] = np.inf
        return mark_misses(distances, indices, bound)
