"""small_gicp's registrars: point-to-point ICP, point-to-plane ICP, GICP and voxelized GICP.

small_gicp takes the target first and returns ``T_target_source``, the
transform that maps source points into the target frame, which is regpipe's
convention too.  It reports its iteration count and whether it converged
(an update smaller than ``rotation_epsilon`` and ``translation_epsilon``), but
not its history.  Fitness and inlier rmse are measured by the adapter in
regpipe's terms, the same for all four: at the final transform, the fraction
of source points whose nearest target point lies within
``max_correspondence_distance``, and the RMS of those distances.
"""

from __future__ import annotations

import math

import attrs
import numpy as np
import small_gicp
from regpipe import InputError, PointCloud, RegistrationResult, RigidTransform
from regpipe.kit import at_least_one, non_negative, positive

from regpipe_small_gicp._messages import caught_library_output
from regpipe_small_gicp._threads import resolve, threads_field
from regpipe_small_gicp.indexes import nearest

#: small_gicp takes these counts as C ints: larger values would overflow in the binding, not fail cleanly.
C_INT_MAX = 2**31 - 1

NOTES = "small_gicp reports its iteration count but no per-iteration history."


@attrs.frozen
class _SmallGICPRegistrar:
    """Parameters and steps shared by the small_gicp registrars."""

    max_correspondence_distance: float | None = attrs.field(
        default=None, validator=positive, metadata={"doc": "reject pairs farther apart (None: keep all)"},
    )
    max_iterations: int = attrs.field(
        default=30,
        validator=[at_least_one, attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "iteration limit (30 as regpipe's icp; small_gicp's own default is 20)"},
    )
    rotation_epsilon: float = attrs.field(
        default=math.radians(0.1),
        validator=non_negative,
        metadata={"doc": "converged when an update rotates less than this (radians)..."},
    )
    translation_epsilon: float = attrs.field(
        default=1e-3,
        validator=non_negative,
        metadata={"doc": "...and translates less than this (data units)"},
    )
    num_threads: int | None = threads_field()

    uses_index = False  # small_gicp builds its own KD-tree (or voxel map) on the target
    label = "small_gicp"  # the component name, in error messages

    def register(self, source: PointCloud, target: PointCloud, initial: RigidTransform, index) -> RegistrationResult:
        source.require(3, f"{self.label} (source)")
        target.require(3, f"{self.label} (target)")
        threads = resolve(self.num_threads)
        distance = math.inf if self.max_correspondence_distance is None else float(self.max_correspondence_distance)
        target_cloud, source_cloud = small_gicp.PointCloud(target.points), small_gicp.PointCloud(source.points)
        with caught_library_output() as messages:
            tree = small_gicp.KdTree(target_cloud, threads)
            initial_matrix = np.array(initial.matrix)
            found = self._align(target_cloud, source_cloud, tree, initial_matrix, distance, threads, target.diagonal)
        result = self._result(found, tree, source, initial, distance, threads)
        if messages:
            said = "; ".join(dict.fromkeys(messages))  # once each, in order
            result = attrs.evolve(result, notes=f"{result.notes} small_gicp said: {said}")
        return result

    def _result(self, found, tree, source, initial, distance, threads) -> RegistrationResult:
        iterations = int(found.iterations) + 1  # small_gicp gives the 0-based index of its last iteration
        if not np.isfinite(found.T_target_source).all():
            return RegistrationResult(
                transform=initial, converged=False, iterations=iterations, fitness=0.0, inlier_rmse=0.0,
                stop_reason="degenerate-correspondences", notes=f"small_gicp's estimate is not finite. {NOTES}",
            )
        transform = RigidTransform(found.T_target_source)
        distances, _ = nearest(tree, transform.apply(source.points), distance, threads)
        inliers = distances[np.isfinite(distances)]
        fitness = len(inliers) / len(source)
        rmse = float(np.sqrt(np.mean(inliers**2))) if len(inliers) else 0.0
        if len(inliers) < 3:
            return RegistrationResult(
                transform=initial, converged=False, iterations=iterations, fitness=fitness,
                inlier_rmse=rmse, stop_reason="too-few-correspondences",
                notes=f"{len(inliers)} source points have a target point within max_correspondence_distance. {NOTES}",
            )
        if int(found.num_inliers) < 3:  # e.g. no voxel of the map near the source: nothing moved it, nothing converged
            return RegistrationResult(
                transform=initial, converged=False, iterations=iterations, fitness=fitness, inlier_rmse=rmse,
                stop_reason="too-few-correspondences",
                notes=f"small_gicp paired {int(found.num_inliers)} source points. {NOTES}",
            )
        if found.converged:
            stop_reason = "small-motion"
        elif iterations >= self.max_iterations:
            stop_reason = "max-iterations"
        else:  # its Levenberg-Marquardt optimiser found no step that lowers the error
            stop_reason = "no-improvement"
        return RegistrationResult(
            transform=transform, converged=bool(found.converged), iterations=iterations, fitness=fitness,
            inlier_rmse=rmse, stop_reason=stop_reason, notes=NOTES,
        )

    def _align(self, target, source, tree, initial: np.ndarray, distance: float, threads: int, diagonal: float):
        raise NotImplementedError

    def _criteria(self, threads: int) -> dict:
        return {
            "num_threads": threads,
            "max_iterations": self.max_iterations,
            "rotation_epsilon": self.rotation_epsilon,
            "translation_epsilon": self.translation_epsilon,
        }


