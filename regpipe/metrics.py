"""Errors of an estimated transform against ground truth.

Both errors come from the residual motion ``D = T_est @ inv(T_gt)``, the motion
still left after undoing the true one (libpointmatcher's evaluation protocol):
the rotation error is D's geodesic angle, the translation error the length of
D's translation.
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


def pose_error(estimate: RigidTransform, truth: RigidTransform, reference_length: float) -> PoseError:
    residual = estimate @ truth.inverse()
    # arccos of the trace loses precision near 0; the rotation vector does not.
    rotation_deg = residual.angle_deg
    translation = float(np.linalg.norm(residual.translation))
    relative = translation / reference_length if reference_length > 0 else float("inf")
    return PoseError(rotation_deg, translation, relative)
