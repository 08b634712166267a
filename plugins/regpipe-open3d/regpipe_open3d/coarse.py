"""Open3D's global (coarse) registration as regpipe registrars: FPFH features matched by RANSAC, or by FGR.

Both estimate the pose from scratch: they ignore ``initial`` and the
pipeline's index (``uses_index = False``).  Each cloud is voxelised
(``voxel_down_sample``), given normals (``estimate_normals``, hybrid radius and
k search) and FPFH features (``compute_fpfh_feature``), as in Open3D's global
registration tutorial; then

- ``open3d-fpfh-ransac`` calls ``registration_ransac_based_on_feature_matching``
  (point-to-point estimation from ``ransac_n`` feature matches, edge-length and
  distance checkers, ``RANSACConvergenceCriteria``);
- ``open3d-fgr`` calls ``registration_fgr_based_on_feature_matching`` (Fast
  Global Registration, Zhou et al. 2016).

Lengths default to multiples of the voxel size, itself a fraction of the
target's bounding-box diagonal unless given.  Fitness and inlier rmse are
Open3D's: over the voxelised source, pairs within the correspondence distance
at the estimate.
"""

from __future__ import annotations

import attrs
import numpy as np
from regpipe import InputError, PointCloud, RegistrationResult, RigidTransform
from regpipe.kit import at_least_one, fraction_below_one, open_unit_interval, positive, seed_value

from regpipe_open3d._clouds import to_open3d
from regpipe_open3d._library import o3d

#: Open3D takes counts as C ints: larger values would overflow in the binding, not fail cleanly.
C_INT_MAX = 2**31 - 1
#: Open3D's voxel grid indexes voxels with ints: coordinates / voxel size must stay well inside them.
MAX_VOXEL_INDEX = 2.0**30

#: Points each voxelised cloud needs at least (a RANSAC sample of 3 and a few to check it on).
MIN_POINTS = 6


