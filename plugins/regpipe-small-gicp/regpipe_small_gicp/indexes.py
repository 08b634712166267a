"""small_gicp's KD-tree as a regpipe neighbour index."""

from __future__ import annotations

import attrs
import numpy as np
import small_gicp
from regpipe.kit import check_k, check_max_distance, check_points, check_target, mark_misses

from regpipe_small_gicp._threads import resolve, threads_field


@attrs.frozen
class SmallGICPKDTreeIndex:
    """small_gicp's KdTree (nanoflann-style), built and queried in parallel."""

    num_threads: int | None = threads_field()

    def build(self, points: np.ndarray) -> BuiltSmallGICPKDTree:
        points = check_target(points, "small-gicp-kdtree build")
        return BuiltSmallGICPKDTree(self, len(points), small_gicp.KdTree(points, resolve(self.num_threads)))


@attrs.frozen(eq=False)
class BuiltSmallGICPKDTree:
    """A :class:`SmallGICPKDTreeIndex` built on one target: small_gicp's KdTree over a copy of its points."""

    index: SmallGICPKDTreeIndex
    targets: int  # number of target points
    tree: small_gicp.KdTree = attrs.field(repr=False)

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        """Exact 1-NN; ``hint`` is accepted and ignored (small_gicp takes no starting guess)."""
        points = check_points(points, "small-gicp-kdtree query")
        bound = check_max_distance(max_distance)
        return nearest(self.tree, points, bound, resolve(self.index.num_threads))

    def query_knn(self, points: np.ndarray, k: int, max_distance: float | None = None):
        """Exact k nearest neighbours (``KdTree.batch_knn_search``): M x k distances (ascending) and rows,
        inf / -1 past the bound and past the N-th neighbour."""
        points = check_points(points, "small-gicp-kdtree query_knn")
        k = check_k(k)
        bound = check_max_distance(max_distance)
        if not len(points):
            return np.empty((0, k)), np.empty((0, k), dtype=np.int64)
        indices, squared = self.tree.batch_knn_search(points, k, resolve(self.index.num_threads))
        indices = np.ascontiguousarray(indices).view(np.int64).reshape(len(points), k).copy()  # "none": -1
        distances = np.sqrt(np.asarray(squared, dtype=np.float64).reshape(len(points), k))
        distances[indices < 0] = np.inf  # past the N-th neighbour
        return mark_misses(distances, indices, bound)


def nearest(tree: small_gicp.KdTree, points: np.ndarray, bound: float, threads: int):
    """(distances, indices) of each point's nearest neighbour; inf / -1 beyond ``bound``."""
    if not len(points):
        return np.empty(0), np.empty(0, dtype=np.int64)
    indices, squared = tree.batch_knn_search(points, 1, threads)
    indices = indices[:, 0].view(np.int64).copy()  # small_gicp marks "none" as uint64 max, that is -1
    distances = np.sqrt(squared[:, 0])
    distances[indices < 0] = np.inf  # no neighbour found
    return mark_misses(distances, indices, bound)
