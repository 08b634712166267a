"""Global (coarse) registration from FPFH correspondences: ``fpfh-ransac`` and ``fpfh-gnc``.

Both ignore the initial pose and the pipeline's index (``uses_index = False``)
and estimate the motion from scratch, so any starting pose works; refine their
estimate with a local registrar (``icp-plane``) afterwards.

The shared feature step (:func:`correspondences`), the same for both clouds:

1. voxel-downsample with one voxel size (``voxel_size``, or ``voxel_size_rel`` x the target's diagonal);
2. PCA normals over the ``normal_neighbours`` nearest points within ``normal_radius_voxels`` voxels
   (regpipe's ``kdtree`` index, regpipe.kit.normals.pca_normals);
3. orient the normals.  FPFH's angles change sign with the normals, so both clouds must be oriented by the same
   rule *relative to the shape*, not to the frame.  ``orientation="outward"`` (the default) points each normal away
   from its cloud's centroid: it moves with the cloud, so a copy turned by any motion gets the same normals, and on
   a scan of a compact object it agrees with "towards the sensor" on almost every point.  ``"origin"`` points them
   towards (0, 0, 0), the sensor in a range scan's raw frame: right for raw scans, wrong for moved copies;
4. FPFH (regpipe.kit.features.fpfh) over at most ``feature_neighbours`` (100) neighbours within
   ``feature_radius_voxels`` (5) voxels, as Open3D's examples do;
5. correspondences: each source feature's nearest target feature (a k-d tree on the 33-D features), kept when it is
   mutual (``mutual``) and, with ``ratio``, when it passes Lowe's ratio test.

``fpfh-ransac`` samples 3 correspondences at a time (seeded), rejects samples whose pairwise distances differ by
more than ``edge_length_ratio`` (Open3D's CorrespondenceCheckerBasedOnEdgeLength) and fits whose three points land
farther than the inlier threshold, counts inliers of the rest, and stops early when ``confidence`` says more
samples are pointless; the best hypothesis's inliers are fitted by Kabsch.  ``fpfh-gnc`` prunes the
correspondences (``prune``) to a large clique of their pairwise-distance compatibility graph (two correspondences
are compatible when their distances in the two clouds differ by at most twice the inlier threshold): TEASER++ and
KISS-Matcher take the maximum clique; here a greedy clique grown from each of the best-connected vertices of the
graph's maximum k-core, the largest kept.  It then runs graduated non-convexity on the truncated least squares
cost (Yang, Antonante, Tzoumas & Carlone 2020): weighted Kabsch each step, the GNC-TLS weights, mu grown by
``gnc_factor`` until the weights settle.  GNC alone breaks down beyond roughly 70-80% outliers, which real scan
pairs exceed (bun000 -> bun270: about 4% of the correspondences are inliers), so the pruning is what makes it
global there.  Deterministic: no random sampling.

Both then check that the inliers pin the motion down (the point-to-plane equations of the inlier target points,
their normals and positions in units of the cloud's size, must have no near-zero eigenvalue): a plane, a sphere or
a cylinder stops with ``degenerate-correspondences``.
"""

from __future__ import annotations

import math
import time
from typing import Literal

import attrs
import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.hookspecs import hookimpl
from regpipe.kit import (
    DegenerateCorrespondences,
    StopReason,
    at_least_one,
    best_fit_transform,
    fraction_below_one,
    open_unit_interval,
    positive,
    seed_value,
)
from regpipe.kit.alignment import FITTED, try_fit_from_moments
from regpipe.kit.features import fpfh
from regpipe.kit.normals import orient_towards, pca_normals
from regpipe.protocols import BuiltIndex
from regpipe.result import RegistrationResult
from regpipe.transform import RigidTransform

Orientation = Literal["outward", "origin"]

#: Fewest correspondences a rigid motion can be fitted to.
MIN_CORRESPONDENCES = 3
#: Smallest eigenvalue of the inliers' point-to-plane equations (positions in units of the cloud's RMS radius),
#: relative to the largest, below which the inliers leave a motion free (a plane, a sphere, a cylinder).
GEOMETRY_CONDITION_TOL = 1e-3
#: Stop reasons of a coarse registrar besides regpipe.kit.StopReason's.
CONFIDENCE = "confidence"  # RANSAC: the inlier ratio found makes further samples pointless
WEIGHTS_SETTLED = "weights-settled"  # GNC: the weights stopped changing


