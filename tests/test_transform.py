import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from regpipe import InputError, RigidTransform

finite = st.floats(-1e3, 1e3, allow_nan=False)
vectors = st.tuples(finite, finite, finite)
rotvecs = st.tuples(*[st.floats(-3.0, 3.0)] * 3)


def test_apply_matches_definition():
    rotation = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    t = RigidTransform.from_rotation_translation(rotation, [1.0, 2.0, 3.0])
    points = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, -1.0]])
    expected = np.array([rotation @ p + [1.0, 2.0, 3.0] for p in points])
    np.testing.assert_allclose(t.apply(points), expected, atol=1e-15)


def test_compose_order():
    a = RigidTransform.from_rotvec([0, 0, np.pi / 2])
    b = RigidTransform.from_rotvec([0, 0, 0], [1.0, 0, 0])
    # (a @ b) translates first, then rotates: (0,0,0) -> (1,0,0) -> (0,1,0)
    np.testing.assert_allclose((a @ b).apply([0.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose((b @ a).apply([0.0, 0.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(rotvecs, vectors)
def test_inverse_composes_to_identity(rotvec, translation):
    t = RigidTransform.from_rotvec(rotvec, translation)
    np.testing.assert_allclose((t @ t.inverse()).matrix, np.eye(4), atol=1e-9)
    np.testing.assert_allclose((t.inverse() @ t).matrix, np.eye(4), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(rotvecs, vectors)
def test_rotvec_and_quaternion_round_trip(rotvec, translation):
    t = RigidTransform.from_rotvec(rotvec, translation)
    back = RigidTransform.from_rotvec(t.as_rotvec(), t.translation)
    np.testing.assert_allclose(back.matrix, t.matrix, atol=1e-9)
    q = RigidTransform.from_quaternion(t.as_quaternion(), t.translation)
    np.testing.assert_allclose(q.matrix, t.matrix, atol=1e-9)


def test_quaternion_is_scalar_last():
    t = RigidTransform.from_quaternion([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    np.testing.assert_allclose(t.apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    assert t.angle_deg == pytest.approx(90.0)


def test_matrix_is_read_only():
    t = RigidTransform.identity()
    with pytest.raises(ValueError):
        t.matrix[0, 3] = 1.0


@pytest.mark.parametrize(
    "matrix, message",
    [
        (np.eye(3), "4 x 4"),
        (np.diag([2.0, 1, 1, 1]), "orthonormal"),
        (np.diag([-1.0, 1, 1, 1]), "reflection"),
        (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
        (np.full((4, 4), np.nan), "non-finite"),
        ([["a"] * 4] * 4, "4 x 4"),
    ],
)
def test_non_rigid_matrices_are_rejected(matrix, message):
    with pytest.raises(InputError, match=message):
        RigidTransform(matrix)


def test_load_and_save(tmp_path):
    t = RigidTransform.from_rotvec([0.1, -0.2, 0.3], [1.0, 2.0, 3.0])
    t.save(tmp_path / "t.txt")
    np.testing.assert_array_equal(RigidTransform.load(tmp_path / "t.txt").matrix, t.matrix)
    (tmp_path / "bad.txt").write_text("1 0 0\n0 1 0\n0 0 1\n")
    with pytest.raises(InputError, match="bad.txt.*4 x 4"):
        RigidTransform.load(tmp_path / "bad.txt")
    with pytest.raises(InputError, match="missing.txt"):
        RigidTransform.load(tmp_path / "missing.txt")


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: RigidTransform.from_rotvec([1, 2]), r"rotation vector: expected shape \(3,\)"),
        (lambda: RigidTransform.from_rotvec("abc"), "rotation vector: expected real numbers"),
        (lambda: RigidTransform.from_rotvec(np.zeros((2, 3))), r"expected shape \(3,\), got \(2, 3\)"),
        (lambda: RigidTransform.from_rotvec([np.nan, 0, 0]), "rotation vector: has non-finite"),
        (lambda: RigidTransform.from_rotvec([0, 0, 0], [1, 2]), r"translation: expected shape \(3,\)"),
        (lambda: RigidTransform.from_rotvec([0, 0, 0], "ab"), "translation: expected real numbers"),
        (lambda: RigidTransform.from_rotation_translation(np.eye(2)), r"rotation: expected shape \(3, 3\)"),
        (lambda: RigidTransform.from_quaternion("abcd"), "quaternion: expected real numbers"),
        (lambda: RigidTransform.from_quaternion([0, 0, 0, 0]), "not all zero"),
        (lambda: RigidTransform(np.eye(4, dtype=complex)), "not real numbers"),
        (lambda: RigidTransform.identity().apply(np.ones((3, 2))), "expected N x 3 points"),
        (lambda: RigidTransform.identity().apply("xyz"), "expected N x 3 numbers"),
    ],
)
def test_constructors_and_apply_raise_input_error_naming_the_argument(make, message):
    with pytest.raises(InputError, match=message):
        make()


def test_save_into_a_directory_or_a_missing_folder(tmp_path):
    for path in (tmp_path, tmp_path / "missing" / "t.txt"):
        with pytest.raises(InputError, match="cannot write"):
            RigidTransform.identity().save(path)


@pytest.mark.parametrize("content", ["", "# only a comment\n", "\n\n"])
def test_load_empty_matrix_file_says_so_without_warnings(tmp_path, content, recwarn):
    path = tmp_path / "t.txt"
    path.write_text(content)
    with pytest.raises(InputError, match="holds no numbers"):
        RigidTransform.load(path)
    assert not recwarn.list


def test_load_accepts_a_byte_order_mark(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("\ufeff" + "\n".join(" ".join(map(str, row)) for row in np.eye(4)), encoding="utf-8")
    np.testing.assert_array_equal(RigidTransform.load(path).matrix, np.eye(4))


def test_load_binary_file(tmp_path):
    path = tmp_path / "t.txt"
    path.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(InputError, match="not a text file"):
        RigidTransform.load(path)
