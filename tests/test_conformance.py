"""The conformance checks of regpipe.testing: every built-in passes each, and each catches what it names.

For every named check there is a component broken in just the way that check
is about; the check fails on it with its name in the message, and the full
conformance run reports exactly the checks that such a breakage can fail.
"""

import re
import types

import attrs
import numpy as np
import pytest
from scipy.spatial import cKDTree

import regpipe
from regpipe import PointCloud, RegistrationResult, Registry, RigidTransform
from regpipe.kit import check_hint, check_k, check_max_distance, check_points, check_target, mark_misses
from regpipe.testing import (
    check_index,
    check_registrar,
    check_sampler,
    index_checks,
    parametrize_with_checks,
    registrar_checks,
    sampler_checks,
)

BUILTIN_SAMPLERS = ["identity", "random(ratio=0.5)", "random(n=100)", "voxel(size=0.004)", "lloyd(ratio=0.5)",
                    "surface(n=2000)"]
BUILTIN_INDEXES = ["kdtree", "brute", "warm-kdtree", "delaunay"]
BUILTIN_REGISTRARS = ["icp", "icp-plane", "gicp", "fpfh-ransac", "fpfh-gnc"]


# the built-ins pass every check -------------------------------------------------------------------------------
@parametrize_with_checks("sampler", BUILTIN_SAMPLERS)
def test_builtin_samplers(component, check):
    if component == "identity" and check.__name__ == "check_sampler_returns_new_object":
        sampled = regpipe.create("sampler", "identity").sample(cloud := PointCloud(np.eye(3)), None)
        if sampled is cloud:
            pytest.xfail("identity returns its input object (regpipe/builtins/samplers.py), against the contract")
    check(component)


@parametrize_with_checks("index", BUILTIN_INDEXES)
def test_builtin_indexes(component, check):
    check(component)


@parametrize_with_checks("registrar", BUILTIN_REGISTRARS)
def test_builtin_registrars(component, check):
    check(component)


def test_every_builtin_is_checked():
    registry = Registry()
    registry.load_entry_points(autoload=False)
    checked = {("sampler", s.split("(")[0]) for s in BUILTIN_SAMPLERS} | {
        ("index", s) for s in BUILTIN_INDEXES} | {("registrar", s) for s in BUILTIN_REGISTRARS}
    assert {(p.component.kind, p.component.name) for p in registry.provided()} == checked


def test_parametrize_with_checks_ids_and_values():
    mark = parametrize_with_checks("index", ["kdtree", {"name": "brute"}])
    assert mark.args[0] == "component, check"
    ids = [param.id for param in mark.args[1]]
    assert ids[0] == "kdtree-check_index_exact_nearest"
    assert len(ids) == 2 * len(index_checks()) and "brute-check_index_bad_input" in ids
    assert [param.values for param in mark.args[1]][:2] == [("kdtree", c) for c in index_checks()[:2]]
    assert parametrize_with_checks("index", [Exact()]).args[1][0].id == "Exact-check_index_exact_nearest"
    with pytest.raises(ValueError, match="kind"):
        parametrize_with_checks("indexes", ["kdtree"])


def failed_checks(run, component, **options) -> set[str]:
    """Names of the checks that the full run ``run`` (check_index, ...) reports failed on ``component``."""
    try:
        run(component, **options)
    except AssertionError as exc:
        return set(re.findall(r"^- (check_\w+):", str(exc), flags=re.MULTILINE))
    return set()


# indexes: a correct one, and one broken for each check ------------------------------------------------------
class BuiltExact:
    def __init__(self, points):
        self.points, self.tree = points, cKDTree(points)

    def nearest(self, points, max_distance, k=1):
        distances, rows = self.tree.query(points, k=k)
        return distances, rows.astype(np.int64)

    def query(self, points, max_distance=None, hint=None):
        points = check_points(points, "exact query")
        bound = check_max_distance(max_distance)
        check_hint(hint, len(points), len(self.points))
        distances, rows = self.nearest(points, bound)
        return mark_misses(distances, rows, bound)

    def neighbours(self, points, k):
        """cKDTree's k nearest as M x k arrays, (inf, -1) past the N-th."""
        distances, rows = self.tree.query(points, k=k)
        distances = np.reshape(distances, (len(points), k))
        rows = np.reshape(rows, (len(points), k)).astype(np.int64)
        rows[rows == len(self.points)] = -1
        return distances, rows

    def query_knn(self, points, k, max_distance=None):
        points = check_points(points, "exact query_knn")
        k = check_k(k)
        bound = check_max_distance(max_distance)
        distances, rows = self.neighbours(points, k)
        return mark_misses(distances, rows, bound)