@attrs.frozen
class _OnKdTree(_SmallGICPRegistrar):
    """The registrars that search a KD-tree of the target: small_gicp's align with a registration type."""

    registration_type = "ICP"

    def _align(self, target, source, tree, initial, distance, threads, diagonal):
        self._prepare(target, source, tree, threads)
        return small_gicp.align(
            target, source, tree, init_T_target_source=initial, registration_type=self.registration_type,
            max_correspondence_distance=distance, **self._criteria(threads),
        )

    def _prepare(self, target, source, tree, threads: int) -> None:
        pass


def _neighbours(k: int, cloud) -> int:
    """No more neighbours than the cloud has points: the same search, and small_gicp sizes per-point buffers by k
    (2^31 would be gigabytes a thread)."""
    return max(1, min(int(k), cloud.size()))


def _neighbours_field(doc: str):
    # small_gicp falls back to an identity covariance below 5 neighbours
    return attrs.field(default=20, validator=[attrs.validators.ge(5), attrs.validators.le(C_INT_MAX)],
                       metadata={"doc": doc})


@attrs.frozen
class SmallGICPPointToPointICP(_OnKdTree):
    """small_gicp's point-to-point ICP."""

    label = "small-gicp-icp"
    registration_type = "ICP"


@attrs.frozen
class SmallGICPPointToPlaneICP(_OnKdTree):
    """small_gicp's point-to-plane ICP; target normals are estimated from k nearest neighbours."""

    num_neighbors: int = _neighbours_field("neighbours per normal")

    label = "small-gicp-plane"
    registration_type = "PLANE_ICP"

    def _prepare(self, target, source, tree, threads: int) -> None:
        small_gicp.estimate_normals(target, tree, _neighbours(self.num_neighbors, target), threads)


@attrs.frozen
class SmallGICPGeneralizedICP(_OnKdTree):
    """small_gicp's generalized ICP; point covariances from k nearest neighbours."""

    num_neighbors: int = _neighbours_field("neighbours per point covariance")

    label = "small-gicp-gicp"
    registration_type = "GICP"

    def _prepare(self, target, source, tree, threads: int) -> None:
        small_gicp.estimate_covariances(target, tree, _neighbours(self.num_neighbors, target), threads)
        small_gicp.estimate_covariances(source, None, _neighbours(self.num_neighbors, source), threads)


#: small_gicp indexes voxels with 32-bit integers; coordinates / resolution must stay well inside them.
MAX_VOXEL_INDEX = 2.0**30


def _check_grid(resolution: float, points: np.ndarray) -> None:
    """Refuse a voxel resolution whose integer voxel coordinates would overflow (the map would collapse)."""
    reach = float(np.abs(points).max()) if len(points) else 0.0
    if not (resolution > 0 and math.isfinite(resolution) and reach / resolution < MAX_VOXEL_INDEX):
        raise InputError(
            f"small-gicp-vgicp: voxel_resolution {resolution:.3g} is too small for coordinates up to {reach:.3g}: "
            f"its voxel coordinates would overflow small_gicp's 32-bit grid (use at least {reach / MAX_VOXEL_INDEX:.3g})"
        )


@attrs.frozen
class SmallGICPVoxelizedGICP(_SmallGICPRegistrar):
    """small_gicp's voxelized GICP (Koide et al. 2021): the target as a map of Gaussian voxels.

    Correspondences come from voxel look-ups, not from the distance bound;
    ``max_correspondence_distance`` only bounds the pairs that fitness and rmse count.
    """

    voxel_resolution: float | None = attrs.field(
        default=None,
        validator=positive,
        metadata={"doc": "edge of the Gaussian voxels (None: 2% of the target's diagonal)"},
    )
    num_neighbors: int = _neighbours_field("neighbours per point covariance")

    label = "small-gicp-vgicp"

    def _align(self, target, source, tree, initial, distance, threads, diagonal):
        small_gicp.estimate_covariances(target, tree, _neighbours(self.num_neighbors, target), threads)
        small_gicp.estimate_covariances(source, None, _neighbours(self.num_neighbors, source), threads)
        resolution = 0.02 * diagonal if self.voxel_resolution is None else self.voxel_resolution
        _check_grid(resolution, np.vstack([target.points()[:, :3], source.points()[:, :3]]))  # rows are x y z 1
        voxels = small_gicp.GaussianVoxelMap(resolution)
        voxels.insert(target)
        return small_gicp.align(
            voxels, source, init_T_target_source=initial, max_correspondence_distance=distance,
            **self._criteria(threads),
        )
