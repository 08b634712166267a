"""fpfh-ransac and fpfh-gnc: global registration from any pose, then exact after icp-plane; degenerate input."""

import numpy as np
import pytest

import regpipe
from regpipe import PointCloud, RigidTransform, SpecError
from regpipe.builtins.coarse.base import CONFIDENCE, WEIGHTS_SETTLED
from regpipe.builtins.coarse.ransac import FPFHRansac
from regpipe.testing import check_registrar
from regpipe.testing.fixtures import bunny_subset

COARSE = ["fpfh-ransac", "fpfh-gnc"]
FAILURES = {"too-few-correspondences", "degenerate-correspondences"}


def turned(angle_deg: float, seed: int, diagonal: float) -> RigidTransform:
    """``angle_deg`` about a random axis, and a random shift of about 20% of ``diagonal``."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    return RigidTransform.from_rotvec(np.deg2rad(angle_deg) * axis / np.linalg.norm(axis),
                                      0.2 * diagonal * rng.normal(size=3) / np.sqrt(3))


def coarse(spec, source, target):
    # no index, and an initial pose far from the truth: a coarse registrar uses neither
    return regpipe.create("registrar", spec).register(source, target, RigidTransform.from_rotvec([0.0, 2.0, 0.0]),
                                                      None)


def refine(source, target, initial, spec="icp-plane"):
    built = regpipe.create("index", "kdtree").build(target.points)
    return regpipe.create("registrar", spec).register(source, target, initial, built)


def errors(estimate: RigidTransform, truth: RigidTransform, source: PointCloud):
    """(rotation error in degrees, translation error at the source centroid, target units)."""
    centre = source.points.mean(axis=0)
    return (estimate @ truth.inverse()).angle_deg, float(np.linalg.norm(estimate.apply(centre[None])[0]
                                                                         - truth.apply(centre[None])[0]))


@pytest.fixture(scope="module")
def subset():
    """The Bunny subset, every third point voxel-downsampled (9,613 points)."""
    return regpipe.create("sampler", "voxel(size=0.002)").sample(bunny_subset(step=3), None)


@pytest.fixture(scope="module")
def scan():
    return regpipe.datasets.load("stanford-bunny-scans/bun000")


@pytest.mark.parametrize("spec", COARSE)
@pytest.mark.parametrize("angle, seed", [(90.0, 1), (150.0, 2), (179.0, 3)])
def test_moved_copy_from_any_rotation(spec, angle, seed, subset):
    truth = turned(angle, seed, subset.diagonal)
    target = subset.transformed(truth)
    result = coarse(spec, subset, target)
    assert result.stop_reason in (CONFIDENCE, WEIGHTS_SETTLED), result.notes
    assert result.converged
    rotation, shift = errors(result.transform, truth, subset)
    voxel = 0.01 * target.diagonal
    assert rotation < 2.0 and shift < voxel, (rotation, shift, result.notes)
    assert "correspondences" in result.notes and "inliers" in result.notes
    fine = refine(subset, target, result.transform)
    assert fine.converged, fine.stop_reason
    rotation, shift = errors(fine.transform, truth, subset)
    assert rotation < 1e-6 and shift < 1e-8 * subset.diagonal


@pytest.mark.parametrize("spec", COARSE)
def test_moved_scan_copy(spec, scan):
    truth = turned(135.0, 7, scan.diagonal)
    target = scan.transformed(truth)
    result = coarse(spec, scan, target)
    rotation, shift = errors(result.transform, truth, scan)
    assert rotation < 2.0 and shift < 0.01 * scan.diagonal, (rotation, shift, result.notes)
    fine = refine(scan, target, result.transform)
    rotation, shift = errors(fine.transform, truth, scan)
    assert rotation < 1e-6 and shift < 1e-8 * scan.diagonal


@pytest.mark.parametrize("spec", COARSE)
def test_real_scan_pair_from_a_large_rotation(spec):
    """bun045 -> bun000, the source first turned by 160 degrees: within 5 degrees, then icp-plane within 1."""
    source = regpipe.datasets.load("stanford-bunny-scans/bun045")
    target = regpipe.datasets.load("stanford-bunny-scans/bun000")
    motion = turned(160.0, 11, target.diagonal)
    moved = source.transformed(motion)
    truth = regpipe.datasets.relative_pose("bun045", "bun000") @ motion.inverse()
    result = coarse(spec, moved, target)
    rotation, _ = errors(result.transform, truth, moved)
    assert rotation < 5.0, (rotation, result.notes)
    fine = refine(moved, target, result.transform, "icp-plane(max_correspondence_distance=0.01)")
    rotation, shift = errors(fine.transform, truth, moved)
    assert rotation < 1.0 and shift < 0.01 * target.diagonal


@pytest.mark.slow  # several coarse registrations
def test_far_from_the_origin(subset):
    far = PointCloud(subset.points + 1e6)
    truth = turned(120.0, 5, far.diagonal)
    for spec in COARSE:
        result = coarse(spec, far, far.transformed(truth))
        rotation, shift = errors(result.transform, truth, far)
        assert rotation < 2.0 and shift < 0.01 * far.diagonal, (spec, rotation, shift)


@pytest.mark.slow  # several coarse registrations
def test_seeded_ransac_is_deterministic(subset):
    target = subset.transformed(turned(100.0, 4, subset.diagonal))
    first = coarse("fpfh-ransac(seed=3)", subset, target)
    again = coarse("fpfh-ransac(seed=3)", subset, target)
    assert np.array_equal(first.transform.matrix, again.transform.matrix)
    assert first.iterations == again.iterations and first.notes.split(";")[:2] == again.notes.split(";")[:2]
    other = coarse("fpfh-ransac(seed=4)", subset, target)
    assert (other.transform @ first.transform.inverse()).angle_deg < 2.0


@pytest.mark.slow  # several coarse registrations
def test_gnc_is_deterministic_without_pruning_too(subset):
    truth = turned(170.0, 6, subset.diagonal)
    target = subset.transformed(truth)
    a, b = coarse("fpfh-gnc(prune=False)", subset, target), coarse("fpfh-gnc(prune=False)", subset, target)
    assert np.array_equal(a.transform.matrix, b.transform.matrix)
    assert errors(a.transform, truth, subset)[0] < 2.0
    assert "compatibility graph" in coarse("fpfh-gnc", subset, target).notes and "compatibility" not in a.notes


@pytest.mark.slow  # several coarse registrations
def test_options(subset):
    """Lowe's ratio test, no mutual filter, an absolute voxel and threshold: still the motion."""
    truth = turned(150.0, 8, subset.diagonal)
    target = subset.transformed(truth)
    for spec in ["fpfh-ransac(ratio=0.9, mutual=False)", "fpfh-gnc(ratio=0.9)",
                 "fpfh-ransac(voxel_size=0.003, max_correspondence_distance=0.004)", "fpfh-gnc(voxel_size=0.003)"]:
        result = coarse(spec, subset, target)
        assert errors(result.transform, truth, subset)[0] < 2.0, (spec, result.notes)


