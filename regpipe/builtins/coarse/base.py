"""What both coarse registrars share: the feature step's parameters, the degeneracy check, the result."""

from __future__ import annotations

import math
import time

import attrs
import numpy as np

from regpipe.builtins.coarse.features import MIN_CORRESPONDENCES, Orientation, cloud_features, match_features
from regpipe.cloud import PointCloud
from regpipe.kit import (
    DegenerateCorrespondences,
    StopReason,
    at_least_one,
    fraction_below_one,
    open_unit_interval,
    positive,
)
from regpipe.kit.kdtree import KDTreeIndex
from regpipe.kit.scale import DataScale
from regpipe.kit.warmup import moved, tiny_cloud
from regpipe.protocols import BuiltIndex
from regpipe.result import RegistrationResult
from regpipe.transform import RigidTransform

#: Smallest eigenvalue of the inliers' point-to-plane equations (positions in units of the cloud's RMS radius),
#: relative to the largest, below which the inliers leave a motion free (a plane, a sphere, a cylinder).
GEOMETRY_CONDITION_TOL = 1e-3
#: Stop reasons of a coarse registrar besides regpipe.kit.StopReason's.
CONFIDENCE = "confidence"  # RANSAC: the inlier ratio found makes further samples pointless
WEIGHTS_SETTLED = "weights-settled"  # GNC: the weights stopped changing


def more_than_one(instance, attribute, value) -> None:
    if not (math.isfinite(value) and value > 1.0):
        raise ValueError(f"parameter {attribute.name!r} must be a finite number > 1, got {value!r}")


def _geometry_free(target: np.ndarray, normals: np.ndarray) -> bool:
    """Whether the point-to-plane equations at these points leave a motion free (scale-free positions)."""
    if len(target) < 6:
        return True
    centred = target - target.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum(centred ** 2, axis=1))))
    if not scale > 0.0:
        return True
    jacobian = np.hstack([np.cross(centred / scale, normals), normals])
    eigenvalues = np.linalg.eigvalsh(jacobian.T @ jacobian)
    return not (eigenvalues[-1] > 0.0 and eigenvalues[0] > GEOMETRY_CONDITION_TOL * eigenvalues[-1])