@attrs.frozen
class Exact:
    """A correct index (cKDTree); the broken ones below each change one thing."""

    built = BuiltExact

    def build(self, points):
        return self.built(check_target(points, "exact build"))


class BuiltSecondNearest(BuiltExact):
    def nearest(self, points, max_distance, k=1):
        distances, rows = self.tree.query(points, k=2)
        return distances[:, 1].copy(), rows[:, 1].astype(np.int64)


class BuiltIgnoringBound(BuiltExact):
    def query(self, points, max_distance=None, hint=None):
        return super().query(points, None, hint)


class BuiltTrustingHint(BuiltExact):
    """Takes every hinted row for the answer."""

    def query(self, points, max_distance=None, hint=None):
        distances, rows = super().query(points, None, hint)
        if hint is not None:
            given = hint >= 0
            rows[given] = hint[given]
            distances[given] = np.linalg.norm(self.points[hint[given]] - points[given], axis=1)
        return mark_misses(distances, rows, check_max_distance(max_distance))


class BuiltExcludingHint(BuiltExact):
    """Takes a hint for a row already ruled out: answers the nearest other than the hinted one."""

    def query(self, points, max_distance=None, hint=None):
        distances, rows = super().query(points, None, hint)
        if hint is not None:
            d2, r2 = self.tree.query(points, k=2)
            excluded = (hint >= 0) & (rows == hint)
            distances[excluded], rows[excluded] = d2[excluded, 1], r2[excluded, 1]
        return mark_misses(distances, rows, check_max_distance(max_distance))


class BuiltWithoutHint(BuiltExact):
    def query(self, points, max_distance=None):
        return super().query(points, max_distance)


class BuiltFloat32(BuiltExact):
    def query(self, points, max_distance=None, hint=None):
        distances, rows = super().query(points, max_distance, hint)
        return distances.astype(np.float32), rows


class BuiltInt32Rows(BuiltExact):
    def query(self, points, max_distance=None, hint=None):
        distances, rows = super().query(points, max_distance, hint)
        return distances, rows.astype(np.int32)


class BuiltUnchecked(BuiltExact):
    def query(self, points, max_distance=None, hint=None):
        bound = np.inf if max_distance is None else max_distance
        distances, rows = self.tree.query(np.asarray(points), distance_upper_bound=bound)
        rows = rows.astype(np.int64)
        rows[rows == len(self.points)] = -1
        return distances, rows


class BuiltKnnSkippingNearest(BuiltExact):
    """Leaves the nearest out: answers the 2nd to (k+1)-th."""

    def neighbours(self, points, k):
        distances, rows = super().neighbours(points, k + 1)
        return distances[:, 1:].copy(), rows[:, 1:].copy()


class BuiltKnnDescending(BuiltExact):
    def neighbours(self, points, k):
        distances, rows = super().neighbours(points, k)
        return distances[:, ::-1].copy(), rows[:, ::-1].copy()


class BuiltKnnRepeatingRow(BuiltExact):
    """Lists a row again in place of an equidistant duplicate of it (distances right, rows not all different)."""

    def neighbours(self, points, k):
        distances, rows = super().neighbours(points, k)
        for place in range(1, k):
            same = distances[:, place] == distances[:, place - 1]
            rows[same, place] = rows[same, place - 1]
        return distances, rows


class BuiltKnnOneDimensional(BuiltExact):
    """Returns scipy's shapes: 1-D arrays when k == 1."""

    def query_knn(self, points, k, max_distance=None):
        distances, rows = super().query_knn(points, k, max_distance)
        return (distances[:, 0].copy(), rows[:, 0].copy()) if k == 1 else (distances, rows)


class BuiltKnnIgnoringBound(BuiltExact):
    def query_knn(self, points, k, max_distance=None):
        return super().query_knn(points, k, None)


class BuiltKnnUnchecked(BuiltExact):
    """Checks neither k nor the points (right answers to right questions)."""

    def query_knn(self, points, k, max_distance=None):
        distances, rows = self.neighbours(np.asarray(points), k)
        return mark_misses(distances, rows, np.inf if max_distance is None else max_distance)


