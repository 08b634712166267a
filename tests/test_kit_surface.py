"""regpipe.kit pieces for surface-aware registration: robust kernels, the linearised step, PCA normals."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from regpipe import RigidTransform
from regpipe.kit.alignment import DegenerateCorrespondences, solve_linearised
from regpipe.kit.normals import orient_towards, pca_normals, plane_covariances
from regpipe.kit.robust import KERNEL_IDS, KERNELS, kernel_weight


def robust_weights(kernel, residuals, scale):
    """The compiled kernel's weight of each residual (the registrars call it per pair)."""
    return np.array([kernel_weight(KERNEL_IDS[kernel], float(r), float(scale)) for r in residuals])


def point_to_plane_step(source, target, normals, weights=None):
    """One Gauss-Newton point-to-plane step: the normal equations in numpy (Low 2004), solved by the kit."""
    weights = np.ones(len(source)) if weights is None else weights
    centre = weights @ source / weights.sum()
    s, d = source - centre, target - centre
    jacobian = np.hstack([np.cross(s, normals), normals])  # d residual / d (w, t)
    residuals = np.einsum("ij,ij->i", s - d, normals)
    return solve_linearised(jacobian.T @ (jacobian * weights[:, None]), -jacobian.T @ (weights * residuals), centre)


# robust kernels ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kernel, expected", [
    ("none", [1.0, 1.0, 1.0, 1.0]),
    ("huber", [1.0, 1.0, 0.5, 0.25]),
    ("cauchy", [1.0, 0.8, 0.2, 1 / 17]),
    ("geman-mcclure", [1.0, 0.64, 0.04, 1 / 289]),
    ("tukey", [1.0, 0.5625, 0.0, 0.0]),
])
def test_each_kernel_gives_its_irls_weights(kernel, expected):
    # residuals 0, k/2, 2k and 4k for scale k = 0.5
    np.testing.assert_allclose(robust_weights(kernel, np.array([0.0, 0.25, 1.0, 2.0]), 0.5), expected, rtol=1e-12)


@pytest.mark.parametrize("kernel", KERNELS)
def test_kernel_weights_lie_in_0_1_and_fall_with_the_residual(kernel):
    residuals = np.linspace(0.0, 10.0, 201)
    weights = robust_weights(kernel, residuals, 1.0)
    assert np.all((weights >= 0) & (weights <= 1)) and weights[0] == 1.0
    assert np.all(np.diff(weights) <= 1e-15)
    assert robust_weights(kernel, np.array([np.inf]), 1.0)[0] == (1.0 if kernel == "none" else 0.0)


# point-to-plane ------------------------------------------------------------------------------------------------
def _surface(bunny, step=10):
    cloud = bunny.select(np.arange(0, len(bunny), step))
    _, rows = cKDTree(cloud.points).query(cloud.points, k=12)
    normals, valid = pca_normals(cloud.points, rows)
    assert valid.all()
    return cloud.points, normals


def test_point_to_plane_steps_converge_quadratically_on_known_pairs(bunny):
    target, normals = _surface(bunny)
    truth = RigidTransform.from_rotvec([0.05, -0.03, 0.04], [0.003, 0.002, -0.001])
    source = truth.inverse().apply(target)
    rotation, translation = np.eye(3), np.zeros(3)
    errors = []
    for _ in range(4):
        step_r, step_t = point_to_plane_step(source @ rotation.T + translation, target, normals)
        rotation, translation = step_r @ rotation, step_r @ translation + step_t
        errors.append((RigidTransform.from_rotation_translation(rotation, translation) @ truth.inverse()).angle_deg)
    assert errors[1] < 1e-3 * errors[0] and errors[-1] < 1e-10
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)  # every step is rigid


def test_point_to_plane_weights_silence_wrong_pairs(bunny):
    target, normals = _surface(bunny)
    truth = RigidTransform.from_rotvec([0.0, 0.0, 0.0], [0.001, 0.0, 0.0])
    source = truth.inverse().apply(target)
    wrong = target.copy()
    wrong[:50] += 0.05  # fifty pairs moved far off
    weights = np.r_[np.zeros(50), np.ones(len(target) - 50)]
    rotation, translation = point_to_plane_step(source, wrong, normals, weights)
    np.testing.assert_allclose(translation, truth.translation, atol=1e-9)


