"""Errors of an estimated transform against ground truth.

The rotation error is the geodesic angle of ``T_est @ inv(T_gt)``.  The
translation error is how far the estimate puts the source's centroid from
where the truth puts it, ``|T_est(c) - T_gt(c)|``: unlike the translation part
of ``T_est @ inv(T_gt)``, it does not grow with the distance from the origin
(a 1e-9 degree error is harmless on data a million units from the origin, but
its lever arm would make the plain translation part look large).
"""

from __future__ import annotations

import attrs
import numpy as np

from regpipe.transform import RigidTransform


@attrs.frozen
class PoseError:
    rotation_deg: float
    translation: float
    translation_rel: float  # translation / reference length (target diagonal)


def pose_error(
    estimate: RigidTransform, truth: RigidTransform, reference_length: float, centre=(0.0, 0.0, 0.0)
) -> PoseError:
    rotation_deg = (estimate @ truth.inverse()).angle_deg
    centre = np.asarray(centre, dtype=np.float64)
    translation = float(np.linalg.norm(estimate.apply(centre) - truth.apply(centre)))
    relative = translation / reference_length if reference_length > 0 else float("inf")
    return PoseError(rotation_deg, translation, relative)
