import numpy as np
import pytest

from regpipe import InputError, PointCloud, RigidTransform


def test_points_are_float64_and_read_only():
    cloud = PointCloud([[1, 2, 3], [4, 5, 6]])
    assert cloud.points.dtype == np.float64
    with pytest.raises(ValueError):
        cloud.points[0, 0] = 9.0


def test_caller_array_is_not_frozen_or_aliased():
    points = np.zeros((4, 3))
    cloud = PointCloud(points)
    points[0, 0] = 7.0  # the caller can still write its own array ...
    assert cloud.points[0, 0] == 0.0  # ... and the cloud does not see it


@pytest.mark.parametrize(
    "points, message",
    [
        (np.zeros((3, 2)), "N x 3"),
        (np.zeros(3), "N x 3"),
        ([[0.0, np.nan, 0.0]], "row 0 is not finite"),
        ([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]], "row 1 is not finite"),
        (np.array([["a", "b", "c"]]), "expected numbers"),
        (np.zeros((2, 3), dtype=complex), "real numbers"),
    ],
)
def test_bad_points_are_rejected(points, message):
    with pytest.raises(InputError, match=message):
        PointCloud(points)


def test_normals_and_faces_are_checked():
    with pytest.raises(InputError, match="normals: expected 2 rows"):
        PointCloud(np.zeros((2, 3)), normals=np.zeros((3, 3)))
    with pytest.raises(InputError, match="faces"):
        PointCloud(np.zeros((3, 3)), faces=[[0, 1, 3]])


def test_diagonal_select_and_transform():
    cloud = PointCloud([[0, 0, 0], [1, 2, 2]], normals=[[1, 0, 0], [0, 1, 0]])
    assert cloud.diagonal == pytest.approx(3.0)
    assert len(cloud.select([1])) == 1
    quarter = RigidTransform.from_rotvec([0, 0, np.pi / 2], [1, 0, 0])
    moved = cloud.transformed(quarter)
    np.testing.assert_allclose(moved.points[1], [-1.0, 1.0, 2.0], atol=1e-15)
    np.testing.assert_allclose(moved.normals[0], [0.0, 1.0, 0.0], atol=1e-15)


def test_require():
    with pytest.raises(InputError, match="at least 3 points"):
        PointCloud(np.zeros((2, 3))).require(3, "icp")
