"""small_gicp's KD-tree as a regpipe neighbour index."""

from __future__ import annotations

import attrs
import numpy as np
import small_gicp
from regpipe import InputError
from regpipe.builtins.indexes import check_max_distance, check_points

from regpipe_small_gicp._threads import resolve, threads_field


@attrs.define
class SmallGICPKDTreeIndex:
    """small_gicp's KdTree (nanoflann-style), built and queried in parallel."""

    num_threads: int | None = threads_field()
    _tree: small_gicp.KdTree | None = attrs.field(default=None, init=False, repr=False)

    def build(self, points: np.ndarray) -> SmallGICPKDTreeIndex:
        points = check_points(points, "small-gicp-kdtree build")
        if not len(points):
            raise InputError("small-gicp-kdtree build: the target has no points")
        self._tree = small_gicp.KdTree(points, resolve(self.num_threads))
        return self

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        """Exact 1-NN; ``hint`` is accepted and ignored (small_gicp takes no starting guess)."""
        if self._tree is None:
            raise InputError("small-gicp-kdtree: call build(points) before query()")
        points = check_points(points, "small-gicp-kdtree query")
        bound = check_max_distance(max_distance)
        return nearest(self._tree, points, bound, resolve(self.num_threads))


def nearest(tree: small_gicp.KdTree, points: np.ndarray, bound: float, threads: int):
    """(distances, indices) of each point's nearest neighbour; inf / -1 beyond ``bound``."""
    if not len(points):
        return np.empty(0), np.empty(0, dtype=np.int64)
    indices, squared = tree.batch_knn_search(points, 1, threads)
    indices = indices[:, 0].view(np.int64).copy()  # small_gicp marks "none" as uint64 max, that is -1
    distances = np.sqrt(squared[:, 0])
    far = (indices < 0) | (distances > bound)
    distances[far] = np.inf
    indices[far] = -1
    return distances, indices
