"""Surface normals and local covariances from each point's neighbours (principal component analysis).

The neighbours come from any index's k-nearest-neighbour answer (an M x k
array of rows, -1 for none), so the search stays the pipeline's.  A point's
normal is the direction of least spread of its neighbourhood; its
covariance, regularised as generalised ICP does (Segal, Haehnel and Thrun
2009), is the plane through it: spread 1 along the surface, ``epsilon``
across it, so the normal alone fixes it (:func:`plane_covariances`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from regpipe.kit.threads import run_ranges

#: Fewest neighbours (the point itself included) that span a plane.
MIN_NEIGHBOURS = 3


@njit(cache=True, inline="always")
def _least_spread(a00, a01, a02, a11, a12, a22):
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3 x 3 matrix, in closed form (no allocation).

    Eigenvalues by the trigonometric method (Smith 1961) on the matrix scaled
    to unit trace; the eigenvector as the longest cross product of two rows of
    (A - lambda I), whose rows span the plane the eigenvector is normal to.
    Returns (0, 0, 0) for the zero matrix.
    """
    scale = a00 + a11 + a22
    if not scale > 0.0:
        return 0.0, 0.0, 0.0
    a00, a01, a02, a11, a12, a22 = a00 / scale, a01 / scale, a02 / scale, a11 / scale, a12 / scale, a22 / scale
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
    if p2 <= 1e-30:  # a multiple of the identity: every direction is as good
        return 0.0, 0.0, 1.0
    p = np.sqrt(p2)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02))
    r = min(1.0, max(-1.0, det / (2.0 * p2 * p)))
    smallest = q + 2.0 * p * np.cos(np.arccos(r) / 3.0 + 2.0 * np.pi / 3.0)
    r0 = (a00 - smallest, a01, a02)
    r1 = (a01, a11 - smallest, a12)
    r2 = (a02, a12, a22 - smallest)
    best, x, y, z = -1.0, 0.0, 0.0, 1.0
    for u, v in ((r0, r1), (r0, r2), (r1, r2)):
        cx, cy, cz = u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]
        size = cx * cx + cy * cy + cz * cz
        if size > best:
            best, x, y, z = size, cx, cy, cz
    if not best > 0.0:
        return 0.0, 0.0, 1.0
    norm = np.sqrt(best)
    return x / norm, y / norm, z / norm


@njit(nogil=True, cache=True)
def _pca(points, neighbours, normals, valid, first, last):
    for i in range(first, last):
        count = 0
        m0 = m1 = m2 = 0.0
        for j in range(neighbours.shape[1]):
            row = neighbours[i, j]
            if row >= 0:
                m0 += points[row, 0]
                m1 += points[row, 1]
                m2 += points[row, 2]
                count += 1
        if count < MIN_NEIGHBOURS:
            valid[i] = False
            normals[i, 0] = normals[i, 1] = normals[i, 2] = 0.0
            continue
        m0, m1, m2 = m0 / count, m1 / count, m2 / count
        s00 = s01 = s02 = s11 = s12 = s22 = 0.0
        for j in range(neighbours.shape[1]):
            row = neighbours[i, j]
            if row >= 0:
                d0, d1, d2 = points[row, 0] - m0, points[row, 1] - m1, points[row, 2] - m2
                s00 += d0 * d0
                s01 += d0 * d1
                s02 += d0 * d2
                s11 += d1 * d1
                s12 += d1 * d2
                s22 += d2 * d2
        x, y, z = _least_spread(s00, s01, s02, s11, s12, s22)
        normals[i, 0], normals[i, 1], normals[i, 2] = x, y, z
        valid[i] = x != 0.0 or y != 0.0 or z != 0.0


def pca_normals(points: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(normals M x 3, valid M) from M neighbourhoods (M x k rows of ``points``, -1: none); all cores.

    Row i of ``neighbours`` is usually point i's neighbours (M = N); a subset of the points' neighbourhoods gives
    those points' normals alone.  A normal is the direction of least spread of its neighbourhood: unit
    length, arbitrary sign (see :func:`orient_towards`).  A neighbourhood of fewer than 3 points, or all of
    them at one place, has none: a zero row, valid False.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    neighbours = np.ascontiguousarray(neighbours, dtype=np.int64)
    if neighbours.ndim != 2:
        raise ValueError(f"neighbours: expected rows of neighbour indices (M x k), got shape {neighbours.shape}")
    if neighbours.size and (neighbours.min() < -1 or neighbours.max() >= len(points)):
        raise ValueError(f"neighbours: rows must lie in [-1, {len(points)})")
    normals = np.empty((len(neighbours), 3))
    valid = np.empty(len(neighbours), dtype=np.bool_)
    run_ranges(lambda first, last: _pca(points, neighbours, normals, valid, first, last), len(neighbours), grain=4096)
    return normals, valid


def plane_covariances(normals: np.ndarray, epsilon: float = 1e-3) -> np.ndarray:
    """N x 3 x 3 plane covariances as generalised ICP regularises them: eigenvalues epsilon along n, 1 and 1 across."""
    if not 0 < epsilon <= 1:
        raise ValueError(f"epsilon must lie in (0, 1], got {epsilon!r}")
    normals = np.asarray(normals, dtype=np.float64)
    return np.eye(3) + (epsilon - 1.0) * normals[:, :, None] * normals[:, None, :]


def orient_towards(normals: np.ndarray, points: np.ndarray, viewpoint) -> np.ndarray:
    """Normals flipped where needed so each faces ``viewpoint`` (a scanner's origin, say): n . (v - p) >= 0."""
    normals = np.array(normals, dtype=np.float64)
    facing = np.einsum("ij,ij->i", normals, np.asarray(viewpoint, dtype=np.float64) - points)
    normals[facing < 0] *= -1.0
    return normals