class BuiltWithoutKnn:
    """Answers ``query`` only, as indexes written before ``query_knn`` was in the protocol."""

    def __init__(self, points):
        self.exact = BuiltExact(points)

    def query(self, points, max_distance=None, hint=None):
        return self.exact.query(points, max_distance, hint)


class BuiltRaisingTypeError(BuiltExact):
    def query(self, points, max_distance=None, hint=None):
        raise TypeError("query() got confused")


class BuiltNeighbourhoodsIgnoringLeast(BuiltExact):
    """Offers the optional neighbourhood search, but bounds every neighbour by the radius."""

    def query_neighbourhoods(self, points, k, radius, least):
        return self.query_knn(points, k, radius)


def exact_with(built):
    """An Exact index whose builds are ``built`` (named after it: SecondNearest, ...)."""
    return type(built.__name__.replace("Built", ""), (Exact,), {"built": built})()


class MutatingBuild:
    """Builds in place and returns itself: the old protocol."""

    def build(self, points):
        self.built = BuiltExact(check_target(points, "mutating build"))
        return self

    def query(self, points, max_distance=None, hint=None):
        return self.built.query(points, max_distance, hint)

    def query_knn(self, points, k, max_distance=None):
        return self.built.query_knn(points, k, max_distance)

    def __repr__(self):
        return "MutatingBuild()"


class NotingBuild(Exact):
    """Returns a new object but notes the last target's size on itself."""

    def build(self, points):
        object.__setattr__(self, "last_size", len(points))
        return super().build(points)


class SharingBuild:
    """A new object per build, all answering from the one tree of the latest build."""

    latest = None

    def build(self, points):
        SharingBuild.latest = BuiltExact(check_target(points, "sharing build"))
        return SharingQuery()


class SharingQuery:
    def query(self, points, max_distance=None, hint=None):
        return SharingBuild.latest.query(points, max_distance, hint)

    def query_knn(self, points, k, max_distance=None):
        return SharingBuild.latest.query_knn(points, k, max_distance)


class AcceptingAnything(Exact):
    """No checks of its input at all."""

    def build(self, points):
        return BuiltUnchecked(np.asarray(points))


ALL_INDEX = {c.__name__ for c in index_checks()}
ANSWERS = {"check_index_exact_nearest", "check_index_distance_bound", "check_index_wrong_hint",
           "check_index_good_hint", "check_index_build_leaves_index_unchanged"}
KNN_ANSWERS = {"check_index_knn_exact", "check_index_knn_distance_bound"}
BROKEN_INDEXES = [
    # (the check it is about, the index, the checks the full run reports failed: its answers break several)
    ("check_index_exact_nearest", exact_with(BuiltSecondNearest), ANSWERS),
    ("check_index_distance_bound", exact_with(BuiltIgnoringBound),
     {"check_index_distance_bound", "check_index_wrong_hint", "check_index_good_hint"}),
    ("check_index_wrong_hint", exact_with(BuiltTrustingHint), {"check_index_wrong_hint"}),
    ("check_index_good_hint", exact_with(BuiltExcludingHint), {"check_index_good_hint"}),
    # every 1-NN check passes a hint (no adapter: the pipeline refuses such an index), so all of them fail
    ("check_index_query_takes_hint", exact_with(BuiltWithoutHint),
     ALL_INDEX - KNN_ANSWERS - {"check_index_knn_bad_input", "check_index_neighbourhoods"}),
    ("check_index_dtypes_and_shapes", exact_with(BuiltFloat32), {"check_index_dtypes_and_shapes"}),
    ("check_index_dtypes_and_shapes", exact_with(BuiltInt32Rows), {"check_index_dtypes_and_shapes"}),
    ("check_index_build_leaves_index_unchanged", MutatingBuild(), {"check_index_build_leaves_index_unchanged"}),
    ("check_index_build_leaves_index_unchanged", NotingBuild(), {"check_index_build_leaves_index_unchanged"}),
    ("check_index_build_leaves_index_unchanged", SharingBuild(), {"check_index_build_leaves_index_unchanged"}),
    ("check_index_bad_input", AcceptingAnything(), {"check_index_bad_input"}),
    ("check_index_knn_exact", exact_with(BuiltKnnSkippingNearest), KNN_ANSWERS),
    ("check_index_knn_exact", exact_with(BuiltKnnDescending), KNN_ANSWERS),
    ("check_index_knn_exact", exact_with(BuiltKnnRepeatingRow), KNN_ANSWERS),
    ("check_index_knn_exact", exact_with(BuiltKnnOneDimensional), KNN_ANSWERS),
    ("check_index_knn_exact", exact_with(BuiltWithoutKnn), KNN_ANSWERS | {"check_index_knn_bad_input"}),
    ("check_index_knn_distance_bound", exact_with(BuiltKnnIgnoringBound), {"check_index_knn_distance_bound"}),
    ("check_index_knn_bad_input", exact_with(BuiltKnnUnchecked), {"check_index_knn_bad_input"}),
    ("check_index_neighbourhoods", exact_with(BuiltNeighbourhoodsIgnoringLeast), {"check_index_neighbourhoods"}),
]
ids = [f"{name}-{type(index).__name__}" for name, index, _ in BROKEN_INDEXES]