@attrs.frozen(kw_only=True)
class _Open3DCoarse:
    """What both coarse registrars share: the voxel grid, normals and FPFH features, and the result."""

    voxel_size: float | None = attrs.field(
        default=None, validator=positive,
        metadata={"doc": "voxel edge of the grid both clouds are thinned on (None: voxel_size_rel x target diagonal)"},
    )
    voxel_size_rel: float = attrs.field(
        default=0.01, validator=open_unit_interval,
        metadata={"doc": "voxel edge as a fraction of the target's bounding-box diagonal, when voxel_size is None"},
    )
    normal_radius: float | None = attrs.field(
        default=None, validator=positive, metadata={"doc": "normal estimation radius (None: 2 x voxel)"}
    )
    normal_max_nn: int = attrs.field(
        default=30, validator=[attrs.validators.ge(3), attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "most neighbours per normal, within normal_radius"},
    )
    feature_radius: float | None = attrs.field(
        default=None, validator=positive, metadata={"doc": "FPFH radius (None: 5 x voxel)"}
    )
    feature_max_nn: int = attrs.field(
        default=100, validator=[attrs.validators.ge(3), attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "most neighbours per FPFH feature, within feature_radius"},
    )
    seed: int | None = attrs.field(
        default=0, validator=[seed_value, attrs.validators.optional(attrs.validators.le(2**31 - 1))],
        metadata={"doc": "seed of Open3D's global random generator, set before each registration (None: leave it "
                         "as it is); RANSAC repeats exactly only on one OpenMP thread"},
    )

    uses_index = False  # a global method: Open3D builds its own KD-trees, and `initial` is ignored
    label = "open3d coarse"  # the component name, in messages
    distance_factor = 1.5  # max_correspondence_distance = distance_factor x voxel, when not given

    def voxel(self, target: PointCloud) -> float:
        return float(self.voxel_size) if self.voxel_size is not None else self.voxel_size_rel * target.diagonal

    def register(self, source: PointCloud, target: PointCloud, initial: RigidTransform, index) -> RegistrationResult:
        source.require(3, f"{self.label} (source)")
        target.require(3, f"{self.label} (target)")
        voxel = self.voxel(target)
        if not voxel > 0:  # the relative default on a target whose points all coincide
            raise InputError(f"{self.label}: the target spans no space (its diagonal is 0): give voxel_size, "
                             f"or other clouds")
        reach = max(float(np.abs(source.points).max()), float(np.abs(target.points).max()))
        if not reach / voxel < MAX_VOXEL_INDEX:
            raise InputError(f"{self.label}: voxel_size {voxel:.3g} is too small for coordinates up to {reach:.3g} "
                             f"(more than 2^30 voxels along an axis; use at least {reach / MAX_VOXEL_INDEX:.3g})")
        given = self.max_correspondence_distance  # a field of each registrar, with its own doc
        distance = self.distance_factor * voxel if given is None else float(given)
        if self.seed is not None:
            o3d().utility.random.seed(int(self.seed))
        src, src_features = self._features(source, voxel)
        tgt, tgt_features = self._features(target, voxel)
        sizes = f"{len(src.points)} source and {len(tgt.points)} target points after the {voxel:.3g} voxel grid"
        if min(len(src.points), len(tgt.points)) < MIN_POINTS:
            return _failed("too-few-points", f"{sizes}: at least {MIN_POINTS} each are needed. {self.notes}")
        # Open3D's own warnings (its RANSAC's "too few correspondences after mutual filter, fall back to original
        # correspondences") would print once per task, thousands of lines in a sweep's log; errors still print
        utility = o3d().utility
        with utility.VerbosityContextManager(utility.VerbosityLevel.Error):
            found = self._align(src, tgt, src_features, tgt_features, distance)
        matrix = np.asarray(found.transformation, dtype=np.float64)
        inliers = len(found.correspondence_set)
        counts = f"{sizes}; {inliers} inlier correspondences within {distance:.3g} at the estimate."
        if not (np.isfinite(matrix).all() and _is_rigid(matrix)):
            return _failed("degenerate-correspondences", f"Open3D's estimate is not a finite rigid motion. {counts} "
                           f"{self.notes}")
        if inliers < 3:
            return _failed(self.no_estimate, f"{counts} {self.notes}")
        return RegistrationResult(
            transform=RigidTransform(_orthonormalised(matrix)), converged=True, iterations=None,
            fitness=min(1.0, float(found.fitness)), inlier_rmse=float(found.inlier_rmse),
            stop_reason=self.done, notes=f"{counts} {self.notes}",
        )

    def _features(self, cloud: PointCloud, voxel: float):
        registration = o3d().pipelines.registration
        down = to_open3d(PointCloud(cloud.points)).voxel_down_sample(voxel)  # normals estimated below, on the grid
        normal_radius = 2.0 * voxel if self.normal_radius is None else float(self.normal_radius)
        feature_radius = 5.0 * voxel if self.feature_radius is None else float(self.feature_radius)
        # no more neighbours than points: the same search, and Open3D reserves max_nn per query (2^31: gigabytes)
        points = max(len(down.points), 3)
        down.estimate_normals(o3d().geometry.KDTreeSearchParamHybrid(radius=normal_radius,
                                                                      max_nn=min(self.normal_max_nn, points)))
        features = registration.compute_fpfh_feature(
            down, o3d().geometry.KDTreeSearchParamHybrid(radius=feature_radius, max_nn=min(self.feature_max_nn, points)))
        return down, features

    # set by each registrar (max_correspondence_distance too, as a field of its own)
    done = "done"
    no_estimate = "no-estimate"
    notes = ""

    def _align(self, source, target, source_features, target_features, distance: float):
        raise NotImplementedError


def _is_rigid(matrix: np.ndarray) -> bool:
    rotation = matrix[:3, :3]
    return (np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) and np.linalg.det(rotation) > 0
            and np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0]))


