"""The coarse registrars' conformance checks (issue 27): regpipe's and the adapters' global stages keep them, and
a stage that only works from a start near the answer fails them."""

import numpy as np
import pytest

from regpipe import RegistrationResult, RigidTransform
from regpipe.testing import check_coarse_recovers_large_rotations, check_registrar_recovers_motion
from regpipe.testing import parametrize_with_checks


@parametrize_with_checks("coarse", ["fpfh-ransac", "fpfh-gnc"])
def test_builtin_coarse_stages(component, check):
    check(component)


@pytest.mark.slow  # the adapters' libraries
@pytest.mark.parametrize("spec, module", [("open3d-fpfh-ransac", "open3d"), ("kiss-matcher", "kiss_matcher")])
def test_adapters_coarse_stages_recover_large_rotations(spec, module):
    pytest.importorskip(module)
    check_coarse_recovers_large_rotations(spec)


class PrincipalAxes:
    """Aligns centroids and principal axes, each axis's sign taken as it comes: right for small turns only."""

    uses_index = False

    def register(self, source, target, initial, index):
        def frame(points):
            centred = points - points.mean(axis=0)
            _, vectors = np.linalg.eigh(centred.T @ centred)
            return vectors if np.linalg.det(vectors) > 0 else vectors * [1.0, 1.0, -1.0]

        a, b = frame(source.points), frame(target.points)
        signs = np.sign(np.diag(a.T @ b))  # the sign nearest the identity: the small-rotation guess
        signs[2] = signs[0] * signs[1]
        rotation = (b * signs) @ a.T
        translation = target.points.mean(axis=0) - rotation @ source.points.mean(axis=0)
        transform = RigidTransform.from_rotation_translation(rotation, translation)
        return RegistrationResult(transform, True, 1, 1.0, 0.0, "solved")


def test_a_stage_for_small_rotations_only_passes_the_registrar_check_and_fails_the_coarse_one():
    check_registrar_recovers_motion(PrincipalAxes(), max_rotation_error_deg=5.0)  # 10 degrees: fine
    with pytest.raises(AssertionError, match=r"^check_coarse_recovers_large_rotations: .* deg off a 1[27][05] deg "
                                             r"turn .* a coarse stage must not need a start near the answer"):
        check_coarse_recovers_large_rotations(PrincipalAxes())