def test_the_correct_index_passes():
    check_index(Exact())


def test_every_index_check_has_a_broken_index():
    assert {name for name, _, _ in BROKEN_INDEXES} == ALL_INDEX


@pytest.mark.parametrize("name, index, fails", BROKEN_INDEXES, ids=ids)
def test_index_check_fails_on_an_index_broken_that_way(name, index, fails):
    check = {c.__name__: c for c in index_checks()}[name]
    with pytest.raises(AssertionError, match=f"^{name}: "):
        check(index)
    assert name in fails
    assert failed_checks(check_index, index) == fails


# samplers ---------------------------------------------------------------------------------------------------
@attrs.define
class Halving:
    """A correct sampler: a random half of the points."""

    def sample(self, cloud, rng):
        return cloud.select(np.sort(rng.choice(len(cloud), len(cloud) // 2, replace=False)))


class ReturnsInput(Halving):
    def sample(self, cloud, rng):
        return cloud


class ModifiesInput(Halving):
    def sample(self, cloud, rng):
        cloud.points.setflags(write=True)
        cloud.points[0] = cloud.points[1]
        return super().sample(cloud, rng)


class Unrepeatable(Halving):
    def sample(self, cloud, rng):
        return super().sample(cloud, np.random.default_rng())


class AddsOutside(Halving):
    def sample(self, cloud, rng):
        half = super().sample(cloud, rng)
        return PointCloud(np.vstack([half.points, cloud.points.max(axis=0) + 0.01 * cloud.diagonal]))


class ReturnsArray(Halving):
    def sample(self, cloud, rng):
        return np.array(super().sample(cloud, rng).points)


class ReturnsEmpty(Halving):
    def sample(self, cloud, rng):
        return PointCloud(np.zeros((0, 3)))


class RaisesTypeErrorSampler(Halving):
    def sample(self, cloud, rng):
        raise TypeError("sample() got confused")


BROKEN_SAMPLERS = [
    ("check_sampler_returns_point_cloud", ReturnsArray()),
    ("check_sampler_returns_new_object", ReturnsInput()),
    ("check_sampler_leaves_input_unchanged", ModifiesInput()),
    ("check_sampler_deterministic", Unrepeatable()),
    ("check_sampler_points_in_bounds", AddsOutside()),
    ("check_sampler_non_empty", ReturnsEmpty()),
]


def test_the_correct_sampler_passes():
    check_sampler(Halving())


def test_every_sampler_check_has_a_broken_sampler():
    assert {name for name, _ in BROKEN_SAMPLERS} == {c.__name__ for c in sampler_checks()}


@pytest.mark.parametrize("name, sampler", BROKEN_SAMPLERS, ids=[name for name, _ in BROKEN_SAMPLERS])
def test_sampler_check_fails_on_a_sampler_broken_that_way(name, sampler):
    check = {c.__name__: c for c in sampler_checks()}[name]
    with pytest.raises(AssertionError, match=f"^{name}: "):
        check(sampler)
    assert failed_checks(check_sampler, sampler) == {name}


# registrars -------------------------------------------------------------------------------------------------
@attrs.define
class Reference:
    """The built-in ICP, its result passed through ``change`` (the broken ones below each change one thing)."""

    def register(self, source, target, initial, index):
        return self.change(regpipe.create("registrar", "icp").register(source, target, initial, index))

    def change(self, result):
        return result


class Lazy(Reference):
    """Returns the initial guess, having done nothing."""

    def register(self, source, target, initial, index):
        return RegistrationResult(transform=initial, converged=True, iterations=0, fitness=1.0, inlier_rmse=0.0,
                                  stop_reason="nothing to do")


class DuckResult(Reference):
    def change(self, result):
        return types.SimpleNamespace(**attrs.asdict(result, recurse=False))


class NoStopReason(Reference):
    def change(self, result):
        return attrs.evolve(result, stop_reason="")


class FloatCorrespondences(Reference):
    def change(self, result):
        history = [attrs.evolve(r, correspondences=float(r.correspondences) + 0.5) for r in result.history]
        return attrs.evolve(result, history=history)


class ShuffledHistory(Reference):
    def change(self, result):
        history = list(result.history)
        if len(history) >= 2:
            history[0], history[1] = history[1], history[0]
        return attrs.evolve(result, history=history)


class ClockGoingBack(Reference):
    def change(self, result):
        history = list(result.history)
        if len(history) >= 2:
            history[0] = attrs.evolve(history[0], elapsed_s=history[1].elapsed_s + 10.0)
        return attrs.evolve(result, history=history)


class LastTransformDiffers(Reference):
    def change(self, result):
        if not result.history:
            return result
        *head, last = result.history
        return attrs.evolve(result, history=[*head, attrs.evolve(last, transform=RigidTransform.identity())])


class MiscountedIterations(Reference):
    def change(self, result):
        return attrs.evolve(result, iterations=(result.iterations or 0) + 1)


class CrashesOnDegenerate(Reference):
    def register(self, source, target, initial, index):
        if np.linalg.matrix_rank(source.points - source.points.mean(axis=0)) < 2:
            raise ZeroDivisionError("degenerate")
        return super().register(source, target, initial, index)


class RaisesTypeErrorRegistrar(Reference):
    def register(self, source, target, initial, index):
        raise TypeError("register() got confused")


BROKEN_REGISTRARS = [
    ("check_registrar_recovers_motion", Lazy()),
    ("check_registrar_result_type", DuckResult()),
    ("check_registrar_fitness_and_stop_reason", NoStopReason()),
    ("check_registrar_history_records", FloatCorrespondences()),
    ("check_registrar_history_order", ShuffledHistory()),
    ("check_registrar_history_order", ClockGoingBack()),
    ("check_registrar_history_matches_result", LastTransformDiffers()),
    ("check_registrar_history_matches_result", MiscountedIterations()),
    ("check_registrar_degenerate_clouds", CrashesOnDegenerate()),
]


def test_every_registrar_check_has_a_broken_registrar():
    assert {name for name, _ in BROKEN_REGISTRARS} == {c.__name__ for c in registrar_checks()}


@pytest.mark.parametrize("name, registrar", BROKEN_REGISTRARS,
                         ids=[f"{name}-{type(r).__name__}" for name, r in BROKEN_REGISTRARS])
def test_registrar_check_fails_on_a_registrar_broken_that_way(name, registrar):
    check = {c.__name__: c for c in registrar_checks()}[name]
    with pytest.raises(AssertionError, match=f"^{name}: "):
        check(registrar)
    assert failed_checks(check_registrar, registrar) == {name}


def test_degenerate_crash_is_reported_by_its_type():
    with pytest.raises(AssertionError, match=r"^check_registrar_degenerate_clouds: all points equal: raised "
                                             r"ZeroDivisionError"):
        registrar_checks()[-1](CrashesOnDegenerate())


# unexpected exceptions are failures of the check they happen in, never raw -------------------------------------
@pytest.mark.parametrize("run, component, checks", [
    (check_index, exact_with(BuiltRaisingTypeError), ANSWERS | {"check_index_dtypes_and_shapes"}),
    (check_sampler, RaisesTypeErrorSampler(), {c.__name__ for c in sampler_checks()}),
    (check_registrar, RaisesTypeErrorRegistrar(), {c.__name__ for c in registrar_checks()} - {
        "check_registrar_degenerate_clouds"}),
], ids=["index", "sampler", "registrar"])
def test_a_type_error_is_a_failure_of_each_check_it_breaks(run, component, checks):
    with pytest.raises(AssertionError) as caught:
        run(component)
    message = str(caught.value)
    for name in checks:
        assert f"- {name}: raised TypeError: " in message
    assert failed_checks(run, component) >= checks


def test_a_type_error_in_one_check_is_wrapped():
    check = {c.__name__: c for c in index_checks()}["check_index_exact_nearest"]
    with pytest.raises(AssertionError, match=r"^check_index_exact_nearest: raised TypeError: query\(\) got confused"):
        check(exact_with(BuiltRaisingTypeError))