def _sphere(n, seed):
    points = np.random.default_rng(seed).normal(size=(n, 3))
    return PointCloud(points / np.linalg.norm(points, axis=1, keepdims=True))


def _plane(n, seed):
    return PointCloud(np.c_[np.random.default_rng(seed).uniform(size=(n, 2)), np.zeros(n)])


@pytest.mark.parametrize("spec", COARSE)
@pytest.mark.parametrize("name, source, target", [
    ("all points equal", PointCloud(np.ones((50, 3))), PointCloud(np.ones((50, 3)))),
    ("two points", PointCloud(np.eye(3)[:2]), PointCloud(np.eye(3)[:2])),
    ("a line", PointCloud(np.outer(np.linspace(0, 1, 60), [1.0, 2.0, 3.0])),
     PointCloud(np.outer(np.linspace(0, 1, 60), [1.0, 2.0, 3.0]))),
    ("a plane", _plane(3000, 1), _plane(3000, 2)),
    ("a sphere", _sphere(3000, 1), _sphere(3000, 2)),
])
def test_degenerate_inputs_stop_with_a_reason(spec, name, source, target):
    result = coarse(spec, source, target)
    assert result.stop_reason in FAILURES, (name, result.stop_reason, result.notes)
    assert not result.converged and result.notes
    assert np.isfinite(result.transform.matrix).all()
    assert np.isfinite(result.fitness) and np.isfinite(result.inlier_rmse)


