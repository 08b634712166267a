"""KISS-ICP (Vizzo et al. 2023) for one pair of clouds.

KISS-ICP is a LiDAR odometry pipeline; its core step aligns a scan to a voxel
hash map of earlier scans.  For a single pair the target plays the map and the
source the scan, each prepared as KISS-ICP prepares them: the map holds the
target voxelised at half ``voxel_size`` (at most ``max_points_per_voxel``
points per voxel), the source is voxelised at half and then one and a half
``voxel_size``.  ``Registration.align_points_to_map`` then runs with a fixed
threshold, since KISS-ICP's adaptive one is learnt from an odometry sequence.
"""

from __future__ import annotations

import math

import attrs
import numpy as np
from regpipe import InputError, PointCloud, RegistrationResult, RigidTransform
from regpipe.kit import MAX_THREADS, at_least_one, positive

NOTES = (
    "KISS-ICP returns only the pose: the iteration count, whether it met convergence_criterion or ran "
    "max_iterations, and the per-iteration history are not available. Fitness and inlier rmse are measured "
    "by the adapter: source points whose nearest target point lies within max_correspondence_distance."
)


#: KISS-ICP takes these counts as C ints: larger values would overflow in the binding, not fail cleanly.
C_INT_MAX = 2**31 - 1
#: KISS-ICP indexes voxels with 32-bit integers; coordinates / voxel size must stay well inside them.
MAX_VOXEL_INDEX = 2.0**30


def _check_grid(voxel: float, source: PointCloud, target: PointCloud) -> None:
    """Refuse a voxel size whose grid indices would overflow KISS-ICP's integers (it would crash the process)."""
    reach = max(float(np.abs(source.points).max()), float(np.abs(target.points).max()))
    if not voxel > 0:  # the default, 1% of the diagonal, of a target whose points all coincide
        raise InputError("kiss-icp: the target spans no space (its diagonal is 0): give voxel_size, or other clouds")
    if not (math.isfinite(voxel) and reach / (0.5 * voxel) < MAX_VOXEL_INDEX):
        raise InputError(
            f"kiss-icp: voxel_size {voxel:.3g} is too small for coordinates up to {reach:.3g}: its voxel indices "
            f"would overflow KISS-ICP's 32-bit grid (use at least {reach / MAX_VOXEL_INDEX * 2:.3g})"
        )


@attrs.frozen
class KissICP:
    """KISS-ICP's point-to-map ICP (robust kernel, voxel hash map) with a fixed correspondence threshold."""

    voxel_size: float | None = attrs.field(
        default=None, validator=positive, metadata={"doc": "map voxel edge (None: 1% of the target's diagonal)"}
    )
    max_points_per_voxel: int = attrs.field(
        default=20, validator=[at_least_one, attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "target points kept per map voxel"},
    )
    max_correspondence_distance: float | None = attrs.field(
        default=None,
        validator=positive,
        metadata={"doc": "reject pairs farther apart (None: 6 x voxel_size, 3 x KISS-ICP's initial threshold)"},
    )
    kernel: float | None = attrs.field(
        default=None,
        validator=positive,
        metadata={"doc": "scale of the Geman-McClure kernel (None: max_correspondence_distance / 3)"},
    )
    max_iterations: int = attrs.field(
        default=500, validator=[at_least_one, attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "iteration limit"},
    )
    convergence_criterion: float = attrs.field(
        default=1e-4, validator=positive, metadata={"doc": "stop when the update's norm is below this"}
    )
    num_threads: int | None = attrs.field(
        default=None,
        # not regpipe.kit.thread_count, whose -1 means all cores: here None does
        validator=attrs.validators.optional([attrs.validators.ge(1), attrs.validators.le(MAX_THREADS)]),
        metadata={"doc": f"threads (None: all cores; at most {MAX_THREADS})"},
    )

    uses_index = False  # KISS-ICP searches its own voxel hash map

    def register(self, source: PointCloud, target: PointCloud, initial: RigidTransform, index) -> RegistrationResult:
        source.require(3, "kiss-icp (source)")
        target.require(3, "kiss-icp (target)")
        voxel = 0.01 * target.diagonal if self.voxel_size is None else self.voxel_size
        distance = 6.0 * voxel if self.max_correspondence_distance is None else self.max_correspondence_distance
        kernel = distance / 3.0 if self.kernel is None else self.kernel

        _check_grid(voxel, source, target)
        if voxel > target.diagonal:
            raise InputError(f"kiss-icp: voxel_size {voxel:.3g} is larger than the whole target (diagonal "
                             f"{target.diagonal:.3g}): nothing would be left to align")
        for name, value in (("max_correspondence_distance", distance), ("kernel", kernel)):
            if not math.isfinite(value * value):  # KISS-ICP squares them; an inf makes NaN poses and an abort
                raise InputError(f"kiss-icp: {name} {value:.3g} is too large (its square overflows)")

        # imported here, not when the plugin is listed: kiss_icp's configuration loads pydantic (0.2 s)
        from kiss_icp.mapping import VoxelHashMap
        from kiss_icp.registration import Registration
        from kiss_icp.voxelization import voxel_down_sample
        from scipy.spatial import cKDTree

        # kiss_icp's bindings refuse read-only arrays, and regpipe's are read-only.
        voxel_map = VoxelHashMap(
            voxel_size=voxel, max_distance=math.inf, max_points_per_voxel=self.max_points_per_voxel
        )
        map_points = voxel_down_sample(np.array(target.points), 0.5 * voxel)
        scan = voxel_down_sample(voxel_down_sample(np.array(source.points), 0.5 * voxel), 1.5 * voxel)
        if min(len(map_points), len(scan)) < 3:  # KISS-ICP aborts the process on what one voxel leaves
            raise InputError(
                f"kiss-icp: voxel_size {voxel:.3g} leaves {len(scan)} source and {len(map_points)} target points "
                f"after voxelising; it must be well below the clouds' extent ({target.diagonal:.3g})"
            )
        voxel_map.add_points(map_points)
        registration = Registration(
            max_num_iterations=self.max_iterations,
            convergence_criterion=self.convergence_criterion,
            max_num_threads=0 if self.num_threads is None else self.num_threads,  # 0: KISS-ICP's "all cores"
        )
        pose = registration.align_points_to_map(
            points=scan, voxel_map=voxel_map, initial_guess=np.array(initial.matrix),
            max_correspondance_distance=distance, kernel=kernel,
        )
        transform = RigidTransform(pose)
        distances, _ = cKDTree(target.points).query(transform.apply(source.points), distance_upper_bound=distance)
        inliers = distances[np.isfinite(distances)]
        fitness = len(inliers) / len(source)
        rmse = float(np.sqrt(np.mean(inliers**2))) if len(inliers) else 0.0
        if len(inliers) < 3:
            return RegistrationResult(
                transform=initial, converged=False, iterations=None, fitness=fitness, inlier_rmse=rmse,
                stop_reason="too-few-correspondences",
                notes=f"{len(inliers)} source points have a target point within max_correspondence_distance. {NOTES}",
            )
        return RegistrationResult(
            transform=transform,
            converged=False,  # not claimed: KISS-ICP does not say whether its criterion was met
            iterations=None,
            fitness=fitness,
            inlier_rmse=rmse,
            stop_reason="not-reported",
            notes=NOTES,
        )
