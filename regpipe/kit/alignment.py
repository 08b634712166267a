"""Closed-form least-squares rigid alignment of paired points (Kabsch / Umeyama without scale)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from regpipe.kit import _steps  # C, built by pip install: the step's 6 x 6 arithmetic

#: Relative size of the second singular value of the cross-covariance below
#: which the pairs are treated as collinear (rotation about the line undetermined).
COLLINEAR_TOL = 1e-10


class DegenerateCorrespondences(Exception):
    """The pairs do not determine a rotation (all at one point, or on one line)."""


def best_fit_transform(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum w_i |R s_i + t - t_i|^2 over paired rows; R is a proper rotation.

    ``weights`` (default: all 1) are non-negative, one per pair; pairs of
    weight 0 do not count.  Coordinates are centred first, so clouds far from
    the origin lose no precision.  Raises DegenerateCorrespondences for fewer
    than 3 pairs (of weight > 0) or pairs that are all coincident or
    collinear.  Coplanar pairs are fine: the determinant fix picks the
    rotation, not the reflection.
    """
    source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
    if len(source) != len(target):
        raise ValueError(f"paired arrays differ in length: {len(source)} and {len(target)}")
    if weights is None:
        weights = np.ones(len(source))
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (len(source),) or not np.all(weights >= 0) or not np.isfinite(weights).all():
        raise ValueError(f"weights must be {len(source)} finite numbers >= 0")
    counted = int(np.count_nonzero(weights))
    if counted < 3:
        raise DegenerateCorrespondences(f"{counted} correspondences, at least 3 are needed")
    total = weights.sum()
    source_mean = weights @ source / total
    target_mean = weights @ target / total
    covariance = np.ascontiguousarray((source - source_mean).T @ ((target - target_mean) * weights[:, None]))
    return fit_from_moments(source_mean, target_mean, covariance)