@pytest.mark.parametrize("spec", [
    "fpfh-ransac(voxel_size=-1)", "fpfh-ransac(voxel_size_rel=0)", "fpfh-ransac(voxel_size_rel=2)",
    "fpfh-ransac(ratio=1.5)", "fpfh-ransac(confidence=1)", "fpfh-ransac(edge_length_ratio=0)",
    "fpfh-ransac(seed=-1)", "fpfh-ransac(max_iterations=0)", "fpfh-ransac(orientation='sideways')",
    "fpfh-ransac(feature_radius_voxels=0)", "fpfh-ransac(prune=True)", "fpfh-gnc(gnc_factor=1)",
    "fpfh-gnc(weight_tolerance=0)", "fpfh-gnc(max_correspondence_distance=-0.1)", "fpfh-gnc(seed=1)",
    "fpfh-gnc(feature_neighbours=0)",
])
def test_bad_parameters_are_spec_errors(spec):
    with pytest.raises(SpecError):
        regpipe.create("registrar", spec)


@pytest.mark.parametrize("spec", COARSE)
def test_conformance(spec):
    check_registrar(spec)


@pytest.mark.parametrize("spec", COARSE)
def test_in_a_pipeline_without_an_index(spec, subset):
    truth = turned(120.0, 9, subset.diagonal)
    report = regpipe.Pipeline(registrar=spec).run(subset, subset.transformed(truth), ground_truth=truth)
    assert report.timings.index_build_s < 1e-3  # no index built (uses_index = False)
    assert report.error.rotation_deg < 2.0


def test_warm_up_and_no_index_flag():
    for spec in COARSE:
        registrar = regpipe.create("registrar", spec)
        assert registrar.uses_index is False
        registrar.warm_up()
    assert FPFHRansac().max_iterations == 100_000 and FPFHRansac().confidence == 0.999


@pytest.mark.parametrize("spec", COARSE)
def test_low_overlap_pair(spec):
    """bun000 -> bun270 (33% overlap, about 4% of the feature matches right): still within 5 degrees."""
    source = regpipe.datasets.load("stanford-bunny-scans/bun000")
    target = regpipe.datasets.load("stanford-bunny-scans/bun270")
    motion = turned(120.0, 12, target.diagonal)
    moved = source.transformed(motion)
    truth = regpipe.datasets.relative_pose("bun000", "bun270") @ motion.inverse()
    result = coarse(spec, moved, target)
    assert errors(result.transform, truth, moved)[0] < 5.0, result.notes


def test_pruning_keeps_the_inliers_among_many_outliers():
    from regpipe.builtins.coarse.gnc import prune_correspondences

    rng = np.random.default_rng(5)
    src = rng.uniform(size=(400, 3))
    truth = turned(140.0, 13, 1.0)
    dst = truth.apply(src) + rng.normal(scale=0.002, size=src.shape)
    outliers = rng.random(400) < 0.9
    dst[outliers] = rng.uniform(size=(int(outliers.sum()), 3))
    kept, words = prune_correspondences(src, dst, 0.02)
    assert "clique" in words
    assert np.count_nonzero(kept & ~outliers) >= 0.9 * np.count_nonzero(~outliers)
    assert np.count_nonzero(kept & outliers) <= 2