@pytest.mark.parametrize("shape", ["plane", "sphere", "cylinder"])
def test_point_to_plane_refuses_shapes_that_leave_a_motion_free(shape):
    rng = np.random.default_rng(3)
    if shape == "plane":
        points = np.c_[rng.normal(size=(200, 2)), np.zeros(200)]
        normals = np.tile([0.0, 0.0, 1.0], (200, 1))
    else:
        u = rng.normal(size=(200, 3))
        if shape == "cylinder":
            u[:, 2] = 0.0
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        points, normals = u * 2.0, u
        if shape == "cylinder":
            points[:, 2] = rng.uniform(-1, 1, 200)
    with pytest.raises(DegenerateCorrespondences, match="free"):
        point_to_plane_step(points + 0.01, points, normals)


def test_point_to_plane_needs_six_pairs():
    points = np.random.default_rng(4).normal(size=(5, 3))
    with pytest.raises(DegenerateCorrespondences, match="free"):
        point_to_plane_step(points, points, points / np.linalg.norm(points, axis=1, keepdims=True))


def numpy_step(a, b, centre):
    """The reference step: numpy's solve, scipy's rotation vector, written about the origin."""
    from scipy.spatial.transform import Rotation

    x = np.linalg.solve(a, b)
    rotation = Rotation.from_rotvec(x[:3]).as_matrix()
    return rotation, x[3:] + centre - rotation @ centre


@pytest.mark.parametrize("seed", range(20))
def test_the_compiled_step_agrees_with_numpy_and_scipy(seed):
    rng = np.random.default_rng(seed)
    jacobian = rng.normal(size=(40, 6)) * rng.uniform(0.01, 10.0, size=6)  # columns of very different sizes
    a, b = jacobian.T @ jacobian, rng.normal(size=6) * 10.0 ** rng.uniform(-4, 0)
    centre = rng.normal(size=3) * 100.0
    rotation, translation = solve_linearised(a, b, centre)
    expected_r, expected_t = numpy_step(a, b, centre)
    np.testing.assert_allclose(rotation, expected_r, atol=1e-12)
    np.testing.assert_allclose(translation, expected_t, atol=1e-9 * (1 + np.abs(expected_t).max()))


@pytest.mark.parametrize("seed", range(20))
def test_the_conditioning_test_finds_numpys_extreme_eigenvalues(seed):
    from regpipe.kit._steps import symmetric_extremes

    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    values = 10.0 ** rng.uniform(-14, 3, size=6)  # down to 1e-17 of the largest: the tolerance's neighbourhood
    matrix = (q * values) @ q.T
    low, high = symmetric_extremes((matrix + matrix.T) / 2)
    reference = np.linalg.eigvalsh((matrix + matrix.T) / 2)
    assert abs(high - reference[-1]) <= 1e-12 * reference[-1]
    assert abs(low - reference[0]) <= 1e-13 * reference[-1]  # absolute accuracy, relative to the largest


def test_a_step_from_non_finite_or_zero_sums_is_refused_not_returned():
    for a in (np.full((6, 6), np.nan), np.zeros((6, 6))):
        with pytest.raises(DegenerateCorrespondences, match="all correspondences coincide"):
            solve_linearised(a, np.zeros(6), np.zeros(3))
    with pytest.raises(DegenerateCorrespondences, match="all correspondences coincide"):
        solve_linearised(np.eye(6), np.array([0, 0, 0, 0, 0, np.inf]), np.zeros(3))


def test_a_singular_system_under_full_constraints_raises_as_numpy_does():
    a = np.eye(6)
    a[5, 5] = 0.0  # the system itself singular, though the constraints (gicp's) pin every motion
    with pytest.raises(np.linalg.LinAlgError):
        solve_linearised(a, np.ones(6), np.zeros(3), constraints=np.eye(6))


