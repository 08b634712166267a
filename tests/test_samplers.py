import numpy as np
import pytest

import regpipe
from regpipe import PointCloud, SpecError


def sample(spec, cloud, seed=0):
    return regpipe.create("sampler", spec).sample(cloud, np.random.default_rng(seed))


def test_voxel_hand_computed_case():
    # size 1: the grid starts half a voxel below the minimum corner (0,0,0) -> origin (-0.5,-0.5,-0.5).
    points = np.array([
        [0.0, 0.0, 0.0], [0.4, 0.0, 0.0],   # voxel (0,0,0): centroid (0.2, 0, 0)
        [0.6, 0.0, 0.0],                    # x = 0.6 -> 1.1 -> voxel (1,0,0)
        [2.0, 2.0, 2.0], [2.2, 2.4, 1.6],   # voxel (2,2,2): centroid (2.1, 2.2, 1.8)
    ])
    out = sample("voxel(size=1.0)", PointCloud(points))
    got = sorted(map(tuple, np.round(out.points, 12)))
    assert got == [(0.2, 0.0, 0.0), (0.6, 0.0, 0.0), (2.1, 2.2, 1.8)]


def test_voxel_averages_and_renormalises_normals():
    cloud = PointCloud([[0.0, 0, 0], [0.1, 0, 0]], normals=[[1.0, 0, 0], [0, 1.0, 0]])
    out = sample("voxel(size=1.0)", cloud)
    np.testing.assert_allclose(out.normals, [[np.sqrt(0.5), np.sqrt(0.5), 0.0]])


def test_voxel_on_bunny_keeps_one_point_per_occupied_voxel(bunny):
    size = 0.005
    out = sample(f"voxel(size={size})", bunny)
    origin = bunny.points.min(axis=0) - size / 2
    occupied = np.unique(np.floor((bunny.points - origin) / size).astype(int), axis=0)
    assert len(out) == len(occupied)
    cells = np.unique(np.floor((out.points - origin) / size).astype(int), axis=0)
    assert len(cells) == len(out)  # every centroid lies in a distinct voxel


def test_random_is_a_seeded_subset(bunny):
    a = sample("random(n=1000)", bunny, seed=5)
    b = sample("random(n=1000)", bunny, seed=5)
    c = sample("random(n=1000)", bunny, seed=6)
    assert len(a) == 1000
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points, c.points)
    rows = {tuple(p) for p in bunny.points}
    assert all(tuple(p) in rows for p in a.points)
    assert len({tuple(p) for p in a.points}) == 1000  # without replacement


def test_random_ratio_and_own_seed(bunny):
    assert len(sample("random(ratio=0.1)", bunny)) == round(0.1 * len(bunny))
    x = sample("random(n=10, seed=3)", bunny, seed=1)
    y = sample("random(n=10, seed=3)", bunny, seed=2)
    np.testing.assert_array_equal(x.points, y.points)


def test_random_more_than_available_returns_everything():
    cloud = PointCloud(np.eye(3))
    assert len(sample("random(n=10)", cloud)) == 3


def test_identity_returns_a_new_cloud_of_the_same_arrays(bunny):
    out = sample("identity", bunny)
    assert out is not bunny  # a sampler returns a new cloud (check_sampler_returns_new_object)
    assert out.points is bunny.points and out.faces is bunny.faces  # read-only: shared, never copied


@pytest.mark.parametrize(
    "spec, message",
    [
        ("voxel", "give exactly one of 'size' and 'points'"),
        ("voxel(size=0)", "> 0"),
        ("voxel(size=-1.0)", "> 0"),
        ("voxel(size='big')", "must be float"),
        ("random", "exactly one of 'n' and 'ratio'"),
        ("random(n=5, ratio=0.5)", "exactly one"),
        ("random(ratio=1.5)", r"\(0, 1\]"),
        ("random(n=0)", ">= 1"),
        ("random(n=2.5)", "must be int"),
    ],
)
def test_bad_parameters_name_the_parameter(spec, message):
    with pytest.raises(SpecError, match=message):
        regpipe.create("sampler", spec)


def reference_voxel(points, size, normals=None):
    """The voxel sampler written out plainly in numpy: np.unique of the cells, sums in point order."""
    origin = points.min(axis=0) - 0.5 * size
    cells = np.floor((points - origin) / size).astype(np.int64)
    _, voxel, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    voxel = voxel.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, voxel, points)
    centroids = sums / counts[:, None]
    if normals is None:
        return centroids, None
    normal_sums = np.zeros((len(counts), 3))
    np.add.at(normal_sums, voxel, normals)
    length = np.linalg.norm(normal_sums, axis=1, keepdims=True)
    return centroids, np.divide(normal_sums, length, out=np.zeros_like(normal_sums), where=length > 0)


def _unit(rng, count):
    normals = rng.normal(size=(count, 3))
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _voxel_cases():
    rng = np.random.default_rng(11)
    yield "random", rng.uniform(-1, 1, size=(5000, 3)), 0.1, True
    yield "random-fine", rng.normal(size=(20000, 3)), 0.01, True  # mostly one point per voxel: the table grows
    yield "far-from-origin", 1e6 + rng.uniform(0, 1, size=(3000, 3)), 0.05, True
    yield "single-point", np.array([[0.3, -2.0, 7.5]]), 0.5, True
    yield "one-voxel", 2.0 + 0.01 * rng.uniform(size=(4000, 3)), 1.0, True  # many points in one voxel
    yield "shuffled-grid", rng.permutation(np.indices((12, 9, 7)).reshape(3, -1).T * 0.1), 0.1, False
    yield "no-normals", rng.uniform(0, 5, size=(3000, 3)), 0.3, False


@pytest.mark.parametrize("name, points, size, with_normals", list(_voxel_cases()), ids=lambda v: v if isinstance(v, str) else "")
def test_voxel_equals_a_plain_numpy_reference(name, points, size, with_normals):
    normals = _unit(np.random.default_rng(3), len(points)) if with_normals else None
    out = sample(f"voxel(size={size!r})", PointCloud(points, normals=normals))
    centroids, reference_normals = reference_voxel(points, size, normals)
    assert len(out) == len(centroids)
    np.testing.assert_allclose(out.points, centroids, rtol=0, atol=1e-12 * max(1.0, np.abs(points).max()))
    np.testing.assert_array_equal(out.points, centroids)  # same order (the cells' lexicographic), same sums
    if with_normals:
        np.testing.assert_allclose(out.normals, reference_normals, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(out.normals, axis=1), 1.0, atol=1e-12)
    else:
        assert out.normals is None
