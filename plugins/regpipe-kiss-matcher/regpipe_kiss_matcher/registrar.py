"""KISS-Matcher (Lim et al. 2025) for one pair of clouds: global registration from scratch.

KISS-Matcher voxelises both clouds, describes them with its Faster-PFH
features, matches the features, prunes the matches graph-theoretically (ROBIN,
maximum core) and solves for the pose robustly (GNC-TLS rotation, or Quatro,
then component-wise translation).  It ignores ``initial`` and the pipeline's
index.

The library's lengths are all multiples of its voxel size, but it also has two
absolute limits meant for LiDAR maps in metres: it refuses voxels under 5 mm,
and clamps its noise bounds to 1 m (printing a warning on stdout).  So the
adapter hands it both clouds in units of the voxel edge (centred on the
target's bounding-box centre, divided by ``voxel_size``), with clamping off, and
maps the estimate back: the same registration at any scale, a Bunny's
millimetres as a city block's metres.
"""

from __future__ import annotations

import attrs
import kiss_matcher
import numpy as np
from regpipe import InputError, PointCloud, RegistrationResult, RigidTransform
from regpipe.kit import at_least_one, open_unit_interval, positive

NOTES = (
    "KISS-Matcher returns only the pose and its counts: its stages run once, so there is no iteration count or "
    "history. Fitness and inlier rmse are measured by the adapter: source points whose nearest target point lies "
    "within max_correspondence_distance at the estimate."
)

#: KISS-Matcher takes the correspondence limit as a C int: larger values would overflow in the binding.
C_INT_MAX = 2**31 - 1
#: KISS-Matcher packs each voxel index into 21 bits: coordinates / voxel size must stay within +-2^20 of 0.
MAX_VOXEL_INDEX = 2.0**20 - 2
#: Voxels each cloud needs at least that have 3 others within the normal radius: KISS-Matcher computes a normal
#: and a feature only at such points, and crashes the process (a segmentation fault) when hardly any have one.
MIN_FEATURE_POINTS = 10
#: Smallest parameters KISS-Matcher survives, found by trying (the Bunny's scans 45 -> 0 and libpointmatcher's
#: scans 1 -> 0): a feature radius of 0.25 voxels, a linearity threshold of 0.01, noise bounds of 1e-50 voxels
#: crash the process (SIGSEGV, SIGSEGV, SIGABRT on "noise_bound != 0"); these bounds keep a margin.
MIN_FPFH_R_GAIN = 1.0  # a feature radius of at least one voxel
MIN_THR_LINEARITY = 0.1
MIN_NOISE_BOUND_GAIN = 1e-3  # a thousandth of a voxel


def _at_least(bound: float):
    def check(instance, attribute, value) -> None:
        if value < bound:
            raise ValueError(f"parameter {attribute.name!r} must be >= {bound:g} (smaller values crash KISS-Matcher), "
                             f"got {value!r}")
    return check


def _at_most_robin_gain(instance, attribute, value) -> None:
    positive(instance, attribute, value)
    _at_least(MIN_NOISE_BOUND_GAIN)(instance, attribute, value)
    if value > instance.robin_noise_bound_gain:
        raise ValueError(f"parameter {attribute.name!r} must be <= robin_noise_bound_gain "
                         f"({instance.robin_noise_bound_gain!r}), got {value!r}")