@njit(cache=True)
def fit_from_moments(
    source_mean: np.ndarray, target_mean: np.ndarray, covariance: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The same fit from the pairs' means and their cross-covariance ``sum (s_i - s_mean)(t_i - t_mean)^T``.

    (Any positive multiple of the covariance gives the same answer.)  Lets a
    registrar that accumulates these sums in one pass skip building the pairs.
    Compiled: an ICP iteration calls it once, and numpy's per-call overhead on
    3 x 3 matrices would cost more than the arithmetic.
    """
    rotation, translation, failure = try_fit_from_moments(source_mean, target_mean, covariance)
    if failure == COINCIDENT:
        raise DegenerateCorrespondences("all correspondences coincide")
    if failure == COLLINEAR:
        raise DegenerateCorrespondences("correspondences are collinear")
    return rotation, translation


#: What :func:`try_fit_from_moments` reports: a fit, or why there is none.
FITTED, COINCIDENT, COLLINEAR = 0, 1, 2


@njit(cache=True)
def svd3(a):
    """(u, s, vt) of a 3 x 3 matrix, singular values descending, as numpy's ``svd``; by one-sided Jacobi.

    The columns of ``a V`` are rotated pairwise until they are orthogonal (Hestenes' method): their lengths are
    the singular values, to the relative precision LAPACK's are, and ``a`` = U S V^T. Written out (plain loops on
    3 x 3 arrays) so that compiling it takes a fraction of a second; numba's binding of LAPACK's takes seconds.
    Where a singular value is 0 the matching column of ``u`` completes an orthonormal basis.
    """
    largest = 0.0  # scaled to entries of at most 1: squares neither underflow nor overflow
    for r in range(3):
        for c in range(3):
            largest = max(largest, abs(a[r, c]))
    scale = largest if largest > 0.0 and math.isfinite(largest) else 1.0
    w = np.empty((3, 3))
    v = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            w[r, c] = a[r, c] / scale
            v[r, c] = 1.0 if r == c else 0.0
    for _ in range(60):
        rotated = False
        for pair in range(3):
            p = 0 if pair < 2 else 1
            q = 1 if pair == 0 else 2
            alpha = w[0, p] * w[0, p] + w[1, p] * w[1, p] + w[2, p] * w[2, p]
            beta = w[0, q] * w[0, q] + w[1, q] * w[1, q] + w[2, q] * w[2, q]
            gamma = w[0, p] * w[0, q] + w[1, p] * w[1, q] + w[2, p] * w[2, q]
            if gamma == 0.0 or abs(gamma) <= 1e-16 * math.sqrt(alpha * beta):
                continue
            rotated = True
            zeta = (beta - alpha) / (2.0 * gamma)
            t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
            cos = 1.0 / math.sqrt(1.0 + t * t)
            sin = cos * t
            for k in range(3):
                wp, wq = w[k, p], w[k, q]
                w[k, p], w[k, q] = cos * wp - sin * wq, sin * wp + cos * wq
                vp, vq = v[k, p], v[k, q]
                v[k, p], v[k, q] = cos * vp - sin * vq, sin * vp + cos * vq
        if not rotated:
            break
    norms = np.empty(3)
    for c in range(3):
        norms[c] = math.sqrt(w[0, c] * w[0, c] + w[1, c] * w[1, c] + w[2, c] * w[2, c])
    order = np.empty(3, np.int64)  # columns by descending length (three elements: insertion)
    for c in range(3):
        order[c] = c
    for i in range(1, 3):
        j = i
        while j > 0 and norms[order[j]] > norms[order[j - 1]]:
            order[j], order[j - 1] = order[j - 1], order[j]
            j -= 1
    u = np.zeros((3, 3))
    s = np.empty(3)
    vt = np.empty((3, 3))
    for i in range(3):
        c = order[i]
        s[i] = norms[c]
        for k in range(3):
            vt[i, k] = v[k, c]
    tiny = 1e-300 + 1e-15 * s[0]  # columns this short carry no direction: u's column is completed instead
    filled = 0
    for i in range(3):
        if s[i] > tiny:
            for k in range(3):
                u[k, i] = w[k, order[i]] / s[i]
            filled += 1
    for i in range(3):
        s[i] *= scale
    if filled == 0:
        u[0, 0] = 1.0
        filled = 1
    if filled == 1:  # any unit vector perpendicular to the first column: the axis least along it, made orthogonal
        axis = 0
        for k in range(1, 3):
            if abs(u[k, 0]) < abs(u[axis, 0]):
                axis = k
        e = np.zeros(3)
        e[axis] = 1.0
        dot = u[axis, 0]
        size = 0.0
        for k in range(3):
            e[k] -= dot * u[k, 0]
            size += e[k] * e[k]
        for k in range(3):
            u[k, 1] = e[k] / math.sqrt(size)
        filled = 2
    if filled == 2:  # the cross product of the first two columns
        u[0, 2] = u[1, 0] * u[2, 1] - u[2, 0] * u[1, 1]
        u[1, 2] = u[2, 0] * u[0, 1] - u[0, 0] * u[2, 1]
        u[2, 2] = u[0, 0] * u[1, 1] - u[1, 0] * u[0, 1]
    return u, s, vt


@njit(cache=True)
def try_fit_from_moments(source_mean, target_mean, covariance):
    """:func:`fit_from_moments` for compiled loops, which cannot catch exceptions: (R, t, FITTED / COINCIDENT /
    COLLINEAR); R, t are the identity and zero unless FITTED."""
    u, s, vt = svd3(covariance)
    rotation = np.zeros((3, 3))
    translation = np.zeros(3)
    for k in range(3):
        rotation[k, k] = 1.0
    if not (math.isfinite(s[0]) and s[0] > 0.0):
        return rotation, translation, COINCIDENT
    if s[1] <= COLLINEAR_TOL * s[0]:
        return rotation, translation, COLLINEAR
    for flip in range(2):  # R = V U^T; if that is the reflection, turn about the least determined axis instead
        for r in range(3):
            for c in range(3):
                rotation[r, c] = vt[0, r] * u[c, 0] + vt[1, r] * u[c, 1] + vt[2, r] * u[c, 2]
        det = (rotation[0, 0] * (rotation[1, 1] * rotation[2, 2] - rotation[1, 2] * rotation[2, 1])
               - rotation[0, 1] * (rotation[1, 0] * rotation[2, 2] - rotation[1, 2] * rotation[2, 0])
               + rotation[0, 2] * (rotation[1, 0] * rotation[2, 1] - rotation[1, 1] * rotation[2, 0]))
        if det >= 0 or flip == 1:
            break
        for k in range(3):
            vt[2, k] = -vt[2, k]
    for r in range(3):
        translation[r] = target_mean[r] - (rotation[r, 0] * source_mean[0] + rotation[r, 1] * source_mean[1]
                                           + rotation[r, 2] * source_mean[2])
    return rotation, translation, FITTED


#: Smallest eigenvalue of the point-to-plane normal equations, relative to the largest, below which the pairs do
#: not determine all six degrees of freedom (a plane slides within itself, a cylinder or a sphere turns about its
#: axis or centre).  The equations are compared with their rotation block scaled to the translation block's size
#: (:func:`balanced`), so the ratio does not depend on the cloud's units or extent: on the real pairs of
#: benchmarks/defaults_real.py it is 2.6e-3 or more at every iteration (a LiDAR street, scans of the Bunny,
#: an outdoor scan), on a sphere 5e-6 from the first and falling.
PLANE_CONDITION_TOL = 1e-5


def free_motion(direction: np.ndarray, centre: np.ndarray, length: float = 1.0) -> str:
    """In words, the motion a linearised step's null direction (rotation vector, translation about ``centre``) is.

    A turn of one radian moves the points by about ``length`` (their distance from ``centre``), so a direction is
    called a translation, a rotation or both (a screw) by which of rotation x length and translation dominates,
    10 to 1.
    """
    omega, v = direction[:3], direction[3:]
    turn, shift = float(np.linalg.norm(omega)), float(np.linalg.norm(v))
    reach = turn * length

    def axis(u: np.ndarray) -> str:
        u = u / np.linalg.norm(u)
        u = -u if u[np.argmax(np.abs(u))] < 0 else u
        return "(" + ", ".join(f"{c:.2f}" for c in u + 0.0) + ")"

    if shift > 10 * reach:
        return f"translation along {axis(v)}"
    through = centre + np.cross(omega, v) / turn ** 2  # the closest point of the axis to the centre
    where = "(" + ", ".join(f"{c:.3g}" for c in through + 0.0) + ")"
    if reach > 10 * shift or abs(np.dot(omega, v)) < 0.1 * turn * shift:
        return f"rotation about the axis {axis(omega)} through {where}"
    return f"a screw motion about {axis(omega)} through {where}"


def solve_linearised(
    a: np.ndarray, b: np.ndarray, centre: np.ndarray, constraints: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """R, t from the 6 x 6 normal equations ``a x = b`` of a step linearised about ``centre``.

    x = (rotation vector, translation) in coordinates centred on ``centre``; the
    rotation is made exact (Rodrigues) and the step written about the origin.
    Raises DegenerateCorrespondences when ``constraints`` (default ``a``: the
    normal equations of what the surfaces pin down) leaves a motion undetermined.
    """
    a, b = np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64)
    pinned = a if constraints is None else np.ascontiguousarray(constraints, dtype=np.float64)
    centre = np.ascontiguousarray(centre, dtype=np.float64)
    status, rotation, translation = _steps.linear_step(a, b, pinned, centre, PLANE_CONDITION_TOL)
    if status == _steps.STEP_NO_EXTENT:
        raise DegenerateCorrespondences("all correspondences coincide")
    if status == _steps.STEP_FREE_MOTION:
        scaled, scale = balanced(pinned)  # the free direction in balanced units, then back in the points' own
        free = free_motion(scale * np.linalg.eigh(scaled)[1][:, 0], centre, 1.0 / scale[0])
        raise DegenerateCorrespondences(f"the correspondences leave {free} free (the shared surface is a plane, "
                                        "sphere or cylinder there)")
    if status == _steps.STEP_SINGULAR:  # pinned down, yet ``a`` itself singular (gicp's constraints differ from a)
        np.linalg.solve(a, b)  # raises LinAlgError, as any singular system does
    return rotation, translation


def balanced(system: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(D A D, D) for the 6 x 6 ``system`` A of a (rotation, translation) step: D scales the rotation rows and
    columns by sqrt(trace of the translation block / trace of the rotation block), so that both blocks weigh alike
    whatever the units and extent of the points (a rotation's terms grow with the squared distance from the
    centre, a translation's do not)."""
    scale = np.ones(6)
    scale[:3] = _steps.balance(np.ascontiguousarray(system, dtype=np.float64))
    return system * scale[:, None] * scale[None, :], scale
