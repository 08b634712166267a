import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st
from scipy.spatial import cKDTree

import regpipe
import regpipe.kit
from regpipe import InputError

# brute(memory_mib=0.01) forces many small batches; warm-kdtree(leafsize=1) a deep tree of single points
INDEXES = ["kdtree", "brute", "brute(memory_mib=0.01)", "delaunay", "warm-kdtree", "warm-kdtree(leafsize=1)"]
# delaunay takes seconds on the Bunny scans and on moving hints: slow in those two tests (the others run it)
INDEXES_DELAUNAY_SLOW = [pytest.param(spec, marks=pytest.mark.slow) if spec == "delaunay" else spec for spec in INDEXES]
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


@pytest.mark.parametrize("spec", INDEXES_DELAUNAY_SLOW)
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
@pytest.mark.slow  # a property over many random clouds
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


@pytest.mark.parametrize("spec", INDEXES_DELAUNAY_SLOW)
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
@pytest.mark.slow  # a property over many random clouds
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
    from regpipe.testing import rotated

    target = bunny.transformed(rotated(10.0, 0.01, bunny.diagonal, seed=1))
    icp = regpipe.create("registrar", f"icp(max_iterations=5, max_correspondence_distance={0.05 * bunny.diagonal})")
    index = Recording(target.points)
    result = icp.register(bunny, target, regpipe.RigidTransform.identity(), index)
    assert index.hints[0] is None
    for hint, record in zip(index.hints[1:], result.history):
        assert hint.shape == (len(bunny),) and np.count_nonzero(hint >= 0) == record.correspondences
    plain = icp.register(bunny, target, regpipe.RigidTransform.identity(), regpipe.create("index", "kdtree").build(target.points))
    np.testing.assert_allclose(plain.transform.matrix, result.transform.matrix, atol=1e-12)  # hints change nothing


# k nearest neighbours -------------------------------------------------------------------------------------------
def knn_reference(targets, queries, k, bound=None):
    """cKDTree's k-NN as M x k arrays, (inf, -1) past the bound or the N-th neighbour; a target at the bound counts."""
    upper = np.inf if bound is None else np.nextafter(bound, np.inf)
    d, i = cKDTree(targets).query(queries, k=k, distance_upper_bound=upper)
    d, i = np.reshape(d, (len(queries), k)), np.reshape(i, (len(queries), k)).astype(np.int64)
    i[i == len(targets)] = -1
    return d, i


def assert_knn(targets, queries, k, answer, bound=None, rtol=1e-9):
    """Exact to ``rtol``: distances as cKDTree's, ascending, rows at those distances (any of equidistant ones),
    no row twice in a row of the answer, (inf, -1) exactly where cKDTree has no neighbour."""
    d, i = answer
    ref_d, _ = knn_reference(targets, queries, k, bound)
    assert d.shape == i.shape == (len(queries), k) and d.dtype == np.float64 and i.dtype == np.int64
    missing = ~np.isfinite(ref_d)
    np.testing.assert_array_equal(np.isinf(d), missing)
    assert (i[missing] == -1).all() and (i[~missing] >= 0).all() and (i < len(targets)).all()
    np.testing.assert_allclose(d[~missing], ref_d[~missing], rtol=rtol, atol=1e-12)
    assert (d[:, 1:] >= d[:, :-1]).all()  # ascending, misses (inf) last
    found = np.where(missing, 0, i)
    actual = np.linalg.norm(targets[found] - queries[:, None, :], axis=2)
    np.testing.assert_allclose(actual[~missing], ref_d[~missing], rtol=rtol, atol=1e-12)
    for row in i:
        kept = row[row >= 0]
        assert len(np.unique(kept)) == len(kept)


@pytest.mark.parametrize("spec", INDEXES)
@pytest.mark.parametrize("k", [1, 5, 20])
def test_knn_matches_reference(spec, k):
    rng = np.random.default_rng(10)
    targets = rng.uniform(-1, 1, size=(2000, 3))
    targets[1500:1700] = targets[:200]  # duplicates: each is a neighbour of its own, at the same distance
    queries = np.vstack([rng.uniform(-1.5, 1.5, size=(300, 3)), targets[:40], rng.normal(size=(20, 3)) * 50])
    built = regpipe.create("index", spec).build(targets)
    for bound in (None, 0.12, 0.3):
        assert_knn(targets, queries, k, built.query_knn(queries, k, bound), bound)


