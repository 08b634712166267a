import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial import cKDTree

import regpipe
from regpipe import InputError

INDEXES = ["kdtree", "brute", "brute(memory_mib=0.01)"]  # the last forces many small blocks


def reference(targets, queries):
    return cKDTree(targets).query(queries, k=1)


@pytest.mark.parametrize("spec", INDEXES)
def test_matches_reference_on_random_clouds(spec):
    rng = np.random.default_rng(0)
    targets = rng.uniform(-1, 1, size=(3000, 3))
    queries = rng.uniform(-2, 2, size=(1000, 3))  # many outside the target's bounds
    d, i = regpipe.create("index", spec).build(targets).query(queries)
    ref_d, ref_i = reference(targets, queries)
    np.testing.assert_allclose(d, ref_d, rtol=1e-12, atol=1e-12)
    assert (i == ref_i).mean() == 1.0  # continuous random data: no ties
    assert i.dtype == np.int64


@pytest.mark.parametrize("spec", INDEXES)
def test_matches_reference_on_bunny_scans(spec):
    targets = regpipe.datasets.load("stanford-bunny-scans/bun000").points
    queries = regpipe.datasets.load("stanford-bunny-scans/bun045").points[::20]
    d, i = regpipe.create("index", spec).build(targets).query(queries)
    ref_d, _ = reference(targets, queries)
    np.testing.assert_allclose(d, ref_d, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(targets[i] - queries, axis=1), d, rtol=1e-12)


@pytest.mark.parametrize("spec", INDEXES)
def test_max_distance_marks_misses(spec):
    targets = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    queries = np.array([[0.5, 0, 0], [5.0, 0, 0], [9.0, 0, 0]])
    d, i = regpipe.create("index", spec).build(targets).query(queries, max_distance=1.5)
    np.testing.assert_array_equal(i, [0, -1, 1])
    assert d[0] == pytest.approx(0.5) and np.isinf(d[1]) and d[2] == pytest.approx(1.0)


@pytest.mark.parametrize("spec", INDEXES)
def test_far_from_origin(spec):
    rng = np.random.default_rng(1)
    targets = rng.normal(scale=0.05, size=(2000, 3)) + 1e6
    queries = targets[:200] + rng.normal(scale=1e-4, size=(200, 3))
    d, i = regpipe.create("index", spec).build(targets).query(queries)
    ref_d, ref_i = reference(targets, queries)
    np.testing.assert_allclose(d, ref_d, rtol=1e-6)
    assert (i == ref_i).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 200), st.integers(1, 50), st.integers(0, 2**32 - 1))
def test_agree_with_reference_on_clouds_with_duplicates(n_targets, n_queries, seed):
    rng = np.random.default_rng(seed)
    # coarse integer coordinates: many duplicate targets and exact ties
    targets = rng.integers(0, 4, size=(n_targets, 3)).astype(float)
    queries = rng.integers(-1, 5, size=(n_queries, 3)).astype(float)
    ref_d, _ = reference(targets, queries)
    for spec in INDEXES:
        d, i = regpipe.create("index", spec).build(targets).query(queries)
        np.testing.assert_allclose(d, ref_d, atol=1e-12)  # ties: any of the nearest is right
        np.testing.assert_allclose(np.linalg.norm(targets[i] - queries, axis=1), ref_d, atol=1e-12)


@pytest.mark.parametrize("spec", ["kdtree", "brute"])
def test_errors(spec):
    index = regpipe.create("index", spec)
    with pytest.raises(InputError, match="build"):
        index.query(np.zeros((1, 3)))
    with pytest.raises(InputError, match="no points"):
        index.build(np.zeros((0, 3)))
    with pytest.raises(InputError, match="N x 3"):
        index.build(np.zeros((5, 2)))
    index.build(np.zeros((5, 3)))
    with pytest.raises(InputError, match="finite"):
        index.query(np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(InputError, match="max_distance"):
        index.query(np.zeros((1, 3)), max_distance=-1.0)
