"""Errors of an estimated transform against ground truth.

The rotation error is the geodesic angle of ``T_est @ inv(T_gt)``.  The
translation error is how far the estimate puts the source's centroid from
where the truth puts it, ``|T_est(c) - T_gt(c)|``: unlike the translation part
of ``T_est @ inv(T_gt)``, it does not grow with the distance from the origin
(a 1e-9 degree error is harmless on data a million units from the origin, but
its lever arm would make the plain translation part look large).

A run *succeeds* when both errors of its final estimate are below thresholds:
by default :data:`SUCCESS_ROTATION_DEG` and :data:`SUCCESS_TRANSLATION_REL`
(``bench.success``'s defaults, and ``regpipe run``'s ``--success-*``).
"""

from __future__ import annotations

import math

import attrs
import numpy as np

from regpipe.cloud import MAX_COORDINATE
from regpipe.errors import InputError
from regpipe.transform import RigidTransform


#: Default success thresholds: a rotation error below 1 degree and a translation error below 1% of the target's
#: diagonal (the defaults of ``bench.success`` and of ``regpipe run --success-rotation-deg/--success-translation-rel``).
SUCCESS_ROTATION_DEG = 1.0
SUCCESS_TRANSLATION_REL = 0.01


def rotation_error_deg(estimate: RigidTransform, truth: RigidTransform) -> float:
    """The geodesic angle of ``estimate @ inv(truth)`` in degrees, in [0, 180].

    From the rotation blocks alone: composing the translations could overflow for a wild estimate.  With the
    start as ``estimate`` (the identity when none is given), this is a problem's start angle: how far the
    registrar has to turn.  The product is not re-checked as a rotation: two blocks each orthonormal to 1e-6
    (published poses are kept so) multiply to one that may be off by a little more.
    """
    from scipy.spatial.transform import Rotation  # here: scipy.spatial takes a third of a second to import

    return float(Rotation.from_matrix(estimate.rotation @ truth.rotation.T).magnitude() * 180.0 / np.pi)


def _positive(instance, attribute, value) -> None:
    if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"recall.{attribute.name} must be a finite number > 0, got {value!r}")


@attrs.frozen
class RecallCriterion:
    """When a benchmark counts a pair as registered (its *registration recall* is the fraction that are).

    Unlike the relative success thresholds, these are the published ones, in the data's units (metres for
    3DMatch, KITTI and ETH): the final rotation error below ``rotation_deg`` and the translation error below
    ``translation``; with ``rmse`` (3DMatch), also the ground-truth correspondence RMSE below it, where the
    problem gives the information matrix it needs (gt.info).
    """

    rotation_deg: float = attrs.field(validator=_positive)
    translation: float = attrs.field(validator=_positive)
    rmse: float | None = attrs.field(default=None, validator=_positive)

    def met(self, error: PoseError | None, rmse: float | None = None) -> bool | None:
        """Whether ``error`` (and ``rmse``, when the criterion has one and it was measured) meets the criterion;
        None without ground truth."""
        if error is None:
            return None
        met = error.rotation_deg < self.rotation_deg and error.translation < self.translation
        if self.rmse is not None and rmse is not None:
            met = met and rmse < self.rmse
        return bool(met)


