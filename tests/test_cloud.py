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
        (np.ones((2, 3), dtype="m8[s]"), "real numbers"),
        (np.array([["2020-01-01"] * 3], dtype="M8[D]"), "real numbers"),
        ([[0.0, 0.0, 0.0], [0.0, -2e100, 0.0]], r"row 1 has a coordinate beyond \+-1e\+100"),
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


@pytest.mark.parametrize(
    "faces, message",
    [
        ([[0.5, 1, 2]], "whole numbers"),
        ([[np.nan, 1, 2]], "whole numbers"),
        ([[1e20, 1, 2]], "out of range"),
        (np.array([["0", "1", "2"]]), "expected numbers"),
    ],
)
def test_bad_faces_are_rejected(faces, message):
    with pytest.raises(InputError, match=message):
        PointCloud(np.zeros((3, 3)), faces=faces)


def test_whole_float_face_indices_are_accepted():
    cloud = PointCloud(np.zeros((3, 3)), faces=[[0.0, 1.0, 2.0]])
    assert cloud.faces.dtype == np.int64 and cloud.faces.tolist() == [[0, 1, 2]]


@pytest.mark.parametrize(
    "indices, message",
    [
        (np.array([5]), r"must lie in \[0, 3\)"),
        (np.array([0.5]), "integer indices"),
        (np.array([[0, 1]]), "1-D"),
        (np.array([True, False]), "needs 3 entries"),
    ],
)
def test_select_rejects_bad_indices(indices, message):
    with pytest.raises(InputError, match=message):
        PointCloud(np.ones((3, 3))).select(indices)


def test_transformed_takes_a_matrix_and_refuses_a_non_rigid_one():
    cloud = PointCloud([[1.0, 2.0, 3.0]])
    shift = np.eye(4)
    shift[:3, 3] = [1, 0, 0]
    np.testing.assert_array_equal(cloud.transformed(shift).points, [[2.0, 2.0, 3.0]])
    with pytest.raises(InputError):
        cloud.transformed(2 * np.eye(4))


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


def test_ragged_faces_are_an_input_error():
    with pytest.raises(InputError, match="faces: cannot be read as an array"):
        PointCloud(np.zeros((3, 3)), faces=[[0, 1], [2]])