def _reference_ransac(src, dst, threshold, edge_ratio, confidence, draws, max_iterations):
    """fpfh-ransac's sampling loop in numpy, from the same uniform draws: (iterations, best, hypotheses, R, t)."""
    from regpipe.kit import best_fit_transform

    n, best, hypotheses, needed, iteration = len(src), 0, 0, max_iterations, 0
    best_r, best_t = np.eye(3), np.zeros(3)
    for u in draws:
        if iteration >= needed:
            break
        iteration += 1
        i0 = min(int(u[0] * n), n - 1)
        i1 = min(int(u[1] * (n - 1)), n - 2)
        i1 += i1 >= i0
        i2 = min(int(u[2] * (n - 2)), n - 3)
        i2 += i2 >= min(i0, i1)
        i2 += i2 >= max(i0, i1)
        rows = [i0, i1, i2]
        assert len(set(rows)) == 3
        a, b = src[rows], dst[rows]
        edges = [(np.linalg.norm(a[p] - a[(p + 1) % 3]), np.linalg.norm(b[p] - b[(p + 1) % 3])) for p in range(3)]
        if any(ls < edge_ratio * ld or ld < edge_ratio * ls for ls, ld in edges):
            continue
        r, t = best_fit_transform(a, b)
        if np.any(np.sum((a @ r.T + t - b) ** 2, axis=1) >= threshold ** 2):
            continue
        hypotheses += 1
        count = int(np.sum(np.sum((src @ r.T + t - dst) ** 2, axis=1) < threshold ** 2))
        if count > best:
            best, best_r, best_t = count, r, t
            hit = (count / n) ** 3
            if hit >= 1.0:
                needed = iteration
            elif np.log(1 - confidence) / np.log(1 - hit) < needed:
                needed = max(iteration, int(np.ceil(np.log(1 - confidence) / np.log(1 - hit))))
    return iteration, best, hypotheses, best_r, best_t


def test_ransac_kernel_agrees_with_a_numpy_reference():
    """The C sampling loop draws the same rows, keeps the same hypotheses and stops where numpy's version does."""
    from regpipe.builtins.coarse import _ransac

    rng = np.random.default_rng(11)
    src = rng.uniform(-1, 1, size=(400, 3))
    truth = turned(70.0, 3, 2.0)
    dst = truth.apply(src) + rng.normal(scale=0.003, size=src.shape)
    dst[120:] = rng.uniform(-1, 1, size=dst[120:].shape)  # 70% outliers
    draws = rng.random((5000, 3))
    used = []
    for confidence in (0.99, 0.9999999999999999):
        state = np.array([0, 5000, 0, 0], dtype=np.int64)
        r, t = np.eye(3), np.zeros(3)
        _ransac.ransac(src, dst, 0.02, 0.9, confidence, draws, state, r, t)
        iterations, best, hypotheses, ref_r, ref_t = _reference_ransac(src, dst, 0.02, 0.9, confidence, draws, 5000)
        assert (state[_ransac.ITERATION], state[_ransac.BEST], state[_ransac.HYPOTHESES]) == (iterations, best,
                                                                                           hypotheses)
        assert 110 <= best <= 120  # the inliers, a few beyond the threshold by the noise
        np.testing.assert_allclose(r, ref_r, atol=1e-12)
        np.testing.assert_allclose(t, ref_t, atol=1e-12)
        used.append((iterations, hypotheses))
    assert used[0][0] < used[1][0] < 5000 and used[1][1] > 10  # both stop at their confidence, 0.99 sooner
    with pytest.raises(ValueError, match="N >= 3"):
        _ransac.ransac(src[:2], dst[:2], 0.02, 0.9, 0.99, draws, state, r, t)
