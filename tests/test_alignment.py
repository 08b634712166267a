import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from regpipe.kit.alignment import DegenerateCorrespondences, best_fit_transform


def test_recovers_known_transform_exactly():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(100, 3))
    rotation = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    translation = np.array([5.0, -3.0, 0.25])
    r, t = best_fit_transform(source, source @ rotation.T + translation)
    np.testing.assert_allclose(r, rotation, atol=1e-12)
    np.testing.assert_allclose(t, translation, atol=1e-12)


def test_least_squares_under_noise_matches_scipy_align_vectors():
    rng = np.random.default_rng(1)
    source = rng.normal(size=(200, 3))
    target = source @ Rotation.from_rotvec([0.5, 0.2, -0.1]).as_matrix().T + rng.normal(scale=0.05, size=(200, 3))
    r, _ = best_fit_transform(source, target)
    # Wahba's problem on the centred pairs is the same least-squares rotation.
    reference, _ = Rotation.align_vectors(target - target.mean(0), source - source.mean(0))
    np.testing.assert_allclose(r, reference.as_matrix(), atol=1e-10)


def test_planar_points_give_a_rotation_not_a_reflection():
    rng = np.random.default_rng(2)
    source = np.column_stack([rng.normal(size=(50, 2)), np.zeros(50)])
    rotation = Rotation.from_rotvec([1.0, 0.5, 0.0]).as_matrix()
    r, t = best_fit_transform(source, source @ rotation.T)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r, rotation, atol=1e-12)


def test_far_from_origin_keeps_precision():
    rng = np.random.default_rng(3)
    source = rng.normal(scale=0.1, size=(500, 3)) + 1e6
    rotation = Rotation.from_rotvec([0.0, 0.0, 0.2]).as_matrix()
    target = source @ rotation.T + 1.0
    r, t = best_fit_transform(source, target)
    np.testing.assert_allclose(source @ r.T + t, target, atol=1e-7)


@pytest.mark.parametrize(
    "source, message",
    [
        (np.zeros((2, 3)), "at least 3"),
        (np.ones((10, 3)), "coincide"),
        (np.outer(np.arange(10.0), [1.0, 2.0, 3.0]), "collinear"),
    ],
)
def test_degenerate_pairs_raise(source, message):
    with pytest.raises(DegenerateCorrespondences, match=message):
        best_fit_transform(source, source + 1.0)


@settings(max_examples=100, deadline=None)
@given(st.tuples(*[st.floats(-3, 3)] * 3), st.tuples(*[st.floats(-100, 100)] * 3), st.integers(0, 2**32 - 1))
def test_any_rigid_motion_is_recovered(rotvec, translation, seed):
    source = np.random.default_rng(seed).normal(size=(20, 3))
    rotation = Rotation.from_rotvec(rotvec).as_matrix()
    r, t = best_fit_transform(source, source @ rotation.T + translation)
    np.testing.assert_allclose(r, rotation, atol=1e-9)
    np.testing.assert_allclose(t, translation, atol=1e-8)


def _matrices():
    rng = np.random.default_rng(11)
    for trial in range(600):
        a = rng.normal(size=(3, 3))
        kind = trial % 6
        if kind == 1:  # rank 2: coplanar pairs
            a[:, 2] = 0.3 * a[:, 0] + 2.0 * a[:, 1]
        elif kind == 2:  # rank 1: collinear pairs
            a = np.outer(rng.normal(size=3), rng.normal(size=3))
        elif kind == 3:  # tiny entries (squares underflow unless scaled)
            a *= 1e-200
        elif kind == 4:  # huge entries
            a *= 1e150
        elif kind == 5:  # already diagonal, with ties
            a = np.diag([2.0, 2.0, rng.normal()])
        yield a


def test_svd3_agrees_with_lapack_and_reconstructs_the_matrix():
    from regpipe.kit.alignment import svd3

    for a in _matrices():
        u, s, vt = svd3(a)
        reference = np.linalg.svd(a, compute_uv=False)
        size = reference[0]
        np.testing.assert_allclose(s, reference, rtol=0, atol=1e-13 * size)
        assert np.all(np.diff(s) <= 0)
        np.testing.assert_allclose(u @ np.diag(s) @ vt, a, rtol=0, atol=1e-13 * size)
        np.testing.assert_allclose(u.T @ u, np.eye(3), atol=1e-13)
        np.testing.assert_allclose(vt @ vt.T, np.eye(3), atol=1e-13)


def test_svd3_of_zero_is_zero_singular_values_and_orthonormal_factors():
    from regpipe.kit.alignment import svd3

    u, s, vt = svd3(np.zeros((3, 3)))
    assert s.tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_array_equal(u @ u.T, np.eye(3))
    np.testing.assert_array_equal(vt @ vt.T, np.eye(3))


def test_fit_from_moments_recovers_a_known_motion_and_refuses_wrong_shapes():
    from regpipe.kit import fit_from_moments
    from regpipe.kit.alignment import svd3

    rng = np.random.default_rng(4)
    source = rng.normal(size=(50, 3))
    truth = Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix()
    target = source @ truth.T + [1.0, 2.0, -3.0]
    ms, mt = source.mean(axis=0), target.mean(axis=0)
    rotation, translation = fit_from_moments(ms, mt, (source - ms).T @ (target - mt))
    np.testing.assert_allclose(rotation, truth, atol=1e-12)
    np.testing.assert_allclose(translation, [1.0, 2.0, -3.0], atol=1e-12)
    with pytest.raises(ValueError, match="two means of 3"):
        fit_from_moments(ms[:2], mt, np.eye(3))
    with pytest.raises(ValueError, match="3 x 3"):
        svd3(np.eye(2))