def _more_than_one(instance, attribute, value) -> None:
    if not (math.isfinite(value) and value > 1.0):
        raise ValueError(f"parameter {attribute.name!r} must be a finite number > 1, got {value!r}")


# the feature step -------------------------------------------------------------------------------------------
@attrs.frozen
class Features:
    """A downsampled cloud, its oriented normals and FPFH features (points without a normal dropped)."""

    points: np.ndarray
    normals: np.ndarray
    features: np.ndarray


def cloud_features(points: np.ndarray, voxel: float, params) -> Features:
    """Voxel-downsample, estimate and orient normals, and compute FPFH, as the module docstring describes."""
    from regpipe.builtins.indexes import KDTreeIndex
    from regpipe.builtins.samplers import VoxelSampler

    sampled = VoxelSampler(voxel).sample(PointCloud(points), None).points
    if len(sampled) < MIN_CORRESPONDENCES:
        return Features(sampled, np.zeros_like(sampled), np.zeros((len(sampled), 33)))
    index = KDTreeIndex().build(sampled)
    _, rows = index.query_knn(sampled, min(params.normal_neighbours, len(sampled)),
                              max_distance=params.normal_radius_voxels * voxel)
    normals, valid = pca_normals(sampled, rows)
    viewpoint = sampled.mean(axis=0) if params.orientation == "outward" else np.zeros(3)
    normals = orient_towards(normals, sampled, viewpoint)
    if params.orientation == "outward":
        normals = -normals  # towards the centroid, turned round: away from it
    distances, rows = index.query_knn(sampled, min(params.feature_neighbours, len(sampled)),
                                      max_distance=params.feature_radius_voxels * voxel)
    features = fpfh(sampled, normals, rows, distances)
    keep = valid & (features.sum(axis=1) > 0)
    return Features(sampled[keep], normals[keep], features[keep])


def match_features(source: np.ndarray, target: np.ndarray, mutual: bool, ratio: float | None) -> np.ndarray:
    """(M x 2) rows (source, target) of nearest neighbours in feature space, mutual and ratio-tested as asked."""
    if len(source) == 0 or len(target) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    k = 2 if ratio is not None and len(target) >= 2 else 1
    distances, nearest = cKDTree(target).query(source, k=k, workers=-1)
    if k == 2:
        keep = distances[:, 0] < ratio * distances[:, 1]
        nearest = nearest[:, 0]
    else:
        keep = np.ones(len(source), dtype=bool)
    if mutual:
        _, back = cKDTree(source).query(target, k=1, workers=-1)
        keep &= back[nearest] == np.arange(len(source))
    rows = np.flatnonzero(keep)
    return np.stack([rows, nearest[rows]], axis=1).astype(np.int64)


# RANSAC ----------------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _distance(points, i, j):
    d0, d1, d2 = points[i, 0] - points[j, 0], points[i, 1] - points[j, 1], points[i, 2] - points[j, 2]
    return np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(cache=True)
def _kabsch3(a, b):
    """R, t mapping the three rows of ``a`` onto those of ``b`` (least squares), ok False for a degenerate sample."""
    ma = (a[0] + a[1] + a[2]) / 3.0
    mb = (b[0] + b[1] + b[2]) / 3.0
    h = np.zeros((3, 3))
    for i in range(3):
        for r in range(3):
            for c in range(3):
                h[r, c] += (a[i, r] - ma[r]) * (b[i, c] - mb[c])
    rotation, translation, failure = try_fit_from_moments(ma, mb, h)
    return rotation, translation, failure == FITTED


@njit(cache=True)
def _count_inliers(src, dst, rotation, translation, squared_threshold):
    count = 0
    for i in range(src.shape[0]):
        x = src[i]
        e0 = rotation[0, 0] * x[0] + rotation[0, 1] * x[1] + rotation[0, 2] * x[2] + translation[0] - dst[i, 0]
        e1 = rotation[1, 0] * x[0] + rotation[1, 1] * x[1] + rotation[1, 2] * x[2] + translation[1] - dst[i, 1]
        e2 = rotation[2, 0] * x[0] + rotation[2, 1] * x[1] + rotation[2, 2] * x[2] + translation[2] - dst[i, 2]
        if e0 * e0 + e1 * e1 + e2 * e2 < squared_threshold:
            count += 1
    return count