@pytest.mark.parametrize("spec", INDEXES)
def test_knn_more_neighbours_than_targets(spec):
    rng = np.random.default_rng(11)
    targets = rng.normal(size=(9, 3))
    targets[7:] = targets[:2]
    queries = rng.normal(size=(30, 3)) * 2
    built = regpipe.create("index", spec).build(targets)
    for k, bound in ((9, None), (10, None), (25, None), (25, 1.0)):
        d, i = built.query_knn(queries, k, bound)
        assert_knn(targets, queries, k, (d, i), bound)
        if bound is None:
            assert (i[:, :9] >= 0).all() and (i[:, 9:] == -1).all() and np.isinf(d[:, 9:]).all()
            assert (np.sort(i[:, :9], axis=1) == np.arange(9)).all()  # every target, duplicates included


@pytest.mark.parametrize("spec", INDEXES)
def test_knn_no_queries_and_bad_input(spec):
    built = regpipe.create("index", spec).build(np.random.default_rng(12).normal(size=(50, 3)))
    for k in (1, 7):
        d, i = built.query_knn(np.zeros((0, 3)), k)
        assert d.shape == i.shape == (0, k) and d.dtype == np.float64 and i.dtype == np.int64
    for k in (0, -3, 2.5, 2.0, True, None, "3"):
        with pytest.raises(InputError, match="k must be an integer"):
            built.query_knn(np.zeros((2, 3)), k)
    with pytest.raises(InputError, match="query_knn: expected an N x 3"):
        built.query_knn(np.zeros((2, 2)), 3)
    with pytest.raises(InputError, match="query_knn: points must be finite"):
        built.query_knn(np.array([[np.nan, 0.0, 0.0]]), 3)
    with pytest.raises(InputError, match="max_distance"):
        built.query_knn(np.zeros((2, 3)), 3, max_distance=0.0)
    d, i = built.query_knn(np.zeros((2, 3)), np.int32(3))  # numpy integers are integers
    assert d.shape == (2, 3)


@pytest.mark.parametrize("spec", INDEXES)
def test_knn_of_the_targets_themselves_read_only(spec):
    """What normals estimation asks: the k nearest of every target point, the target's read-only points."""
    cloud = regpipe.datasets.load("stanford-bunny")
    points = cloud.points[::7]
    assert not points.flags.writeable
    built = regpipe.create("index", spec).build(points)
    d, i = built.query_knn(points, 20)
    assert_knn(np.array(points), np.array(points), 20, (d, i))
    assert (d[:, 0] == 0).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 120), st.integers(1, 30), st.integers(1, 30), st.integers(0, 2**32 - 1), st.booleans())
# warm-kdtree(leafsize=1) once split a one-point node at a point of its neighbour: that point's cell was empty
@example(n_targets=19, n_queries=20, k=1, seed=24, bounded=True)
@pytest.mark.slow  # a property over many random clouds
def test_knn_agrees_with_reference_on_clouds_with_duplicates(n_targets, n_queries, k, seed, bounded):
    rng = np.random.default_rng(seed)
    targets = rng.integers(0, 4, size=(n_targets, 3)).astype(float)  # many duplicates and exact ties
    queries = rng.integers(-1, 5, size=(n_queries, 3)).astype(float)
    bound = 1.5 if bounded else None
    for spec in INDEXES:
        assert_knn(targets, queries, k, regpipe.create("index", spec).build(targets).query_knn(queries, k, bound),
                   bound)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 200), st.integers(0, 2), st.integers(0, 2**32 - 1), st.booleans(), st.sampled_from([1, 6, 20]))