# normals -------------------------------------------------------------------------------------------------------
def test_pca_normals_of_a_plane_are_its_normal_and_covariances_are_plane_like():
    rng = np.random.default_rng(5)
    points = np.c_[rng.uniform(-1, 1, size=(300, 2)), np.zeros(300)] @ RigidTransform.from_rotvec([0.3, 0.2, 0]).rotation.T
    truth = RigidTransform.from_rotvec([0.3, 0.2, 0]).rotation @ [0.0, 0.0, 1.0]
    _, rows = cKDTree(points).query(points, k=10)
    normals, valid = pca_normals(points, rows)
    assert valid.all()
    np.testing.assert_allclose(np.abs(normals @ truth), 1.0, atol=1e-9)
    for c in plane_covariances(normals[:5], epsilon=1e-3):
        np.testing.assert_allclose(np.linalg.eigvalsh(c), [1e-3, 1.0, 1.0], atol=1e-9)


def test_pca_normals_mark_points_with_too_few_neighbours():
    points = np.random.default_rng(6).normal(size=(4, 3))
    rows = np.array([[0, 1, 2], [1, -1, -1], [2, 0, -1], [3, 2, 1]])
    normals, valid = pca_normals(points, rows)
    assert valid.tolist() == [True, False, False, True]
    assert not normals[1].any() and np.isfinite(normals).all()
    with pytest.raises(ValueError, match="rows must lie in"):
        pca_normals(points, np.array([[0, 9, 1]] * 4))


def test_closed_form_normals_agree_with_numpy_eigh(bunny):
    _, rows = cKDTree(bunny.points).query(bunny.points, k=15)
    normals, valid = pca_normals(bunny.points, rows)
    assert valid.all()
    neighbourhoods = bunny.points[rows] - bunny.points[rows].mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", neighbourhoods, neighbourhoods))
    agreement = np.abs(np.einsum("ij,ij->i", normals, vectors[:, :, 0]))
    assert np.median(agreement) > 1 - 1e-12 and np.quantile(agreement, 0.999) > 1 - 1e-6
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)


def test_pca_normals_of_coincident_neighbours_are_marked_invalid():
    points = np.zeros((5, 3))
    normals, valid = pca_normals(points, np.tile(np.arange(5), (5, 1)))
    assert not valid.any() and not normals.any()


