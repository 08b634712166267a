"""regpipe.metrics on published poses."""

import numpy as np

import regpipe
from regpipe import RigidTransform


def test_rotation_error_of_two_published_poses_each_within_tolerance():
    """Each block passes the 1e-6 orthonormality check; their product would not, and is not re-checked."""
    nudge = 4e-7 * np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    a, b = np.eye(4), np.eye(4)
    a[:3, :3] += nudge
    b[:3, :3] -= nudge
    error = regpipe.metrics.rotation_error_deg(RigidTransform(a), RigidTransform(b))
    assert 0.0 <= error < 1e-3