@pytest.mark.slow  # a property over many random clouds
def test_knn_agrees_with_reference_on_flat_clouds(n_targets, dims, seed, duplicate, k):
    rng = np.random.default_rng(seed)
    targets = _flat_cloud(rng, n_targets, dims)
    if duplicate:
        targets = np.vstack([targets, targets[: n_targets // 2]])
    queries = np.vstack([
        targets[rng.integers(0, len(targets), 15)] + rng.normal(scale=1e-3, size=(15, 3)),  # just off the cloud
        rng.normal(scale=5, size=(15, 3)) + targets.mean(axis=0),  # well off its plane or line
    ])
    for spec in INDEXES:
        built = regpipe.create("index", spec).build(targets)
        for bound in (None, 0.5):
            assert_knn(targets, queries, k, built.query_knn(queries, k, bound), bound)


@pytest.mark.parametrize("leafsize", [1, 2, 3])
@pytest.mark.slow  # 59 clouds, each built and queried
def test_warm_kdtree_with_tiny_leaves_finds_every_bounded_neighbour(leafsize):
    """Leaves of one or two points leave nodes with one row, or none: each must still be cut so its points lie in
    its cell, or the search stops early (an exact neighbour within the bound was missed)."""
    rng = np.random.default_rng(5)
    for n in range(1, 60):
        targets = rng.integers(0, 4, size=(n, 3)).astype(float)
        queries = rng.integers(-1, 5, size=(40, 3)).astype(float)
        built = regpipe.create("index", f"warm-kdtree(leafsize={leafsize})").build(targets)
        for bound in (None, 1.5, 2.5):
            reference = knn_reference(targets, queries, 1, bound)[0][:, 0]
            np.testing.assert_array_equal(built.query(queries, bound)[0], reference)
            assert_knn(targets, queries, min(3, n), built.query_knn(queries, min(3, n), bound), bound)


def test_warm_kdtree_answers_the_same_on_any_number_of_threads():
    """Its build and queries run by ranges on threads (regpipe.kit.threads): large enough to use them, and every
    answer bit for bit the one-thread answer, and cKDTree's."""
    rng = np.random.default_rng(9)
    targets = rng.normal(size=(60_000, 3))  # past the threaded build's threshold
    queries = targets[:30_000] + rng.normal(scale=0.01, size=(30_000, 3))
    answers = {}
    for workers in (1, 2, 3):
        built = regpipe.create("index", f"warm-kdtree(workers={workers})").build(targets)
        distances, rows = built.query(queries, 0.05)
        hinted = built.query(queries + 0.001, 0.05, hint=rows)
        knn = built.query_knn(queries[:5000], 8)
        answers[workers] = (distances, rows, *hinted, *knn)
    for workers in (2, 3):
        for mine, alone in zip(answers[workers], answers[1]):
            np.testing.assert_array_equal(mine, alone)
    expected, _ = cKDTree(targets).query(queries, distance_upper_bound=0.05)
    np.testing.assert_array_equal(answers[1][0], expected)


@pytest.mark.parametrize("spec", ["warm-kdtree", "warm-kdtree(leafsize=1)", "warm-kdtree(workers=1)"])
def test_warm_kdtree_neighbourhoods_are_the_nearest_k_within_the_radius_but_never_fewer_than_the_least(spec):
    """query_neighbourhoods' one search gives what two would: cKDTree's nearest k, those past the radius dropped
    except the nearest ``least``; on a cloud with dense and sparse parts, with duplicates, and queries far away."""
    rng = np.random.default_rng(12)
    dense = rng.uniform(0, 1, (3000, 3))
    sparse = rng.uniform(2, 6, (400, 3))
    targets = np.vstack([dense, sparse, dense[:50]])  # 50 points twice
    queries = np.vstack([targets[::3], rng.uniform(-1, 7, (300, 3)), [[100.0, 0.0, 0.0]]])
    built = regpipe.create("index", spec).build(targets)
    reference_d, reference_rows = cKDTree(targets).query(queries, 12)
    for radius, least in ((0.1, 5), (0.1, 1), (0.5, 12), (1e-9, 3), (np.inf, 4)):
        d, rows = built.query_neighbourhoods(queries, 12, radius, least)
        keep = reference_d <= radius
        keep[:, :least] = True
        np.testing.assert_allclose(d, np.where(keep, reference_d, np.inf), rtol=1e-12, atol=0)
        assert ((rows >= 0) == keep).all()
        np.testing.assert_allclose(np.linalg.norm(targets[rows[keep]] - np.repeat(queries, 12, 0).reshape(
            len(queries), 12, 3)[keep], axis=1), reference_d[keep], rtol=1e-12)  # rows at those distances (ties
        # may swap equidistant rows)
    assert (built.query_neighbourhoods(queries, 12, 0.1, 5)[1][3000 // 3 + 5:3400 // 3, 5:] == -1).mean() > 0.5
    with pytest.raises(InputError):
        built.query_neighbourhoods(queries, 0, 0.1, 5)
    d, rows = built.query_neighbourhoods(queries[:0], 4, 0.1, 2)
    assert d.shape == rows.shape == (0, 4)
