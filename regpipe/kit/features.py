"""Fast Point Feature Histograms (FPFH; Rusu, Blodow & Beetz 2009): a local shape descriptor per point.

For a point p with normal n and a neighbour q with normal m, the Darboux
frame u = n, v = u x (q - p)/|q - p|, w = u x v gives three angles (the
pair is ordered so that u is the normal making the smaller angle with the
line between them): alpha = v . m, phi = u . (q - p)/|q - p| and
theta = atan2(w . m, u . m).  A point's SPFH bins each angle of its pairs
into 11 bins (33 in all, each histogram summing to 100); its FPFH adds its
neighbours' SPFHs weighted by the inverse squared distance, each histogram
renormalised to 100, to its own SPFH.  These conventions match Open3D's
``compute_fpfh_feature``, which the tests use as the reference.

The neighbours come from any index's ``query_knn`` (a radius as
``max_distance``, a cap on their number as ``k``), so the search stays the
pipeline's.  All cores; the normals must be oriented consistently for the
angles to mean the same on both clouds (regpipe.kit.normals.orient_towards).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from regpipe.kit.threads import run_ranges

BINS = 11
#: Length of one FPFH: three histograms of 11 bins.
FPFH_LENGTH = 3 * BINS


@njit(cache=True, inline="always")
def _bin(value: float, low: float, span: float) -> int:
    b = int(np.floor(BINS * (value - low) / span))
    return min(max(b, 0), BINS - 1)


@njit(cache=True, inline="always")
def _pair(p, n, q, m):
    """(theta, alpha, phi) of one ordered pair, or valid False for coincident points or a degenerate frame."""
    d0, d1, d2 = q[0] - p[0], q[1] - p[1], q[2] - p[2]
    length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if length == 0.0:
        return 0.0, 0.0, 0.0, False
    # dot products before normalising, as the reference does: a tie (equal normals) is then broken the same way
    a = (n[0] * d0 + n[1] * d1 + n[2] * d2) / length
    b = (m[0] * d0 + m[1] * d1 + m[2] * d2) / length
    u0, u1, u2 = n[0], n[1], n[2]
    t0, t1, t2 = m[0], m[1], m[2]
    phi = a
    if np.arccos(min(1.0, abs(a))) > np.arccos(min(1.0, abs(b))):  # the other normal is closer to the line
        u0, u1, u2, t0, t1, t2 = m[0], m[1], m[2], n[0], n[1], n[2]
        d0, d1, d2 = -d0, -d1, -d2
        phi = -b
    v0, v1, v2 = d1 * u2 - d2 * u1, d2 * u0 - d0 * u2, d0 * u1 - d1 * u0  # (q - p) x u, unnormalised
    size = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if size == 0.0:
        return 0.0, 0.0, 0.0, False
    v0, v1, v2 = v0 / size, v1 / size, v2 / size
    w0, w1, w2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
    alpha = v0 * t0 + v1 * t1 + v2 * t2
    theta = np.arctan2(w0 * t0 + w1 * t1 + w2 * t2, u0 * t0 + u1 * t1 + u2 * t2)
    return theta, alpha, phi, True


@njit(nogil=True, cache=True)
def _spfh(points, normals, rows, out, first, last):
    for i in range(first, last):
        others = 0
        for j in range(rows.shape[1]):
            if rows[i, j] >= 0 and rows[i, j] != i:
                others += 1
        if others == 0:
            continue
        step = 100.0 / others
        for j in range(rows.shape[1]):
            k = rows[i, j]
            if k < 0 or k == i:
                continue
            theta, alpha, phi, valid = _pair(points[i], normals[i], points[k], normals[k])
            if not valid:
                theta, alpha, phi = 0.0, 0.0, 0.0  # counted, as in the reference, in the middle bins
            out[i, _bin(theta, -np.pi, 2.0 * np.pi)] += step
            out[i, BINS + _bin(alpha, -1.0, 2.0)] += step
            out[i, 2 * BINS + _bin(phi, -1.0, 2.0)] += step


@njit(nogil=True, cache=True)
def _fpfh(spfh, rows, squared, out, first, last):
    for i in range(first, last):
        sums = np.zeros(3)
        acc = np.zeros(FPFH_LENGTH)
        for j in range(rows.shape[1]):
            k = rows[i, j]
            if k < 0 or k == i or squared[i, j] == 0.0:
                continue
            for b in range(FPFH_LENGTH):
                value = spfh[k, b] / squared[i, j]
                acc[b] += value
                sums[b // BINS] += value
        for b in range(FPFH_LENGTH):
            scale = 100.0 / sums[b // BINS] if sums[b // BINS] != 0.0 else 0.0
            out[i, b] = acc[b] * scale + spfh[i, b]


def fpfh(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """N x 33 FPFH features from each point's neighbours (``query_knn``'s rows and distances; -1 / inf: none).

    A point's own row among its neighbours is skipped, so querying the cloud
    on itself is fine.  A point without neighbours gets a zero feature.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    distances = np.asarray(distances, dtype=np.float64)
    if points.shape != normals.shape or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points and normals must both be N x 3, got {points.shape} and {normals.shape}")
    if rows.shape != distances.shape or rows.ndim != 2 or len(rows) != len(points):
        raise ValueError(f"rows and distances must both be {len(points)} x k, got {rows.shape} and {distances.shape}")
    if rows.size and (rows.min() < -1 or rows.max() >= len(points)):
        raise ValueError(f"rows must lie in [-1, {len(points)})")
    squared = np.where(rows >= 0, distances * distances, 0.0)
    spfh = np.zeros((len(points), FPFH_LENGTH))
    run_ranges(lambda first, last: _spfh(points, normals, rows, spfh, first, last), len(points), grain=512)
    out = np.zeros((len(points), FPFH_LENGTH))
    squared = np.ascontiguousarray(squared)
    run_ranges(lambda first, last: _fpfh(spfh, rows, squared, out, first, last), len(points), grain=1024)
    return out