@attrs.frozen(kw_only=True)
class CoarseRegistrar:
    """What both coarse registrars share: the feature step's parameters and the result's bookkeeping."""

    uses_index = False  # a class attribute, not a parameter: the pipeline builds no index

    voxel_size: float | None = attrs.field(default=None, validator=positive, metadata={
        "doc": "voxel edge for downsampling, in target units (None: the larger of voxel_size_rel x the target's "
               "diagonal and voxel_spacings x the point spacing)"})
    voxel_size_rel: float = attrs.field(default=0.01, validator=open_unit_interval, metadata={
        "doc": "voxel edge as a fraction of the target's bounding-box diagonal, when voxel_size is None"})
    voxel_spacings: float = attrs.field(default=2.0, validator=positive, metadata={
        "doc": "fewest point spacings in a voxel edge, when voxel_size is None (a sparse cloud's voxels must "
               "hold points for its features to have neighbours)"})
    normal_neighbours: int = attrs.field(default=30, validator=at_least_one, metadata={
        "doc": "most neighbours for each PCA normal"})
    normal_radius_voxels: float = attrs.field(default=2.0, validator=positive, metadata={
        "doc": "only neighbours within this many voxels count for a normal"})
    orientation: Orientation = attrs.field(default="outward", validator=attrs.validators.in_(("outward", "origin")),
                                           metadata={"doc": "normal orientation: 'outward' (away from the cloud's "
                                                     "centroid; any pose) or 'origin' (towards 0,0,0: raw scans)"})
    feature_radius_voxels: float = attrs.field(default=5.0, validator=positive, metadata={
        "doc": "FPFH neighbourhood radius in voxels"})
    feature_neighbours: int = attrs.field(default=100, validator=at_least_one, metadata={
        "doc": "most neighbours in an FPFH neighbourhood"})
    mutual: bool = attrs.field(default=True, validator=attrs.validators.instance_of(bool), metadata={
        "doc": "keep only mutual nearest neighbours in feature space"})
    ratio: float | None = attrs.field(default=None, validator=fraction_below_one, metadata={
        "doc": "Lowe's ratio test: keep a match when nearest / second-nearest feature distance < ratio (None: off)"})
    max_correspondence_distance: float | None = attrs.field(default=None, validator=positive, metadata={
        "doc": "inlier threshold (noise bound), target units (None: distance_voxels x the voxel)"})
    distance_voxels: float = attrs.field(default=1.5, validator=positive, metadata={
        "doc": "inlier threshold in voxels, when max_correspondence_distance is None"})

    def scaled(self, scale: DataScale) -> CoarseRegistrar:
        """This registrar with its voxel chosen from the data when unset (regpipe.kit.scale)."""
        if self.voxel_size is not None:
            return self
        voxel = max(self.voxel_size_rel * scale.diagonal, scale.length(self.voxel_spacings))
        return attrs.evolve(self, voxel_size=voxel) if 0 < voxel < math.inf else self

    def threshold(self, voxel: float) -> float:
        if self.max_correspondence_distance is not None:
            return float(self.max_correspondence_distance)
        return self.distance_voxels * voxel

    def estimate(self, src, dst, threshold):  # pragma: no cover - overridden
        raise NotImplementedError

    def register(self, source: PointCloud, target: PointCloud, initial: RigidTransform | None = None,
                 index: BuiltIndex | None = None) -> RegistrationResult:
        """Register ``source`` onto ``target`` from scratch (``initial`` and ``index`` are not used); clouds may be
        N x 3 / N x 6 arrays."""
        start = time.perf_counter()
        name = type(self).__name__
        source, target = PointCloud.of(source, f"{name}: source"), PointCloud.of(target, f"{name}: target")
        initial = RigidTransform.identity() if initial is None else RigidTransform.of(initial, f"{name}: initial")
        if self.voxel_size is None and len(source) and len(target):
            measured = self.scaled(DataScale.measure(source, target))
            if measured.voxel_size is not None:
                return measured.register(source, target, initial, index)
        voxel = 0.0 if self.voxel_size is None else float(self.voxel_size)
        if not (len(source) >= MIN_CORRESPONDENCES and len(target) >= MIN_CORRESPONDENCES
                and voxel > 0.0 and source.diagonal > 0.0):
            return self._stop(StopReason.TOO_FEW_CORRESPONDENCES, "too few points, or all points at one place")
        a = cloud_features(source.points, voxel, self)
        b = cloud_features(target.points, voxel, self)
        pairs = match_features(a.features, b.features, self.mutual, self.ratio)
        counts = f"{len(a.points)} / {len(b.points)} downsampled points with features, {len(pairs)} correspondences"
        if len(pairs) < MIN_CORRESPONDENCES:
            return self._stop(StopReason.TOO_FEW_CORRESPONDENCES, counts)
        # centred coordinates keep precision far from the origin
        src_centre, dst_centre = a.points.mean(axis=0), b.points.mean(axis=0)
        src, dst = a.points[pairs[:, 0]] - src_centre, b.points[pairs[:, 1]] - dst_centre
        threshold = self.threshold(voxel)
        try:
            rotation, translation, inliers, iterations, reason, detail = self.estimate(src, dst, threshold)
        except DegenerateCorrespondences as exc:
            return self._stop(StopReason.DEGENERATE_CORRESPONDENCES, f"{counts}; {exc}")
        translation = translation + dst_centre - rotation @ src_centre
        notes = f"{counts}, {int(inliers.sum())} inliers; {detail}"
        if int(inliers.sum()) < MIN_CORRESPONDENCES:
            return self._stop(StopReason.TOO_FEW_CORRESPONDENCES, notes)
        if _geometry_free(b.points[pairs[inliers, 1]], b.normals[pairs[inliers, 1]]):
            return self._stop(StopReason.DEGENERATE_CORRESPONDENCES,
                              notes + "; the inliers leave a motion free (a plane, sphere or cylinder)")
        transform = RigidTransform.from_rotation_translation(rotation, translation)
        distances, _ = KDTreeIndex().build(b.points).query(a.points @ rotation.T + translation, threshold)
        close = np.isfinite(distances)
        fitness = float(close.mean()) if len(close) else 0.0
        rmse = float(np.sqrt(np.mean(distances[close] ** 2))) if close.any() else 0.0
        notes += f"; fitness over the downsampled source; {time.perf_counter() - start:.3g} s"
        return RegistrationResult(transform=transform, converged=reason in (CONFIDENCE, WEIGHTS_SETTLED),
                                  iterations=int(iterations), fitness=min(fitness, 1.0), inlier_rmse=rmse,
                                  stop_reason=str(reason), history=(), notes=notes)

    @staticmethod
    def _stop(reason: StopReason, notes: str) -> RegistrationResult:
        return RegistrationResult(transform=RigidTransform.identity(), converged=False, iterations=0, fitness=0.0,
                                  inlier_rmse=0.0, stop_reason=reason.value, history=(), notes=notes)

    def warm_up(self) -> None:
        """Register the tiny warm-up cloud against a moved copy, compiling every kernel (regpipe.kit.warmup)."""
        cloud = tiny_cloud()
        short = attrs.evolve(self, voxel_size=0.05 * cloud.diagonal, max_correspondence_distance=None,
                             max_iterations=200)
        short.register(cloud, PointCloud(moved(cloud, 40.0, 0.1)), RigidTransform.identity(), None)