@njit(cache=True)
def _ransac(src, dst, threshold, edge_ratio, max_iterations, confidence, seed):
    """(best rotation, translation, inlier count, iterations, valid hypotheses) of seeded 3-point RANSAC."""
    np.random.seed(seed)
    n = src.shape[0]
    squared = threshold * threshold
    best_r, best_t, best = np.eye(3), np.zeros(3), 0
    a = np.empty((3, 3))
    b = np.empty((3, 3))
    idx = np.empty(3, np.int64)
    needed = max_iterations
    iteration = 0
    hypotheses = 0
    log_miss = np.log(1.0 - confidence)
    while iteration < needed:
        iteration += 1
        idx[0] = np.random.randint(n)
        idx[1] = np.random.randint(n - 1)
        if idx[1] >= idx[0]:
            idx[1] += 1
        idx[2] = np.random.randint(n - 2)
        low, high = min(idx[0], idx[1]), max(idx[0], idx[1])
        if idx[2] >= low:
            idx[2] += 1
        if idx[2] >= high:
            idx[2] += 1
        for r in range(3):
            a[r] = src[idx[r]]
            b[r] = dst[idx[r]]
        ok = True
        for p in range(3):  # edge lengths agree (Open3D's CorrespondenceCheckerBasedOnEdgeLength)
            q = (p + 1) % 3
            ls = _distance(a, p, q)
            ld = _distance(b, p, q)
            if ls < edge_ratio * ld or ld < edge_ratio * ls:
                ok = False
                break
        if not ok:
            continue
        rotation, translation, fitted = _kabsch3(a, b)
        if not fitted:
            continue
        for r in range(3):  # the sample itself lands within the threshold (CorrespondenceCheckerBasedOnDistance)
            if np.sum((rotation @ a[r] + translation - b[r]) ** 2) >= squared:
                ok = False
                break
        if not ok:
            continue
        hypotheses += 1
        count = _count_inliers(src, dst, rotation, translation, squared)
        if count > best:
            best, best_r, best_t = count, rotation, translation
            ratio = count / n
            hit = ratio * ratio * ratio
            if hit >= 1.0:
                needed = iteration
            elif hit > 0.0:
                estimate = log_miss / np.log(1.0 - hit)
                if estimate < needed:
                    needed = max(iteration, int(np.ceil(estimate)))
    return best_r, best_t, best, iteration, hypotheses


def _numba_seed(seed: int) -> int:
    """A 32-bit seed for numba's generator (np.random.seed there takes no more), drawn from any seed >= 0."""
    return int(np.random.SeedSequence(int(seed)).generate_state(1)[0])


# compatibility pruning and GNC -------------------------------------------------------------------------------
@njit(cache=True)
def _compatibility(src, dst, bound):
    """The compatibility graph (dense n x n) and each vertex's degree.

    Correspondences i and j are compatible when their pairwise distances in the
    two clouds differ by at most ``bound``: a rigid motion keeps distances.
    """
    n = src.shape[0]
    adjacent = np.zeros((n, n), np.bool_)
    degree = np.zeros(n, np.int64)
    for i in range(n):
        for j in range(i + 1, n):
            if abs(_distance(src, i, j) - _distance(dst, i, j)) <= bound:
                adjacent[i, j] = adjacent[j, i] = True
                degree[i] += 1
                degree[j] += 1
    return adjacent, degree


@njit(cache=True)
def _core_numbers(adjacent, degree):
    """Each vertex's core number, peeling the vertex of least degree one at a time (O(n^2) on the dense graph)."""
    n = adjacent.shape[0]
    degree = degree.copy()
    removed = np.zeros(n, np.bool_)
    core = np.zeros(n, np.int64)
    k = 0
    for _ in range(n):
        v, least = -1, n + 1
        for i in range(n):
            if not removed[i] and degree[i] < least:
                v, least = i, degree[i]
        k = max(k, least)
        core[v] = k
        removed[v] = True
        for u in range(n):
            if adjacent[v, u] and not removed[u]:
                degree[u] -= 1
    return core


@njit(cache=True)
def _greedy_clique(adjacent, order, starts, budget):
    """The largest of up to ``starts`` greedy cliques: from each of the first vertices of ``order``, add every
    vertex of ``order`` compatible with all chosen so far.  Membership mask.

    Tries stop early once ``budget`` adjacency look-ups are spent (after the
    first try), so a large inlier-rich graph costs a bounded time; the count
    is deterministic, so is the answer.
    """
    n = adjacent.shape[0]
    best = np.zeros(n, np.bool_)
    best_size = 0
    members = np.empty(n, np.int64)
    work = 0
    for s in range(min(starts, n)):
        if s > 0 and work > budget:
            break
        first = order[s]
        size = 1
        members[0] = first
        for q in range(n):
            v = order[q]
            if v == first:
                continue
            ok = True
            for m in range(size):
                work += 1
                if not adjacent[v, members[m]]:
                    ok = False
                    break
            if ok:
                members[size] = v
                size += 1
        if size > best_size:
            best_size = size
            best[:] = False
            for m in range(size):
                best[members[m]] = True
    return best


