"""Open3D's KDTreeFlann as a regpipe neighbour index."""

from __future__ import annotations

import attrs
import numpy as np
from regpipe.kit import check_k, check_max_distance, check_points, check_target, mark_misses

from regpipe_open3d._library import o3d


@attrs.frozen
class Open3DKDTreeIndex:
    """Open3D's KDTreeFlann (a FLANN KD-tree), searched one query point at a time.

    KDTreeFlann has no batch query in Python, so each query point costs one
    call into Open3D; the per-call overhead is part of what this index measures.
    """

    def build(self, points: np.ndarray) -> BuiltOpen3DKDTree:
        points = check_target(points, "open3d-kdtree build")
        cloud = o3d().geometry.PointCloud(o3d().utility.Vector3dVector(np.array(points)))  # the bindings want a writeable copy
        return BuiltOpen3DKDTree(self, len(points), o3d().geometry.KDTreeFlann(cloud))


@attrs.frozen(eq=False)
class BuiltOpen3DKDTree:
    """An :class:`Open3DKDTreeIndex` built on one target: Open3D's KDTreeFlann over a copy of its points."""

    index: Open3DKDTreeIndex
    targets: int  # number of target points
    tree: object = attrs.field(repr=False)  # open3d.geometry.KDTreeFlann

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        """Exact 1-NN; ``hint`` is accepted and ignored (FLANN takes no starting guess)."""
        points = check_points(points, "open3d-kdtree query")
        bound = check_max_distance(max_distance)
        search = self.tree.search_knn_vector_3d
        indices = np.empty(len(points), dtype=np.int64)
        squared = np.empty(len(points), dtype=np.float64)
        for row, point in enumerate(points):
            _, index, distance = search(point, 1)
            indices[row], squared[row] = index[0], distance[0]
        return mark_misses(np.sqrt(squared), indices, bound)

    def query_knn(self, points: np.ndarray, k: int, max_distance: float | None = None):
        """Exact k nearest neighbours, one ``search_knn_vector_3d(point, k)`` per point: M x k distances (ascending)
        and rows, inf / -1 past the bound and past the N-th neighbour."""
        points = check_points(points, "open3d-kdtree query_knn")
        k = check_k(k)
        bound = check_max_distance(max_distance)
        search = self.tree.search_knn_vector_3d
        indices = np.full((len(points), k), -1, dtype=np.int64)
        squared = np.full((len(points), k), np.inf)
        for row, point in enumerate(points):
            found, index, distance = search(point, k)  # at most min(k, N), nearest first
            indices[row, :found] = np.asarray(index)[:found]
            squared[row, :found] = np.asarray(distance)[:found]
        return mark_misses(np.sqrt(squared), indices, bound)
