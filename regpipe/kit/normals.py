"""Surface normals and local covariances from each point's neighbours (principal component analysis).

The neighbours come from any index's k-nearest-neighbour answer (an M x k
array of rows, -1 for none), so the search stays the pipeline's.  A point's
normal is the direction of least spread of its neighbourhood; its
covariance, regularised as generalised ICP does (Segal, Haehnel and Thrun
2009), is the plane through it: spread 1 along the surface, ``epsilon``
across it.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

#: Fewest neighbours (the point itself included) that span a plane.
MIN_NEIGHBOURS = 3


@njit(parallel=True, cache=True)
def _pca(points, neighbours, epsilon, normals, covariances, valid):
    for i in prange(neighbours.shape[0]):
        count = 0
        mean = np.zeros(3)
        for j in range(neighbours.shape[1]):
            row = neighbours[i, j]
            if row >= 0:
                mean += points[row]
                count += 1
        if count < 3:
            valid[i] = False
            normals[i] = 0.0
            covariances[i] = 0.0
            continue
        mean /= count
        spread = np.zeros((3, 3))
        for j in range(neighbours.shape[1]):
            row = neighbours[i, j]
            if row >= 0:
                d = points[row] - mean
                spread += np.outer(d, d)
        _, vectors = np.linalg.eigh(spread / count)  # ascending: column 0 is the least spread
        normals[i] = vectors[:, 0]
        scales = np.array([epsilon, 1.0, 1.0])
        covariances[i] = (vectors * scales) @ vectors.T
        valid[i] = True


def pca_normals(
    points: np.ndarray, neighbours: np.ndarray, epsilon: float = 1e-3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(normals N x 3, plane covariances N x 3 x 3, valid N) from each point's neighbour rows (N x k, -1: none).

    Normals are unit length with an arbitrary sign (see :func:`orient_towards`).
    A point with fewer than 3 neighbours has no normal: zero rows, valid False.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    neighbours = np.ascontiguousarray(neighbours, dtype=np.int64)
    if neighbours.ndim != 2 or len(neighbours) != len(points):
        raise ValueError(f"neighbours: expected {len(points)} rows of neighbour indices, got shape {neighbours.shape}")
    if neighbours.size and (neighbours.min() < -1 or neighbours.max() >= len(points)):
        raise ValueError(f"neighbours: rows must lie in [-1, {len(points)})")
    if not 0 < epsilon <= 1:
        raise ValueError(f"epsilon must lie in (0, 1], got {epsilon!r}")
    normals = np.empty((len(points), 3))
    covariances = np.empty((len(points), 3, 3))
    valid = np.empty(len(points), dtype=np.bool_)
    _pca(points, neighbours, float(epsilon), normals, covariances, valid)
    return normals, covariances, valid


def orient_towards(normals: np.ndarray, points: np.ndarray, viewpoint) -> np.ndarray:
    """Normals flipped where needed so each faces ``viewpoint`` (a scanner's origin, say): n . (v - p) >= 0."""
    normals = np.array(normals, dtype=np.float64)
    facing = np.einsum("ij,ij->i", normals, np.asarray(viewpoint, dtype=np.float64) - points)
    normals[facing < 0] *= -1.0
    return normals