def correspondence_rmse(estimate: RigidTransform, truth: RigidTransform, information) -> float:
    """The 3DMatch RMSE: the ground-truth correspondences' RMS distance under ``estimate``, from a 6 x 6 information
    matrix (gt.info) rather than the points.

    This is the registration error of Choi, Zhou and Koltun, "Robust Reconstruction of Indoor Scenes" (CVPR 2015;
    the Redwood indoor benchmark), which 3DMatch (Zeng et al., CVPR 2017) kept: its registration recall counts a pair
    when this RMSE is below 0.2 m.  With the relative motion ``D = inv(truth) @ estimate`` (the estimate's error in
    the source's frame), translation ``t`` and unit quaternion ``(w, v)``, ``w >= 0``, and
    ``xi = (t_x, t_y, t_z, v_x, v_y, v_z)``::

        rmse = sqrt(xi^T  information  xi / information[0, 0])

    ``information`` is ``sum over the K correspondences p of J_p^T J_p`` with J_p the 3 x 6 derivative of p's
    displacement with respect to xi; its translation block is ``K I``, so ``information[0, 0] = K``.  A point p moves
    by ``t + w_rot x p`` and the rotation vector is ``2 v`` to first order, so ``J_p = [I | -2 [p]x]`` and the
    formula is the RMS of the displacements to first order (exactly so for a pure translation, and for a rotation
    about the origin: ``2 |v x p|`` is the chord ``|R p - p|``).  It is the benchmark's evaluation as published, so
    recall compares with published figures; the published gt.info files appear to be built from the target
    fragment's points with ``[I | -[p]x]`` (rotation in radians), on which the formula is that benchmark's
    convention rather than an exact RMS.  A non-finite result (an estimate near the float limit) is ``inf``.
    """
    information = np.asarray(information, dtype=np.float64)
    if information.shape != (6, 6) or not np.isfinite(information).all():
        raise InputError(f"information matrix: expected 6 x 6 finite numbers, got shape {information.shape}")
    count = float(information[0, 0])
    if not count > 0:
        raise InputError(f"information matrix: its [0, 0] entry (the number of correspondences) must be > 0, "
                         f"got {count:g}")
    from scipy.spatial.transform import Rotation

    with np.errstate(all="ignore"):  # a wild estimate: inf, never a warning
        rotation = truth.rotation.T @ estimate.rotation
        translation = truth.rotation.T @ (estimate.translation - truth.translation)
        if not np.isfinite(translation).all():
            return math.inf
        x, y, z, w = Rotation.from_matrix(rotation).as_quat()
        xi = np.concatenate([translation, np.array([x, y, z]) * (1.0 if w >= 0 else -1.0)])
        squared = float(xi @ information @ xi) / count
    if not math.isfinite(squared):
        return math.inf
    return math.sqrt(max(squared, 0.0))  # a rounded (float32) matrix may dip a hair below 0


@attrs.frozen
class PoseError:
    rotation_deg: float
    translation: float
    translation_rel: float  # translation / reference length (target diagonal); inf when that length is 0


def pose_error(
    estimate: RigidTransform, truth: RigidTransform, reference_length: float, centre=(0.0, 0.0, 0.0)
) -> PoseError:
    centre = np.asarray(centre, dtype=np.float64)
    expected = _truth_position(truth, centre)
    rotation_deg = rotation_error_deg(estimate, truth)
    with np.errstate(over="ignore", invalid="ignore"):  # an estimate near the float limit: inf, never a warning
        offset = (estimate.apply(centre) - expected).tolist()
    translation = math.hypot(*offset)  # no overflow in squaring, unlike the norm of the vector
    relative = translation / reference_length if reference_length > 0 else math.inf
    return PoseError(rotation_deg, translation, relative)


def _truth_position(truth: RigidTransform, centre: np.ndarray) -> np.ndarray:
    """Where ``truth`` puts ``centre``, refusing a truth that puts it where no target can lie.

    Clouds stay within +-MAX_COORDINATE, so such a truth maps the source onto no
    target at all: it is the wrong file (or in other units), and errors against
    it would overflow.
    """
    expected = truth.apply(centre)
    reach = float(np.abs(expected).max())
    if not reach <= MAX_COORDINATE:
        raise InputError(
            f"ground truth: moves the source centroid to {reach:.3g} from the origin, beyond the "
            f"+-{MAX_COORDINATE:g} where clouds lie; it cannot map this source onto a target (wrong file or units?)"
        )
    return expected


#: Overlap counts a source point as seen when it lies within this many point spacings of the target.
OVERLAP_SPACINGS = 3.0
_OVERLAP_SAMPLE = 20_000  # points used for the spacing and the fraction: +-0.4% at worst, whatever the size


def point_spacing(points: np.ndarray) -> float:
    """Median distance from a point to its nearest other point (over at most 20,000 evenly strided points)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    return _spacing(cKDTree(points), points)


def _spacing(tree, points: np.ndarray) -> float:
    if len(points) < 2:
        return 0.0
    distances, _ = tree.query(points[:: max(1, len(points) // _OVERLAP_SAMPLE)], k=2)
    return float(np.median(distances[:, 1]))


def overlap(source: np.ndarray, target: np.ndarray, truth: RigidTransform, spacings: float = OVERLAP_SPACINGS) -> float:
    """The fraction of ``source`` points that ``truth`` puts within ``spacings`` point spacings of ``target``.

    How much of the source the target sees: 1 for a copy, about 0.3 for two range scans 90 degrees apart.
    """
    from scipy.spatial import cKDTree

    source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
    if len(source) == 0 or len(target) == 0:
        return 0.0
    sample = source[:: max(1, len(source) // _OVERLAP_SAMPLE)]
    tree = cKDTree(target)  # one tree for the spacing and the search
    reach = spacings * _spacing(tree, target)
    distances, _ = tree.query(truth.apply(sample), distance_upper_bound=reach)
    return float(np.isfinite(distances).mean()) if reach > 0 else float((distances == 0).mean())
