import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial import cKDTree

import regpipe
import regpipe.kit
from regpipe import InputError

# brute(memory_mib=0.01) forces many small batches; warm-kdtree(leafsize=1) a deep tree of single points
INDEXES = ["kdtree", "brute", "brute(memory_mib=0.01)", "delaunay", "warm-kdtree", "warm-kdtree(leafsize=1)"]
HINTED = ["delaunay", "warm-kdtree", "warm-kdtree(leafsize=1)"]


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


@pytest.mark.parametrize("spec", ["kdtree", "brute", "delaunay", "warm-kdtree"])
def test_errors(spec):
    index = regpipe.create("index", spec)
    assert not hasattr(index, "query")  # nothing to query before a build
    with pytest.raises(InputError, match="build: the target has no points"):
        index.build(np.zeros((0, 3)))
    with pytest.raises(InputError, match="build: expected an N x 3"):
        index.build(np.zeros((5, 2)))
    with pytest.raises(InputError, match="build: points must be finite"):
        index.build(np.full((5, 3), np.inf))
    built = index.build(np.zeros((5, 3)))
    with pytest.raises(InputError, match="query: points must be finite"):
        built.query(np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(InputError, match="max_distance"):
        built.query(np.zeros((1, 3)), max_distance=-1.0)


BUILT = {"kdtree": "BuiltKDTree", "brute": "BuiltBruteForce", "delaunay": "BuiltDelaunay",
         "warm-kdtree": "BuiltWarmKDTree"}


@pytest.mark.parametrize("spec", INDEXES)
def test_build_leaves_the_configured_index_as_it_was(spec):
    """A configured index holds only its parameters: building returns a new object and changes nothing."""
    import attrs

    index = regpipe.create("index", spec)
    before = (repr(index), attrs.asdict(index))
    rng = np.random.default_rng(5)
    a, b = rng.uniform(-1, 1, size=(800, 3)), rng.normal(size=(300, 3)) + 10.0  # two targets far apart
    built_a = index.build(a)
    built_b = index.build(b)
    assert (repr(index), attrs.asdict(index)) == before
    assert index == regpipe.create("index", spec)  # equal to a fresh one with the same parameters
    with pytest.raises(attrs.exceptions.FrozenInstanceError):
        index.anything = 1
    assert built_a is not built_b and built_a is not index
    assert type(built_a).__name__ == BUILT[spec.split("(")[0]]
    assert (built_a.index, built_a.targets, built_b.targets) == (index, 800, 300)
    queries = rng.normal(size=(200, 3)) * 3.0
    for built, targets in ((built_a, a), (built_b, b), (built_a, a)):  # the first still answers after the second
        d, i = built.query(queries)
        ref_d, ref_i = reference(targets, queries)
        np.testing.assert_allclose(d, ref_d, rtol=1e-12, atol=1e-12)
        assert (i == ref_i).all()


@pytest.mark.parametrize("spec", INDEXES)
def test_built_indexes_are_frozen(spec):
    import attrs

    built = regpipe.create("index", spec).build(np.eye(3))
    field = attrs.fields(type(built))[0].name
    with pytest.raises(attrs.exceptions.FrozenInstanceError):
        setattr(built, field, None)
    assert repr(built).startswith(f"{type(built).__name__}(index={built.index!r}, targets=3")


@pytest.mark.parametrize("spec", INDEXES)
def test_wrong_hints_still_give_the_exact_answer(spec):
    rng = np.random.default_rng(2)
    targets = rng.uniform(-1, 1, size=(2000, 3))
    queries = rng.uniform(-1.5, 1.5, size=(500, 3))
    ref_d, ref_i = reference(targets, queries)
    index = regpipe.create("index", spec).build(targets)
    worst = np.argmax(np.linalg.norm(targets[:, None] - queries[None, :50], axis=2), axis=0)  # farthest points
    for hint in (
        ref_i,  # right
        rng.integers(-1, len(targets), size=len(queries)),  # random, some -1
        np.full(len(queries), -1),  # none
        np.r_[worst, rng.integers(0, len(targets), size=len(queries) - 50)],  # the worst possible start
    ):
        d, i = index.query(queries, hint=hint)
        np.testing.assert_allclose(d, ref_d, rtol=1e-12, atol=1e-12)
        assert (i == ref_i).all()


@pytest.mark.parametrize("spec", INDEXES)
def test_hints_follow_points_that_move(spec):
    """The ICP pattern: each query's answer seeds its search after a small rigid motion."""
    from scipy.spatial.transform import Rotation

    targets = regpipe.datasets.load("stanford-bunny").points
    rng = np.random.default_rng(3)
    queries = targets[rng.choice(len(targets), 2000, replace=False)] + 0.003
    index = regpipe.create("index", spec).build(targets)
    hint = None
    for step in range(4):
        queries = Rotation.from_rotvec([0.0, 0.02, 0.01]).apply(queries - queries.mean(0)) + queries.mean(0)
        d, i = index.query(queries, max_distance=0.01, hint=hint)
        ref_d, ref_i = cKDTree(targets).query(queries, distance_upper_bound=0.01)
        np.testing.assert_allclose(d, ref_d, rtol=1e-12)
        assert ((i == -1) == np.isinf(ref_d)).all()
        hint = i


@pytest.mark.parametrize("spec", INDEXES)
def test_queries_far_outside_the_hull(spec):
    rng = np.random.default_rng(4)
    targets = rng.normal(size=(1500, 3))
    queries = rng.normal(size=(300, 3)) * 1e3 + rng.choice([-1e4, 1e4], size=(300, 3))
    ref_d, ref_i = reference(targets, queries)
    d, i = regpipe.create("index", spec).build(targets).query(queries)
    np.testing.assert_allclose(d, ref_d, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(targets[i] - queries, axis=1), ref_d, rtol=1e-12)


def _flat_cloud(rng, n, dims):
    """n points spanning a plane (dims=2), a line (1) or a point (0), turned and moved off the axes."""
    from scipy.spatial.transform import Rotation

    coords = np.zeros((n, 3))
    coords[:, :dims] = rng.uniform(-1, 1, size=(n, dims))
    return Rotation.from_rotvec(rng.normal(size=3)).apply(coords) + rng.normal(size=3) * 10


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 300), st.integers(0, 2), st.integers(0, 2**32 - 1), st.booleans())
def test_agree_with_reference_on_flat_clouds(n_targets, dims, seed, duplicate):
    rng = np.random.default_rng(seed)
    targets = _flat_cloud(rng, n_targets, dims)
    if duplicate:
        targets = np.vstack([targets, targets[: n_targets // 2]])
    queries = np.vstack([
        targets[rng.integers(0, len(targets), 20)] + rng.normal(scale=1e-3, size=(20, 3)),  # just off the cloud
        rng.normal(scale=5, size=(20, 3)) + targets.mean(axis=0),  # well off its plane or line
    ])
    ref_d, _ = reference(targets, queries)
    for spec in INDEXES:
        index = regpipe.create("index", spec).build(targets)
        for hint in (None, rng.integers(-1, len(targets), size=len(queries))):
            d, i = index.query(queries, hint=hint)
            np.testing.assert_allclose(d, ref_d, rtol=1e-9, atol=1e-12, err_msg=spec)
            np.testing.assert_allclose(np.linalg.norm(targets[i] - queries, axis=1), ref_d, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("spec", INDEXES)
def test_bad_hints_are_refused(spec):
    index = regpipe.create("index", spec).build(np.eye(3))
    queries = np.zeros((2, 3))
    with pytest.raises(InputError, match="hint"):
        index.query(queries, hint=np.array([0, 3]))  # beyond the target
    with pytest.raises(InputError, match="hint"):
        index.query(queries, hint=np.array([0, -2]))
    with pytest.raises(InputError, match="hint"):
        index.query(queries, hint=np.array([0]))  # one per query point
    with pytest.raises(InputError, match="hint"):
        index.query(queries, hint=np.array([0.0, 1.0]))


class Recording:
    """A real built warm-kdtree that also keeps the hints it was given."""

    def __init__(self, points):
        self.inner = regpipe.create("index", "warm-kdtree").build(points)
        self.hints = []

    def query(self, points, max_distance=None, hint=None):
        self.hints.append(None if hint is None else hint.copy())
        return self.inner.query(points, max_distance, hint=hint)


class IndexWithoutHints:
    """An index written against the protocol before hints existed: ``build`` returns itself, ``query`` has no hint."""

    def build(self, points):
        self.tree = cKDTree(points)
        return self

    def query(self, points, max_distance=None):
        d, i = self.tree.query(points, distance_upper_bound=np.inf if max_distance is None else max_distance)
        i[np.isinf(d)] = -1
        return d, i.astype(np.int64)


def test_icp_passes_last_iterations_answers_as_hints(bunny):
    from conftest import moved

    target = bunny.transformed(moved(10.0, 0.01, bunny.diagonal))
    icp = regpipe.create("registrar", f"icp(max_iterations=5, max_correspondence_distance={0.05 * bunny.diagonal})")
    index = Recording(target.points)
    result = icp.register(bunny, target, regpipe.RigidTransform.identity(), index)
    assert index.hints[0] is None
    for hint, record in zip(index.hints[1:], result.history):
        assert hint.shape == (len(bunny),) and np.count_nonzero(hint >= 0) == record.correspondences
    old_index = regpipe.kit.accepting_hints(IndexWithoutHints().build(target.points))  # what the registry does
    old = icp.register(bunny, target, regpipe.RigidTransform.identity(), old_index)
    np.testing.assert_allclose(old.transform.matrix, result.transform.matrix, atol=1e-12)