def prune_correspondences(src, dst, bound, starts: int = 1000, budget: int = 200_000_000) -> tuple[np.ndarray, str]:
    """(mask, words): the correspondences of a large clique of the compatibility graph (TEASER++ takes the maximum
    clique; this a greedy approximation): from each of the first ``starts`` vertices of the maximum k-core (by core
    number, then degree), greedily, the largest found within ``budget`` adjacency look-ups."""
    adjacent, degree = _compatibility(np.ascontiguousarray(src), np.ascontiguousarray(dst), float(bound))
    core = _core_numbers(adjacent, degree)
    k = int(core.max()) if len(core) else 0
    order = np.lexsort((-degree, -core)).astype(np.int64)
    clique = _greedy_clique(adjacent, order, min(starts, int(np.count_nonzero(core == k))), budget)
    return clique, (f"max {k}-core of the compatibility graph: {int(np.count_nonzero(core == k))} correspondences, "
                    f"a greedy clique in it: {int(np.count_nonzero(clique))}; ")


def _gnc_tls(src, dst, bound, factor, max_iterations, tolerance):
    """GNC-TLS (Yang et al. 2020): (R, t, weights, iterations, settled); raises DegenerateCorrespondences."""
    weights = np.ones(len(src))
    rotation, translation = best_fit_transform(src, dst)
    squared_bound = bound * bound
    residuals = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1)
    largest = float(residuals.max())
    if largest <= squared_bound:  # every correspondence an inlier already
        return rotation, translation, weights, 1, True
    mu = squared_bound / max(2.0 * largest - squared_bound, 1e-300)
    for iteration in range(1, max_iterations + 1):
        upper = (mu + 1.0) / mu * squared_bound
        lower = mu / (mu + 1.0) * squared_bound
        with np.errstate(divide="ignore"):
            middle = bound * np.sqrt(mu * (mu + 1.0)) / np.sqrt(residuals) - mu
        new = np.where(residuals >= upper, 0.0, np.where(residuals <= lower, 1.0, middle))
        new = np.clip(np.nan_to_num(new, nan=1.0, posinf=1.0), 0.0, 1.0)
        change = float(np.abs(new - weights).max())
        weights = new
        rotation, translation = best_fit_transform(src, dst, weights)
        residuals = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1)
        if change < tolerance:
            return rotation, translation, weights, iteration, True
        mu *= factor
    return rotation, translation, weights, max_iterations, False


# shared registration frame ----------------------------------------------------------------------------------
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
        "doc": "voxel edge for downsampling, in target units (None: voxel_size_rel x the target's diagonal)"})
    voxel_size_rel: float = attrs.field(default=0.01, validator=open_unit_interval, metadata={
        "doc": "voxel edge as a fraction of the target's bounding-box diagonal, when voxel_size is None"})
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

    def voxel(self, target: PointCloud) -> float:
        return float(self.voxel_size) if self.voxel_size is not None else self.voxel_size_rel * target.diagonal

    def threshold(self, voxel: float) -> float:
        if self.max_correspondence_distance is not None:
            return float(self.max_correspondence_distance)
        return self.distance_voxels * voxel

    def estimate(self, src, dst, threshold):  # pragma: no cover - overridden
        raise NotImplementedError

    def register(self, source: PointCloud, target: PointCloud, initial: RigidTransform,
                 index: BuiltIndex | None) -> RegistrationResult:
        start = time.perf_counter()
        voxel = self.voxel(target)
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
        distances, _ = cKDTree(b.points).query(a.points @ rotation.T + translation,
                                               distance_upper_bound=threshold, workers=-1)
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
        """Register the tiny warm-up cloud against a moved copy, compiling every kernel (regpipe.warmup)."""
        from regpipe.warmup import moved, tiny_cloud

        cloud = tiny_cloud()
        short = attrs.evolve(self, voxel_size=None, voxel_size_rel=0.05, max_correspondence_distance=None,
                             max_iterations=200)
        short.register(cloud, PointCloud(moved(cloud, 40.0, 0.1)), RigidTransform.identity(), None)


