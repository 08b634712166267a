"""Closed-form least-squares rigid alignment of paired points (Kabsch / Umeyama without scale)."""

from __future__ import annotations

import numpy as np

from regpipe.kit import _steps  # C, built by pip install: the fit's 3 x 3 and the step's 6 x 6 arithmetic

#: Relative size of the second singular value of the cross-covariance below
#: which the pairs are treated as collinear (rotation about the line undetermined).
COLLINEAR_TOL = _steps.COLLINEAR_TOL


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


def fit_from_moments(
    source_mean: np.ndarray, target_mean: np.ndarray, covariance: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The same fit from the pairs' means and their cross-covariance ``sum (s_i - s_mean)(t_i - t_mean)^T``.

    (Any positive multiple of the covariance gives the same answer.)  Lets a
    registrar that accumulates these sums in one pass skip building the pairs.
    In C (an ICP iteration calls it once, and numpy's per-call overhead on
    3 x 3 matrices would cost more than the arithmetic); compiled kernels call
    the same function through regpipe/kit/_steps.pxd.
    """
    failure, rotation, translation = _steps.fit(
        np.ascontiguousarray(source_mean, dtype=np.float64), np.ascontiguousarray(target_mean, dtype=np.float64),
        np.ascontiguousarray(covariance, dtype=np.float64))
    if failure == COINCIDENT:
        raise DegenerateCorrespondences("all correspondences coincide")
    if failure == COLLINEAR:
        raise DegenerateCorrespondences("correspondences are collinear")
    return rotation, translation


#: What the fit reports: a fit, or why there is none.
FITTED, COINCIDENT, COLLINEAR = _steps.FIT_STATUS


def svd3(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, s, vt) of a 3 x 3 matrix, singular values descending, as numpy's ``svd``; by one-sided Jacobi.

    The columns of ``a V`` are rotated pairwise until they are orthogonal (Hestenes' method): their lengths are
    the singular values, to the relative precision LAPACK's are, and ``a`` = U S V^T (C, in plain loops: the fit
    runs once an ICP iteration and once a RANSAC sample). Where a singular value is 0 the matching column of ``u``
    completes an orthonormal basis.
    """
    return _steps.svd3(np.ascontiguousarray(a, dtype=np.float64))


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
