"""Open3D's KDTreeFlann as a regpipe neighbour index."""

from __future__ import annotations

import attrs
import numpy as np
from regpipe import InputError
from regpipe.builtins.indexes import check_max_distance, check_points

from regpipe_open3d._library import o3d


@attrs.define
class Open3DKDTreeIndex:
    """Open3D's KDTreeFlann (a FLANN KD-tree), searched one query point at a time.

    KDTreeFlann has no batch query in Python, so each query point costs one
    call into Open3D; the per-call overhead is part of what this index measures.
    """

    _tree: object = attrs.field(default=None, init=False, repr=False)

    def build(self, points: np.ndarray) -> Open3DKDTreeIndex:
        points = check_points(points, "open3d-kdtree build")
        if not len(points):
            raise InputError("open3d-kdtree build: the target has no points")
        cloud = o3d().geometry.PointCloud(o3d().utility.Vector3dVector(np.array(points)))  # the bindings want a writeable copy
        self._tree = o3d().geometry.KDTreeFlann(cloud)
        return self

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        """Exact 1-NN; ``hint`` is accepted and ignored (FLANN takes no starting guess)."""
        if self._tree is None:
            raise InputError("open3d-kdtree: call build(points) before query()")
        points = check_points(points, "open3d-kdtree query")
        bound = check_max_distance(max_distance)
        search = self._tree.search_knn_vector_3d
        indices = np.empty(len(points), dtype=np.int64)
        squared = np.empty(len(points), dtype=np.float64)
        for row, point in enumerate(points):
            _, index, distance = search(point, 1)
            indices[row], squared[row] = index[0], distance[0]
        distances = np.sqrt(squared)
        far = distances > bound
        distances[far] = np.inf
        indices[far] = -1
        return distances, indices