def _orthonormalised(matrix: np.ndarray) -> np.ndarray:
    """The nearest rotation (SVD) to Open3D's, so that float round-off never makes the result non-rigid."""
    u, _, vt = np.linalg.svd(matrix[:3, :3])
    out = np.eye(4)
    out[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    out[:3, 3] = matrix[:3, 3]
    return out


def _failed(reason: str, notes: str) -> RegistrationResult:
    return RegistrationResult(transform=RigidTransform.identity(), converged=False, iterations=None, fitness=0.0,
                              inlier_rmse=0.0, stop_reason=reason, notes=notes)


@attrs.frozen(kw_only=True)
class Open3DFPFHRansac(_Open3DCoarse):
    """Open3D's global registration: FPFH features matched by RANSAC (registration_ransac_based_on_feature_matching).

    Ignores ``initial``: the pose is estimated from scratch, for a comparison
    with local methods or to initialise them.
    """

    max_correspondence_distance: float | None = attrs.field(
        default=None, validator=positive,
        metadata={"doc": "inlier distance of RANSAC's hypotheses and of the distance checker (None: 1.5 x voxel)"},
    )
    mutual_filter: bool = attrs.field(
        default=True, validator=attrs.validators.instance_of(bool),
        metadata={"doc": "keep only feature matches that are each other's nearest neighbours"},
    )
    ransac_n: int = attrs.field(
        default=3, validator=[attrs.validators.ge(3), attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "feature matches per RANSAC hypothesis"},
    )
    edge_length: float = attrs.field(
        default=0.9, validator=fraction_below_one,
        metadata={"doc": "edge-length checker: a hypothesis's edges in source and target agree to this ratio"},
    )
    max_iteration: int = attrs.field(
        default=100_000, validator=[at_least_one, attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "most RANSAC iterations"},
    )
    confidence: float = attrs.field(
        default=0.999, validator=fraction_below_one,
        metadata={"doc": "RANSAC stops early once it holds the best hypothesis with this probability"},
    )

    label = "open3d-fpfh-ransac"
    distance_factor = 1.5
    done = "ransac-done"
    no_estimate = "no-hypothesis"
    notes = ("Open3D's RANSAC reports only its best hypothesis: the iterations it ran and the number of feature "
             "matches are not available; fitness and inlier rmse are Open3D's, over the voxelised source.")

    def _align(self, source, target, source_features, target_features, distance):
        registration = o3d().pipelines.registration
        checkers = [
            registration.CorrespondenceCheckerBasedOnEdgeLength(self.edge_length),
            registration.CorrespondenceCheckerBasedOnDistance(distance),
        ]
        return registration.registration_ransac_based_on_feature_matching(
            source, target, source_features, target_features, self.mutual_filter, distance,
            registration.TransformationEstimationPointToPoint(False), self.ransac_n, checkers,
            registration.RANSACConvergenceCriteria(max_iteration=self.max_iteration, confidence=self.confidence),
        )


@attrs.frozen(kw_only=True)
class Open3DFGR(_Open3DCoarse):
    """Open3D's Fast Global Registration (Zhou et al. 2016) on FPFH features.

    registration_fgr_based_on_feature_matching.  Ignores ``initial``: the pose is estimated from scratch, for a comparison
    with local methods or to initialise them.
    """

    max_correspondence_distance: float | None = attrs.field(
        default=None, validator=positive,
        metadata={"doc": "FastGlobalRegistrationOption's maximum_correspondence_distance, also the inlier distance "
                         "of the reported fitness (None: 0.5 x voxel)"},
    )
    iteration_number: int = attrs.field(
        default=64, validator=[at_least_one, attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "FGR's iterations (Open3D's default)"},
    )
    tuple_scale: float = attrs.field(
        default=0.95, validator=fraction_below_one,
        metadata={"doc": "tuple test: edge lengths of matched triples agree to this ratio (Open3D's default)"},
    )
    maximum_tuple_count: int = attrs.field(
        default=1000, validator=[at_least_one, attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "most tuples kept by the tuple test (Open3D's default)"},
    )

    label = "open3d-fgr"
    distance_factor = 0.5
    done = "fgr-done"
    no_estimate = "no-estimate"
    notes = ("Open3D's FGR reports only its estimate: whether it had the 10 matches it needs to move, and the "
             "per-iteration history, are not available; fitness and inlier rmse are Open3D's, over the voxelised "
             "source.")

    def _align(self, source, target, source_features, target_features, distance):
        registration = o3d().pipelines.registration
        option = registration.FastGlobalRegistrationOption(
            maximum_correspondence_distance=distance, iteration_number=self.iteration_number,
            tuple_scale=self.tuple_scale, maximum_tuple_count=self.maximum_tuple_count,
        )
        return registration.registration_fgr_based_on_feature_matching(
            source, target, source_features, target_features, option)