@attrs.frozen(kw_only=True)
class FPFHRansac(CoarseRegistrar):
    """Global registration by RANSAC over FPFH correspondences (3-point samples, edge-length and distance checks).

    Seeded: the same seed gives the same estimate.  Stops with ``confidence``
    when the best inlier ratio makes further samples pointless, else after
    ``max_iterations`` samples; the best hypothesis's inliers are then fitted
    in closed form (Kabsch).
    """

    max_iterations: int = attrs.field(default=100_000, validator=at_least_one, metadata={
        "doc": "most 3-correspondence samples"})
    confidence: float = attrs.field(default=0.999, validator=fraction_below_one, metadata={
        "doc": "stop once a sample of inliers only would have been drawn with this probability"})
    edge_length_ratio: float = attrs.field(default=0.9, validator=fraction_below_one, metadata={
        "doc": "a sample's pairwise distances in the two clouds must agree within this ratio"})
    seed: int = attrs.field(default=0, validator=seed_value, metadata={"doc": "random seed of the sampling"})

    def estimate(self, src, dst, threshold):
        rotation, translation, best, iterations, hypotheses = _ransac(
            np.ascontiguousarray(src), np.ascontiguousarray(dst), float(threshold), float(self.edge_length_ratio),
            int(self.max_iterations), float(self.confidence), _numba_seed(self.seed))
        if best == 0:
            raise DegenerateCorrespondences(f"no sample of {iterations} passed the edge-length and distance checks")
        inliers = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1) < threshold * threshold
        rotation, translation = best_fit_transform(src[inliers], dst[inliers])
        inliers = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1) < threshold * threshold
        reason = CONFIDENCE if iterations < self.max_iterations else StopReason.MAX_ITERATIONS.value
        return rotation, translation, inliers, iterations, reason, (
            f"{best} inliers of the best sample, {hypotheses} hypotheses scored in {iterations} samples")


@attrs.frozen(kw_only=True)
class FPFHGNC(CoarseRegistrar):
    """Global registration by graduated non-convexity on truncated least squares (GNC-TLS) over FPFH correspondences.

    Optionally (``prune``) only a large clique of the pairwise-distance
    compatibility graph enters (greedy, inside its maximum k-core).  Deterministic: no sampling.  Stops with
    ``weights-settled`` when no weight changes by ``weight_tolerance``.
    """

    prune: bool = attrs.field(default=True, validator=attrs.validators.instance_of(bool), metadata={
        "doc": "keep only a large clique (greedy, in the max k-core) of the pairwise-distance compatibility graph"})
    max_prune: int = attrs.field(default=10_000, validator=at_least_one, metadata={
        "doc": "most correspondences the compatibility graph is built on (n^2 memory; beyond: an even stride)"})
    gnc_factor: float = attrs.field(default=1.4, validator=_more_than_one, metadata={
        "doc": "growth of the GNC control parameter mu each iteration"})
    max_iterations: int = attrs.field(default=1000, validator=at_least_one, metadata={"doc": "most GNC iterations"})
    weight_tolerance: float = attrs.field(default=1e-6, validator=positive, metadata={
        "doc": "stop when no weight changes by this much"})

    def estimate(self, src, dst, threshold):
        chosen = np.arange(len(src))
        detail = ""
        if self.prune:
            if len(chosen) > self.max_prune:  # an even stride through them, deterministic
                chosen = chosen[:: -(-len(chosen) // self.max_prune)]
            members, detail = prune_correspondences(src[chosen], dst[chosen], 2.0 * float(threshold))
            chosen = chosen[members]
        if len(chosen) < MIN_CORRESPONDENCES:
            raise DegenerateCorrespondences(detail + "too few compatible correspondences")
        rotation, translation, weights, iterations, settled = _gnc_tls(
            src[chosen], dst[chosen], float(threshold), float(self.gnc_factor), int(self.max_iterations),
            float(self.weight_tolerance))
        inliers = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1) < threshold * threshold
        reason = WEIGHTS_SETTLED if settled else StopReason.MAX_ITERATIONS.value
        return rotation, translation, inliers, iterations, reason, (
            f"{detail}{int(np.count_nonzero(weights > 0.5))} GNC inliers after {iterations} iterations")


@hookimpl
def regpipe_components():
    return [
        Component("registrar", "fpfh-ransac", FPFHRansac),
        Component("registrar", "fpfh-gnc", FPFHGNC),
    ]