@attrs.frozen
class KissMatcher:
    """KISS-Matcher's global registration: Faster-PFH matches, ROBIN pruning, a GNC (or Quatro) robust solver.

    Ignores ``initial``: the pose is estimated from scratch, for a comparison
    with local methods or to initialise them.
    """

    voxel_size: float | None = attrs.field(
        default=None, validator=positive,
        metadata={"doc": "voxel edge, the unit of every other length (None: voxel_size_rel x target diagonal)"},
    )
    voxel_size_rel: float = attrs.field(
        default=0.01, validator=open_unit_interval,
        metadata={"doc": "voxel edge as a fraction of the target's bounding-box diagonal, when voxel_size is None"},
    )
    use_quatro: bool = attrs.field(
        default=False, validator=attrs.validators.instance_of(bool),
        metadata={"doc": "Quatro's rotation solver instead of GNC-TLS: for motions mostly about the z axis"},
    )
    thr_linearity: float = attrs.field(
        default=1.0, validator=[open_unit_interval, _at_least(MIN_THR_LINEARITY)],
        metadata={"doc": "drop keypoints whose neighbourhood is more linear than this (1.0: keep all; at least 0.1)"},
    )
    num_max_corr: int = attrs.field(
        default=5000, validator=[at_least_one, attrs.validators.le(C_INT_MAX)],
        metadata={"doc": "most feature matches kept for pruning"},
    )
    normal_r_gain: float = attrs.field(
        default=3.0, validator=positive, metadata={"doc": "normal radius, in voxels"}
    )
    fpfh_r_gain: float = attrs.field(
        default=5.0, validator=[positive, _at_least(MIN_FPFH_R_GAIN)],
        metadata={"doc": "Faster-PFH feature radius, in voxels (at least 1)"}
    )
    robin_noise_bound_gain: float = attrs.field(
        default=1.0, validator=[positive, _at_least(MIN_NOISE_BOUND_GAIN)],
        metadata={"doc": "noise bound of ROBIN's pruning, in voxels (at least 1e-3)"}
    )
    solver_noise_bound_gain: float = attrs.field(
        default=0.75, validator=_at_most_robin_gain,
        metadata={"doc": "noise bound of the robust solver, in voxels (at most robin_noise_bound_gain)"},
    )
    max_correspondence_distance: float | None = attrs.field(
        default=None, validator=positive,
        metadata={"doc": "inlier distance of the reported fitness and rmse only (None: 1.5 x voxel)"},
    )

    uses_index = False  # a global method: KISS-Matcher builds its own KD-trees, and `initial` is ignored

    def register(self, source: PointCloud, target: PointCloud, initial: RigidTransform, index) -> RegistrationResult:
        source.require(3, "kiss-matcher (source)")
        target.require(3, "kiss-matcher (target)")
        voxel = float(self.voxel_size) if self.voxel_size is not None else self.voxel_size_rel * target.diagonal
        if not voxel > 0:  # the relative default on a target whose points all coincide
            raise InputError("kiss-matcher: the target spans no space (its diagonal is 0): give voxel_size, "
                             "or other clouds")
        centre = 0.5 * (target.points.min(axis=0) + target.points.max(axis=0))
        reach = max(float(np.abs(source.points - centre).max()), float(np.abs(target.points - centre).max()))
        if not reach / voxel < MAX_VOXEL_INDEX:
            raise InputError(f"kiss-matcher: voxel_size {voxel:.3g} is too small for clouds reaching {reach:.3g} "
                             f"from the target's centre: its voxel indices would overflow KISS-Matcher's 32-bit "
                             f"grid (use at least {reach / MAX_VOXEL_INDEX:.3g})")
        distance = 1.5 * voxel if self.max_correspondence_distance is None else float(self.max_correspondence_distance)

        config = kiss_matcher.KISSMatcherConfig(
            voxel_size=1.0, use_voxel_sampling=True, use_quatro=self.use_quatro, thr_linearity=self.thr_linearity,
            num_max_corr=self.num_max_corr, normal_r_gain=self.normal_r_gain, fpfh_r_gain=self.fpfh_r_gain,
            robin_noise_bound_gain=self.robin_noise_bound_gain, solver_noise_bound_gain=self.solver_noise_bound_gain,
            enable_noise_bound_clamping=False,  # in voxel units, its 1 m clamp would mean 1 voxel
        )
        scaled_source = ((source.points - centre) / voxel).astype(np.float32)
        scaled_target = ((target.points - centre) / voxel).astype(np.float32)
        featured = [_feature_points(points, self.normal_r_gain) for points in (scaled_source, scaled_target)]
        if min(featured) < MIN_FEATURE_POINTS:
            return _failed("too-few-points", (
                f"{featured[0]} source and {featured[1]} target voxels of {voxel:.3g} have 3 others within the normal "
                f"radius; KISS-Matcher needs at least {MIN_FEATURE_POINTS} each (a smaller voxel_size, or denser "
                f"clouds). {NOTES}"))
        matcher = kiss_matcher.KISSMatcher(config)
        solution = matcher.estimate(scaled_source, scaled_target)
        kept_source, kept_target = (len(points) for points in matcher.get_processed_input_clouds())
        counts = (
            f"{kept_source} source and {kept_target} target points after the {voxel:.3g} voxel grid; "
            f"{len(matcher.get_initial_correspondences())} feature matches, "
            f"{len(matcher.get_final_correspondences())} after pruning, "
            f"{matcher.get_num_rotation_inliers()} rotation and {matcher.get_num_final_inliers()} final inliers."
        )
        rotation = np.asarray(solution.rotation, dtype=np.float64)
        translation = np.asarray(solution.translation, dtype=np.float64).reshape(3)
        if not solution.valid or matcher.get_num_final_inliers() < 3:
            return _failed("no-solution", f"KISS-Matcher found no valid solution. {counts} {NOTES}")
        if not (np.isfinite(rotation).all() and np.isfinite(translation).all()):
            return _failed("degenerate-correspondences", f"KISS-Matcher's estimate is not finite. {counts} {NOTES}")
        rotation = _nearest_rotation(rotation)
        # in voxel units: (y - c) / v = R (x - c) / v + t'  =>  y = R x + v t' + c - R c
        transform = RigidTransform.from_rotation_translation(rotation, voxel * translation + centre - rotation @ centre)
        from scipy.spatial import cKDTree  # here, not at import: scipy.spatial takes 0.3-0.5 s to import

        distances, _ = cKDTree(target.points).query(transform.apply(source.points), distance_upper_bound=distance)
        inliers = distances[np.isfinite(distances)]
        return RegistrationResult(
            transform=transform, converged=True, iterations=None, fitness=len(inliers) / len(source),
            inlier_rmse=float(np.sqrt(np.mean(inliers**2))) if len(inliers) else 0.0,
            stop_reason="solved", notes=f"{counts} {NOTES}",
        )


def _feature_points(points: np.ndarray, radius: float) -> int:
    """How many occupied unit voxels have at least 3 others within ``radius`` (voxel centres; a conservative guess
    at the points KISS-Matcher can compute a normal at)."""
    voxels = np.unique(np.floor(points), axis=0)
    if len(voxels) < 4:
        return 0
    from scipy.spatial import cKDTree  # here, not at import: scipy.spatial takes 0.3-0.5 s to import

    tree = cKDTree(voxels + 0.5)
    neighbours = tree.query_ball_point(voxels + 0.5, r=max(radius - 3**0.5, 0.0), return_length=True)  # self included
    return int(np.count_nonzero(neighbours >= 4))


def _nearest_rotation(matrix: np.ndarray) -> np.ndarray:
    """The rotation nearest KISS-Matcher's (SVD), so that round-off never makes the result non-rigid."""
    u, _, vt = np.linalg.svd(matrix)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def _failed(reason: str, notes: str) -> RegistrationResult:
    return RegistrationResult(transform=RigidTransform.identity(), converged=False, iterations=None, fitness=0.0,
                              inlier_rmse=0.0, stop_reason=reason, notes=notes)
