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
