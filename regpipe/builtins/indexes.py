"""Built-in nearest-neighbour indexes: kdtree (scipy) and brute (exact, chunked)."""

from __future__ import annotations

import attrs
import numpy as np
from scipy.spatial import cKDTree

from regpipe.component import Component
from regpipe.errors import InputError
from regpipe.hookspecs import hookimpl
from regpipe.builtins._validators import at_least_one, positive


def check_points(points: np.ndarray, what: str) -> np.ndarray:
    """Points as a C-contiguous N x 3 float64 array, or InputError."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"{what}: expected an N x 3 array, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise InputError(f"{what}: points must be finite")
    return points


def check_max_distance(max_distance: float | None) -> float:
    if max_distance is None:
        return np.inf
    if not max_distance > 0:  # also rejects NaN
        raise InputError(f"max_distance must be > 0 or None, got {max_distance!r}")
    return float(max_distance)


class _Unbuilt:
    def _require_built(self, tree) -> None:
        if tree is None:
            raise InputError(f"{type(self).__name__}: call build(points) before query()")


@attrs.define
class KDTreeIndex(_Unbuilt):
    """scipy's cKDTree, queried on all cores."""

    leafsize: int = attrs.field(default=16, validator=at_least_one, metadata={"doc": "points per leaf"})
    workers: int = attrs.field(default=-1, metadata={"doc": "query threads (-1: all cores)"})
    _tree: cKDTree | None = attrs.field(default=None, init=False, repr=False)

    def build(self, points: np.ndarray) -> KDTreeIndex:
        points = check_points(points, "kdtree build")
        if not len(points):
            raise InputError("kdtree build: the target has no points")
        # balanced_tree=False builds by sliding midpoint: several times faster, same answers.
        self._tree = cKDTree(points, leafsize=self.leafsize, balanced_tree=False, compact_nodes=False)
        return self

    def query(self, points: np.ndarray, max_distance: float | None = None):
        self._require_built(self._tree)
        points = check_points(points, "kdtree query")
        bound = check_max_distance(max_distance)
        distances, indices = self._tree.query(points, k=1, distance_upper_bound=bound, workers=self.workers)
        indices = indices.astype(np.int64, copy=False)
        indices[indices == self._tree.n] = -1
        return distances, indices


@attrs.define
class BruteForceIndex(_Unbuilt):
    """Exact search by comparing every query with every target point.

    Distances come from ``|q|^2 - 2 q.t + |t|^2`` on blocks sized to stay under
    ``memory_mib``, computed relative to the target's centroid so that clouds far
    from the origin keep their precision; the winner's distance is then
    recomputed directly.
    """

    memory_mib: float = attrs.field(
        default=256.0, validator=positive, metadata={"doc": "bound on the scratch memory of one block"}
    )
    _targets: np.ndarray | None = attrs.field(default=None, init=False, repr=False)
    _centre: np.ndarray | None = attrs.field(default=None, init=False, repr=False)
    _norms: np.ndarray | None = attrs.field(default=None, init=False, repr=False)

    def build(self, points: np.ndarray) -> BruteForceIndex:
        points = check_points(points, "brute build")
        if not len(points):
            raise InputError("brute build: the target has no points")
        self._centre = points.mean(axis=0)
        self._targets = points - self._centre
        self._norms = np.einsum("ij,ij->i", self._targets, self._targets)
        return self

    def query(self, points: np.ndarray, max_distance: float | None = None):
        self._require_built(self._targets)
        queries = check_points(points, "brute query") - self._centre
        bound = check_max_distance(max_distance)
        targets, norms = self._targets, self._norms
        # One block of q queries x t targets holds about 3 float64 matrices of q x t.
        cells = max(1, int(self.memory_mib * 2**20 / (3 * 8)))
        target_block = min(len(targets), cells)
        query_block = max(1, cells // target_block)
        best = np.full(len(queries), np.inf)
        best_index = np.zeros(len(queries), dtype=np.int64)
        for q0 in range(0, len(queries), query_block):
            q = queries[q0 : q0 + query_block]
            q_norms = np.einsum("ij,ij->i", q, q)
            rows = np.arange(len(q))
            for t0 in range(0, len(targets), target_block):
                squared = q @ targets[t0 : t0 + target_block].T
                squared *= -2.0
                squared += norms[t0 : t0 + target_block]
                winner = np.argmin(squared, axis=1)
                value = squared[rows, winner] + q_norms
                better = value < best[q0 : q0 + len(q)]
                best[q0 : q0 + len(q)][better] = value[better]
                best_index[q0 : q0 + len(q)][better] = winner[better] + t0
        distances = np.linalg.norm(queries - targets[best_index], axis=1)
        far = distances > bound
        distances[far] = np.inf
        best_index[far] = -1
        return distances, best_index


@hookimpl
def regpipe_components():
    return [
        Component("index", "kdtree", KDTreeIndex),
        Component("index", "brute", BruteForceIndex),
    ]