def test_orienting_normals_towards_a_viewpoint():
    rng = np.random.default_rng(7)
    u = rng.normal(size=(100, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    flipped = u * rng.choice([-1.0, 1.0], size=(100, 1))
    inward = orient_towards(flipped, u * 2.0, np.zeros(3))
    np.testing.assert_allclose(inward, -u)


@pytest.mark.parametrize("index", ["kdtree", "warm-kdtree", "brute"])
def test_target_normals_take_the_nearest_within_the_radius_and_never_fewer_than_the_least(index):
    """The neighbourhood's definition, on a cloud with dense and sparse parts: the nearest 20, those past the
    radius dropped, but always the nearest 10 (what a bounded search and a second one for sparse points give)."""
    import regpipe
    from regpipe.kit.surface import target_normals

    rng = np.random.default_rng(3)
    dense = np.c_[rng.uniform(0, 1, (3000, 2)), rng.normal(0, 1e-3, 3000)]
    sparse = np.c_[rng.uniform(2, 4, (150, 2)), rng.normal(0, 1e-3, 150)]  # about 0.17 apart: few within 0.05
    points = np.vstack([dense, sparse])
    built = regpipe.create("index", index).build(points)
    got = target_normals(regpipe.PointCloud(points), built, 20, 0.05, 10)
    distances, rows = cKDTree(points).query(points, 20)
    far = distances > 0.05
    far[:, :10] = False
    expected_vectors, expected_valid = pca_normals(points, np.where(far, -1, rows))
    np.testing.assert_array_equal(got.valid, expected_valid)
    cosines = np.abs(np.einsum("ij,ij->i", got.vectors, expected_vectors))
    np.testing.assert_allclose(cosines[expected_valid], 1.0, atol=1e-9)
    assert far[3000:, 10:].all(axis=1).mean() > 0.9  # the sparse part does take the second search


@pytest.mark.parametrize("index", ["kdtree", "warm-kdtree"])
def test_normals_on_demand_are_the_eager_ones_for_the_rows_covered_and_none_elsewhere(index):
    import regpipe
    from regpipe.kit.surface import target_normals

    rng = np.random.default_rng(5)
    points = np.c_[rng.uniform(0, 1, (2000, 2)), rng.normal(0, 1e-3, 2000)]
    points[1500:] *= 4.0  # a sparse part, where the radius leaves fewer than 10 and the second search runs
    cloud, built = regpipe.PointCloud(points), regpipe.create("index", index).build(points)
    eager = target_normals(cloud, built, 20, 0.05, 10)
    lazy = target_normals(cloud, built, 20, 0.05, 10, on_demand=True)
    assert not lazy.valid.any()
    first = np.array([3, -1, 1700, 3, 42, -1])
    assert lazy.cover(first) is lazy
    covered = np.array([3, 42, 1700])
    np.testing.assert_array_equal(lazy.vectors[covered], eager.vectors[covered])
    np.testing.assert_array_equal(lazy.valid[covered], eager.valid[covered])
    others = np.setdiff1d(np.arange(len(points)), covered)
    assert not lazy.valid[others].any() and not lazy.vectors[others].any()
    lazy.cover(np.arange(len(points))[::-1])  # the rest, in any order, once each
    np.testing.assert_array_equal(lazy.vectors, eager.vectors)
    np.testing.assert_array_equal(lazy.valid, eager.valid)
    assert eager.cover(first) is eager  # computed at once: nothing to do


def test_icp_plane_and_gicp_estimate_the_same_with_normals_on_demand(monkeypatch, bunny):
    """On demand or all at once, the same normals: the same estimate and history, bit for bit."""
    import regpipe
    import regpipe.kit.surface as surface

    turn = RigidTransform.from_rotvec(np.deg2rad(8.0) * np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2]))
    source = bunny.points[::2] @ turn.rotation.T + [0.004, -0.002, 0.003]
    target = bunny.points[1::2]  # other points of the surface: no pair is exact
    for registrar in ("icp-plane", "gicp"):
        results = []
        for threshold in (0, 10**12):  # every target on demand; none
            monkeypatch.setattr(surface, "ON_DEMAND_NORMALS", threshold)
            results.append(regpipe.Pipeline(registrar=registrar).run(source, target).result)
        on_demand, eager = results
        assert on_demand.iterations == eager.iterations > 3
        np.testing.assert_array_equal(on_demand.transform.matrix, eager.transform.matrix)
        assert [h.rmse for h in on_demand.history] == [h.rmse for h in eager.history]


def test_the_conditioning_test_does_not_depend_on_units_or_extent():
    """The same surface in millimetres, metres and kilometres: the balanced equations' eigenvalue ratio is one
    number, so a free motion is found (or not) whatever the units."""
    from regpipe.kit.alignment import balanced

    rng = np.random.default_rng(5)
    points = rng.normal(size=(500, 3)) * [1.0, 0.5, 0.2]
    normals = rng.normal(size=(500, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    ratios = []
    for unit in (1e-3, 1.0, 1e3):
        s = points * unit
        jacobian = np.hstack([np.cross(s - s.mean(axis=0), normals), normals])
        values = np.linalg.eigvalsh(balanced(jacobian.T @ jacobian)[0])
        ratios.append(values[0] / values[-1])
    np.testing.assert_allclose(ratios, ratios[1], rtol=1e-9)


def test_a_sphere_is_refused_from_its_first_step_in_any_units():
    rng = np.random.default_rng(2)
    points = rng.normal(size=(400, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    import regpipe
    from regpipe import PointCloud

    for radius in (1e-3, 1.0, 1e3):
        cloud = PointCloud(points * radius, normals=points)
        target = cloud.transformed(RigidTransform.from_rotvec([0, 0, 0.01], [0.01 * radius, 0, 0]))
        for spec in ("icp-plane", "gicp"):
            result = regpipe.create("registrar", spec).register(cloud, target)
            assert result.stop_reason == "degenerate-correspondences" and result.iterations == 0
            assert "rotation about the axis" in result.notes
