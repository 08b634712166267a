"""Built-in nearest-neighbour indexes: kdtree (scipy) and brute (exact, numba)."""

from __future__ import annotations

import attrs
import numpy as np
from scipy.spatial import cKDTree

from regpipe.builtins._index_checks import Unbuilt, check_hint, check_max_distance, check_points, check_target
from regpipe.builtins._validators import at_least_one, thread_count
from regpipe.builtins.brute import BruteForceIndex
from regpipe.component import Component
from regpipe.hookspecs import hookimpl

__all__ = ["KDTreeIndex", "BruteForceIndex", "check_points", "check_max_distance", "check_hint"]


@attrs.define
class KDTreeIndex(Unbuilt):
    """scipy's cKDTree, queried on all cores (hints are not used)."""

    leafsize: int = attrs.field(default=16, validator=at_least_one, metadata={"doc": "points per leaf"})
    workers: int = attrs.field(default=-1, validator=thread_count, metadata={"doc": "query threads (-1: all cores)"})
    _tree: cKDTree | None = attrs.field(default=None, init=False, repr=False)

    def build(self, points: np.ndarray) -> KDTreeIndex:
        points = check_target(points, "kdtree build")
        # balanced_tree=False builds by sliding midpoint: several times faster, same answers.
        self._tree = cKDTree(points, leafsize=self.leafsize, balanced_tree=False, compact_nodes=False)
        return self

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        self._require_built(self._tree)
        points = check_points(points, "kdtree query")
        bound = check_max_distance(max_distance)
        check_hint(hint, len(points), self._tree.n)
        distances, indices = self._tree.query(points, k=1, distance_upper_bound=bound, workers=self.workers)
        indices = indices.astype(np.int64, copy=False)
        indices[indices == self._tree.n] = -1
        return distances, indices


@hookimpl
def regpipe_components():
    return [
        Component("index", "kdtree", KDTreeIndex),
        Component("index", "brute", BruteForceIndex),
    ]
