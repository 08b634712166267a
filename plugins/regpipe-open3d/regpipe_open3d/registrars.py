"""Open3D's ICP variants as regpipe registrars: point-to-point, point-to-plane and generalized ICP.

They call Open3D's ``pipelines.registration`` API with the same stopping rule
as regpipe's icp (relative change of fitness and rmse, or ``max_iterations``).
That API returns only the final estimate: how many iterations ran, why it
stopped and its history are not reported, so ``iterations`` is None and
``stop_reason`` is ``not-reported`` (or ``too-few-correspondences`` when fewer
than 3 pairs were within ``max_correspondence_distance``).
"""

from __future__ import annotations

import math

import attrs
import numpy as np
from regpipe import PointCloud, RegistrationResult, RigidTransform
from regpipe.kit import at_least_one, non_negative, positive

from regpipe_open3d._clouds import to_open3d
from regpipe_open3d._library import o3d

#: Open3D takes the iteration count as a C int: larger values would overflow in the binding, not fail cleanly.
C_INT_MAX = 2**31 - 1

NOTES = (
    "Open3D's registration API reports only the final estimate: the iteration count, whether it stopped on "
    "its relative-change test or at max_iterations, and the per-iteration history are not available."
)


@attrs.frozen
class _Open3DICP:
    """What every Open3D ICP variant shares: the parameters of regpipe's icp and the result conversion."""

    max_correspondence_distance: float | None = attrs.field(
        default=None, validator=positive, metadata={"doc": "reject pairs farther apart (None: keep all)"}
    )
    max_iterations: int = attrs.field(
        default=30, validator=[at_least_one, attrs.validators.le(C_INT_MAX)], metadata={"doc": "iteration limit"}
    )
    relative_rmse: float = attrs.field(default=1e-6, validator=non_negative, metadata={"doc": "rmse change to stop"})
    relative_fitness: float = attrs.field(
        default=1e-6, validator=non_negative, metadata={"doc": "fitness change to stop"}
    )

    uses_index = False  # Open3D builds its own KD-tree on the target
    label = "open3d ICP"  # the component name, in error messages

    def register(self, source: PointCloud, target: PointCloud, initial: RigidTransform, index) -> RegistrationResult:
        source.require(3, f"{self.label} (source)")
        target.require(3, f"{self.label} (target)")
        distance = math.inf if self.max_correspondence_distance is None else float(self.max_correspondence_distance)
        criteria = o3d().pipelines.registration.ICPConvergenceCriteria(
            relative_fitness=self.relative_fitness, relative_rmse=self.relative_rmse, max_iteration=self.max_iterations
        )
        found = self._align(to_open3d(source), to_open3d(target), distance, np.array(initial.matrix), criteria)
        return _result(found, initial)

    def _align(self, source, target, distance: float, initial: np.ndarray, criteria):
        raise NotImplementedError


def _result(found, initial: RigidTransform) -> RegistrationResult:
    pairs = len(found.correspondence_set)
    matrix = np.asarray(found.transformation)
    failed = None
    if pairs < 3:
        failed = "too-few-correspondences", f"{pairs} correspondences within max_correspondence_distance. "
    elif not np.isfinite(matrix).all():
        failed = "degenerate-correspondences", "Open3D's estimate is not finite. "
    if failed:
        return RegistrationResult(
            transform=initial, converged=False, iterations=None, fitness=float(found.fitness),
            inlier_rmse=float(found.inlier_rmse) if math.isfinite(found.inlier_rmse) else 0.0,
            stop_reason=failed[0], notes=failed[1] + NOTES,
        )
    return RegistrationResult(
        transform=RigidTransform(matrix),
        converged=False,  # not claimed: Open3D does not say whether its stopping test was met
        iterations=None,
        fitness=float(found.fitness),
        inlier_rmse=float(found.inlier_rmse),
        stop_reason="not-reported",
        notes=NOTES,
    )


@attrs.frozen
class Open3DPointToPointICP(_Open3DICP):
    """Open3D's point-to-point ICP (registration_icp with TransformationEstimationPointToPoint)."""

    label = "open3d-icp"

    def _align(self, source, target, distance, initial, criteria):
        method = o3d().pipelines.registration.TransformationEstimationPointToPoint()
        return o3d().pipelines.registration.registration_icp(source, target, distance, initial, method, criteria)


@attrs.frozen
class Open3DPointToPlaneICP(_Open3DICP):
    """Open3D's point-to-plane ICP; target normals are estimated (k nearest neighbours) when the target has none."""

    normal_neighbors: int = attrs.field(
        default=30, validator=attrs.validators.ge(3), metadata={"doc": "neighbours per normal, when estimated"}
    )

    label = "open3d-icp-plane"

    def _align(self, source, target, distance, initial, criteria):
        if not target.has_normals():
            target.estimate_normals(o3d().geometry.KDTreeSearchParamKNN(self.normal_neighbors))
        method = o3d().pipelines.registration.TransformationEstimationPointToPlane()
        return o3d().pipelines.registration.registration_icp(source, target, distance, initial, method, criteria)


@attrs.frozen
class Open3DGeneralizedICP(_Open3DICP):
    """Open3D's generalized ICP (plane-to-plane, Segal et al. 2009); point covariances from k nearest neighbours."""

    covariance_neighbors: int = attrs.field(
        default=20, validator=attrs.validators.ge(3), metadata={"doc": "neighbours per point covariance"}
    )
    epsilon: float = attrs.field(
        default=1e-3, validator=positive, metadata={"doc": "regularisation of the covariances"}
    )

    label = "open3d-gicp"

    def _align(self, source, target, distance, initial, criteria):
        search = o3d().geometry.KDTreeSearchParamKNN(self.covariance_neighbors)
        source.estimate_covariances(search)
        target.estimate_covariances(search)
        method = o3d().pipelines.registration.TransformationEstimationForGeneralizedICP(self.epsilon)
        return o3d().pipelines.registration.registration_generalized_icp(source, target, distance, initial, method, criteria)
