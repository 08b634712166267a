"""Conformance checks: does a component keep its role's contract?  In the style of scikit-learn's check_estimator.

Each property of a role's contract (regpipe/protocols.py) is one named check,
a function ``check_<role>_<property>(component, registry=None)``.  ``component``
is a spec (a string such as ``"kdtree(leafsize=8)"``, a mapping or a
:class:`~regpipe.spec.ComponentSpec`, built through ``registry``, by default
:func:`regpipe.default_registry`; a fresh component for every check) or the
component object itself (used as it is by every check).  A check that finds a
broken contract raises an AssertionError whose message starts with the check's
name; any other exception inside a check (a TypeError, say) becomes such an
AssertionError too, ``"check_x: raised TypeError: ..."``.

:func:`check_index`, :func:`check_sampler` and :func:`check_registrar` run
every check of their role and raise one AssertionError listing each failed
check.  In a plugin's tests, :func:`parametrize_with_checks` makes one test per
component and check::

    from regpipe.testing import parametrize_with_checks

    @parametrize_with_checks("index", ["my-index", MyIndex()])
    def test_conformance(component, check):
        check(component)

:func:`index_checks`, :func:`sampler_checks` and :func:`registrar_checks` list
the checks themselves.
"""

from __future__ import annotations

import contextvars
import functools
import inspect
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from regpipe.cloud import PointCloud
from regpipe.errors import InputError
from regpipe.kit.index_checks import takes_hint
from regpipe.registry import Registry, default_registry
from regpipe.result import IterationRecord, RegistrationResult
from regpipe.spec import ComponentSpec, parse_spec
from regpipe.testing.fixtures import angle_to, bunny_mesh_subset, bunny_subset, rotated
from regpipe.transform import RigidTransform

__all__ = [
    "check_index", "check_index_bad_input", "check_index_build_leaves_index_unchanged",
    "check_index_distance_bound", "check_index_dtypes_and_shapes", "check_index_exact_nearest",
    "check_index_good_hint", "check_index_knn_bad_input", "check_index_knn_distance_bound", "check_index_knn_exact",
    "check_index_neighbourhoods", "check_index_query_takes_hint", "check_index_wrong_hint",
    "check_registrar", "check_registrar_degenerate_clouds", "check_registrar_fitness_and_stop_reason",
    "check_registrar_history_matches_result", "check_registrar_history_order", "check_registrar_history_records",
    "check_registrar_recovers_motion", "check_registrar_result_type",
    "check_sampler", "check_sampler_deterministic", "check_sampler_leaves_input_unchanged",
    "check_sampler_non_empty", "check_sampler_points_in_bounds", "check_sampler_returns_new_object",
    "check_sampler_returns_point_cloud",
    "check_coarse", "check_coarse_featureless_input", "check_coarse_iterations_and_history",
    "check_coarse_recovers_large_rotations", "check_coarse_seeded",
    "coarse_checks", "describe", "index_checks", "parametrize_with_checks", "registrar_checks", "sampler_checks",
]

Check = Callable[..., None]
_CHECKS: dict[str, list[Check]] = {"sampler": [], "index": [], "registrar": [], "coarse": []}


# plumbing ---------------------------------------------------------------------------------------------------
def describe(component: Any) -> str:
    """A short label for ``component``: the spec as written, or the object's class name (test ids use it)."""
    if isinstance(component, str):
        return component.strip()
    if isinstance(component, (Mapping, ComponentSpec)):
        try:
            return str(parse_spec(component))
        except Exception:  # a malformed spec still needs a label; the checks report what is wrong with it
            return repr(component)
    return type(component).__name__


def _create(kind: str, component: Any, registry: Registry | None) -> Any:
    """The component to check: a spec built through ``registry`` (a fresh one each call), an object as it is."""
    if isinstance(component, (str, Mapping, ComponentSpec)):
        return (registry or default_registry()).create(kind, component)
    return component


class _Failed(AssertionError):
    """A failed requirement inside a check (raised by :func:`_require`; survives ``python -O``)."""


def _require(condition: Any, message: str | Callable[[], str]) -> None:
    """Fail with ``message`` (a string, or a function making one: only called on failure) unless ``condition``."""
    if not condition:
        raise _Failed(message() if callable(message) else message)


def _where(exc: BaseException) -> str:
    """`` (at FILE:LINE in FUNCTION)``, where ``exc`` was raised, for messages that lose the traceback."""
    frames = traceback.extract_tb(exc.__traceback__)
    return f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno} in {frames[-1].name})" if frames else ""


def _named_check(kind: str):
    """Register a check of ``kind``; its failures and unexpected exceptions become ``AssertionError('name: ...')``."""

    def decorate(function: Callable[..., None]) -> Check:
        name = function.__name__
        options = tuple(p.name for p in inspect.signature(function).parameters.values() if p.kind is p.KEYWORD_ONLY)

        @functools.wraps(function)
        def check(component: Any, registry: Registry | None = None, **kwargs: Any) -> None:
            try:
                function(component, registry, **kwargs)
            except _Failed as exc:
                raise AssertionError(f"{name}: {exc}") from None
            except Exception as exc:  # the component's own asserts included: they are not the check's findings
                raise AssertionError(f"{name}: raised {type(exc).__name__}: {exc}{_where(exc)}") from exc

        check.kind = kind
        check.options = options
        _CHECKS[kind].append(check)
        return check

    return decorate


# Within one full run, the checks that look at the same registration share it (see _registered).
_shared: contextvars.ContextVar[dict | None] = contextvars.ContextVar("regpipe_testing_shared", default=None)


def _run_checks(kind: str, component: Any, registry: Registry | None, **options: Any) -> None:
    """Run every check of ``kind`` on ``component``; one AssertionError listing each that failed."""
    checks = _CHECKS[kind]
    failures = []
    token = _shared.set({})
    try:
        for check in checks:
            try:
                check(component, registry, **{k: v for k, v in options.items() if k in check.options})
            except AssertionError as exc:
                failures.append(str(exc))
    finally:
        _shared.reset(token)
    if failures:
        listed = "\n".join("- " + failure.replace("\n", "\n  ") for failure in failures)
        raise AssertionError(f"{kind} {describe(component)}: {len(failures)} of {len(checks)} checks failed:\n{listed}")


def index_checks() -> list[Check]:
    """The named checks of the NeighborIndex / BuiltIndex contract, in the order :func:`check_index` runs them."""
    return list(_CHECKS["index"])


def sampler_checks() -> list[Check]:
    """The named checks of the Sampler contract, in the order :func:`check_sampler` runs them."""
    return list(_CHECKS["sampler"])


def registrar_checks() -> list[Check]:
    """The named checks of the Registrar contract, in the order :func:`check_registrar` runs them."""
    return list(_CHECKS["registrar"])


def coarse_checks() -> list[Check]:
    """The named checks a coarse (global) registrar keeps beyond every registrar's, in the order
    :func:`check_coarse` runs them."""
    return list(_CHECKS["coarse"])


def parametrize_with_checks(kind: str, components) -> Any:
    """``pytest.mark.parametrize("component, check", ...)`` over every component and every check of ``kind``.

    Test ids read ``<component>-<check>``, e.g. ``kdtree-check_index_exact_nearest``.
    """
    import pytest

    if kind not in _CHECKS:
        raise ValueError(f"kind must be one of {', '.join(_CHECKS)}, got {kind!r}")
    params = [
        pytest.param(component, check, id=f"{describe(component)}-{check.__name__}")
        for component in components
        for check in _CHECKS[kind]
    ]
    return pytest.mark.parametrize("component, check", params)


# indexes ----------------------------------------------------------------------------------------------------
_BOUND = 0.15  # the distance bound of the index checks: 28% of the queries have a target point within it


@functools.lru_cache(maxsize=1)
def _index_problem() -> dict[str, np.ndarray]:
    """Random targets with duplicate points, queries (some exactly on targets) and cKDTree's answers."""
    rng = np.random.default_rng(7)
    targets = rng.normal(size=(2000, 3))
    targets[1000:1200] = targets[:200]  # duplicates: ties allowed, distances must still agree
    queries = np.vstack([rng.normal(size=(600, 3)) * 1.5, targets[:50]])
    distances, rows = cKDTree(targets).query(queries)
    all_distances = np.linalg.norm(queries[:, None, :] - targets[None, :, :], axis=2)
    # wrong hints: rows strictly farther than the nearest (so also no duplicate of it)
    wrong = rng.integers(0, len(targets), len(queries))
    near = all_distances[np.arange(len(queries)), wrong] <= distances * (1 + 1e-9) + 1e-12
    farthest = all_distances.argmax(axis=1)
    wrong[near] = farthest[near]
    other = rng.normal(size=(1500, 3)) * 0.8 + 0.3  # a second target, for the two-builds check
    other_distances, _ = cKDTree(other).query(queries)
    problem = {
        "targets": targets, "queries": queries, "distances": distances, "rows": rows.astype(np.int64),
        "wrong": wrong.astype(np.int64), "farthest": farthest.astype(np.int64),
        "other": other, "other_distances": other_distances,
    }
    for array in problem.values():
        array.setflags(write=False)
    return problem


def _copy(array: np.ndarray | None) -> np.ndarray | None:
    return None if array is None else np.array(array)


def _build(index: Any, points: np.ndarray) -> Any:
    return index.build(np.array(points))  # a writeable copy of its own: the cached problem stays as it is


def _answer(built: Any, queries: np.ndarray, bound: float | None = None, hint: np.ndarray | None = None):
    """``built.query``: the answer as arrays."""
    distances, rows = built.query(np.array(queries), bound, hint=_copy(hint))
    return np.asarray(distances), np.asarray(rows)


def _bounded(distances: np.ndarray, bound: float | None) -> np.ndarray:
    return distances if bound is None else np.where(distances <= bound, distances, np.inf)


def _assert_nearest(targets, queries, distances, rows, expected, what: str) -> None:
    """The answer agrees with ``expected`` (cKDTree's, inf for misses); ties between equidistant rows allowed."""
    m = len(queries)
    _require(distances.shape == (m,) and rows.shape == (m,),
             f"{what}: answered {m} queries with arrays of shapes {distances.shape} and {rows.shape}")
    hit = np.isfinite(expected)
    found = np.isfinite(distances)
    wrongly_missed, wrongly_found = hit & ~found, ~hit & found
    _require(not wrongly_missed.any(), lambda: f"{what}: {wrongly_missed.sum()} of {m} queries got no neighbour "
             f"(inf or NaN) though one lies within the bound (first: query {np.flatnonzero(wrongly_missed)[0]})")
    _require(not wrongly_found.any(), lambda: f"{what}: {wrongly_found.sum()} of {m} queries got a neighbour "
             f"beyond the distance bound (first: query {np.flatnonzero(wrongly_found)[0]}, distance "
             f"{distances[np.flatnonzero(wrongly_found)[0]]:.6g}); a miss must be (inf, -1)")
    if rows.dtype.kind == "f" and np.array_equal(rows, np.round(rows)):
        rows = rows.astype(np.int64)  # dtypes are check_index_dtypes_and_shapes' concern
    _require(rows.dtype.kind in "iu", f"{what}: rows of dtype {rows.dtype} are not integers")
    picked = rows[hit]
    outside = (picked < 0) | (picked >= len(targets))
    _require(not outside.any(), lambda: f"{what}: rows outside [0, {len(targets)}) for queries that have a neighbour "
             f"(first: {picked[outside][0]})")
    rtol = max(1e-9, 8 * float(np.finfo(distances.dtype).eps)) if distances.dtype.kind == "f" else 1e-9
    close = np.isclose(distances[hit], expected[hit], rtol=rtol, atol=1e-12)
    if not close.all():
        first = np.flatnonzero(hit)[np.flatnonzero(~close)[0]]
        raise _Failed(f"{what}: distances differ from cKDTree's at {(~close).sum()} of {hit.sum()} queries "
                      f"(first: query {first}, {distances[first]:.9g} instead of {expected[first]:.9g})")
    actual = np.linalg.norm(targets[picked] - queries[hit], axis=1)
    close = np.isclose(actual, expected[hit], rtol=1e-9, atol=1e-12)
    if not close.all():
        first = np.flatnonzero(hit)[np.flatnonzero(~close)[0]]
        raise _Failed(f"{what}: {(~close).sum()} returned rows are not a nearest target point (first: query {first}, "
                      f"row {rows[first]} at {np.linalg.norm(targets[rows[first]] - queries[first]):.9g}, "
                      f"nearest at {expected[first]:.9g})")


@_named_check("index")
def check_index_exact_nearest(component, registry=None) -> None:
    """The exact nearest neighbour of every query (as scipy's cKDTree; any of equidistant duplicates)."""
    p = _index_problem()
    built = _build(_create("index", component, registry), p["targets"])
    distances, rows = _answer(built, p["queries"])
    _assert_nearest(p["targets"], p["queries"], distances, rows, p["distances"], "no bound, no hint")


@_named_check("index")
def check_index_distance_bound(component, registry=None) -> None:
    """With ``max_distance``: exact answers within it, (inf, -1) for queries with no target point within it."""
    p = _index_problem()
    built = _build(_create("index", component, registry), p["targets"])
    for bound in (_BOUND, _BOUND / 3):
        expected = _bounded(p["distances"], bound)
        distances, rows = _answer(built, p["queries"], bound)
        what = f"max_distance={bound:g}"
        _assert_nearest(p["targets"], p["queries"], distances, rows, expected, what)
        miss = ~np.isfinite(expected)
        _require((distances[miss] == np.inf).all(), f"{what}: a miss must have distance inf (found "
                 f"{distances[miss][distances[miss] != np.inf][:3]})")
        _require((rows[miss] == -1).all(),
                 f"{what}: a miss must have row -1 (found {rows[miss][rows[miss] != -1][:3]})")


@_named_check("index")
def check_index_wrong_hint(component, registry=None) -> None:
    """A wrong hint (rows farther than the nearest, the farthest row, -1) never changes the answer."""
    p = _index_problem()
    built = _build(_create("index", component, registry), p["targets"])
    no_answer = np.full(len(p["queries"]), -1, dtype=np.int64)
    mixed = p["wrong"].copy()
    mixed[::3] = -1
    hints = {"random wrong rows": p["wrong"], "the farthest rows": p["farthest"], "all -1": no_answer,
             "wrong rows and -1": mixed}
    for bound in (None, _BOUND):
        for name, hint in hints.items():
            distances, rows = _answer(built, p["queries"], bound, hint)
            _assert_nearest(p["targets"], p["queries"], distances, rows, _bounded(p["distances"], bound),
                            f"hint: {name}, max_distance={bound}")


@_named_check("index")
def check_index_good_hint(component, registry=None) -> None:
    """The right answers as the hint (all of them, or some and -1 for the rest) give the right answers."""
    p = _index_problem()
    built = _build(_create("index", component, registry), p["targets"])
    some = p["rows"].copy()
    some[1::4] = -1
    for bound in (None, _BOUND):
        for name, hint in {"the nearest rows": p["rows"], "some nearest rows, -1 for the rest": some}.items():
            distances, rows = _answer(built, p["queries"], bound, hint)
            _assert_nearest(p["targets"], p["queries"], distances, rows, _bounded(p["distances"], bound),
                            f"hint: {name}, max_distance={bound}")


@_named_check("index")
def check_index_query_takes_hint(component, registry=None) -> None:
    """The built index's ``query`` has a ``hint`` parameter (it may ignore it)."""
    p = _index_problem()
    built = _build(_create("index", component, registry), p["targets"])
    try:
        signature = str(inspect.signature(built.query))
    except (TypeError, ValueError):
        signature = "(unknown)"
    _require(takes_hint(built.query), f"{type(built).__name__}.query{signature} has no `hint` parameter: every "
             "query takes query(points, max_distance=None, hint=None), and may ignore the hint")


@_named_check("index")
def check_index_dtypes_and_shapes(component, registry=None) -> None:
    """``query`` answers M points with two length-M arrays, float64 distances and int64 rows."""
    p = _index_problem()
    built = _build(_create("index", component, registry), p["targets"])
    for queries, bound, hint in ((p["queries"], None, None), (p["queries"], _BOUND, None),
                                 (p["queries"], None, p["rows"]), (p["queries"][:1], None, None)):
        distances, rows = built.query(np.array(queries), bound, hint=_copy(hint))
        what = f"{len(queries)} queries, max_distance={bound}, {'a' if hint is not None else 'no'} hint"
        _require(isinstance(distances, np.ndarray) and isinstance(rows, np.ndarray),
                 f"{what}: query must return numpy arrays, got {type(distances).__name__} and {type(rows).__name__}")
        _require(distances.dtype == np.float64 and rows.dtype == np.int64,
                 f"{what}: query must return float64 distances and int64 rows, got {distances.dtype} and {rows.dtype}")
        _require(distances.shape == rows.shape == (len(queries),),
                 f"{what}: expected two arrays of shape ({len(queries)},), got {distances.shape} and {rows.shape}")


def _state(obj: Any) -> tuple[str, dict[str, Any]]:
    """repr and the attributes (instance dict and slots) of ``obj``: what build must leave as they were."""
    attributes = dict(getattr(obj, "__dict__", {}))
    for cls in type(obj).__mro__:
        slots = getattr(cls, "__slots__", ())
        for name in (slots,) if isinstance(slots, str) else slots:
            if not name.startswith("__") and hasattr(obj, name):
                attributes[name] = getattr(obj, name)
    return repr(obj), attributes


@_named_check("index")
def check_index_build_leaves_index_unchanged(component, registry=None) -> None:
    """``build`` returns a new object and leaves the configured index as it was; two builds answer independently."""
    p = _index_problem()
    index = _create("index", component, registry)
    before_repr, before = _state(index)
    first = _build(index, p["targets"])
    _require(first is not index, f"build returned the index itself ({type(index).__name__}); it must return a new "
             "BuiltIndex and leave the configured index unchanged")
    after_repr, after = _state(index)
    _require(after_repr == before_repr, f"build changed the configured index: {before_repr} became {after_repr}")
    changed = sorted(name for name in before.keys() | after.keys()
                     if name not in before or name not in after or before[name] is not after[name])
    _require(not changed, f"build changed the configured index's attributes {', '.join(changed)}")
    second = _build(index, p["other"])
    _require(second is not first, "two builds returned the same object")
    distances, rows = _answer(first, p["queries"])
    _assert_nearest(p["targets"], p["queries"], distances, rows, p["distances"],
                    "the first of two builds, queried after the second")
    distances, rows = _answer(second, p["queries"])
    _assert_nearest(p["other"], p["queries"], distances, rows, p["other_distances"], "the second of two builds")


@_named_check("index")
def check_index_bad_input(component, registry=None) -> None:
    """An InputError for targets or queries that are not N x 3, not finite, or (targets) empty."""
    p = _index_problem()
    bad_points = {"N x 2 points": np.zeros((4, 2)), "NaN points": np.full((4, 3), np.nan),
                  "points with an inf": np.array([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]])}
    cases = [("build", name, points) for name, points in {**bad_points, "no points": np.zeros((0, 3))}.items()]
    cases += [("query", name, points) for name, points in bad_points.items()]
    for method, name, points in cases:
        index = _create("index", component, registry)
        built = None if method == "build" else _build(index, p["targets"])
        try:
            if built is None:
                index.build(points)
            else:
                _answer(built, points)
        except InputError:
            continue
        except Exception as exc:
            raise _Failed(f"{method} on {name} raised {type(exc).__name__} ({exc}), not InputError") from exc
        raise _Failed(f"{method} on {name} returned without raising InputError")


_KNN_SMALL = 12  # the small target of the k-NN checks: 10 points and 2 duplicates, asked for more neighbours
_KNN_SMALL_BOUND = 2.0  # a bound on it that leaves from 0 to all 12 neighbours, depending on the query


@functools.lru_cache(maxsize=1)
def _knn_problem() -> dict[str, Any]:
    """cKDTree's k-NN distances (M x k, inf where none) for the index problem's queries, on its targets and on a
    12-point target, by (target, k, bound); a target point exactly at the bound counts, as for ``query``."""
    p = _index_problem()
    small = np.vstack([p["targets"][:10], p["targets"][:2]])
    problem: dict[Any, Any] = {"small": small}
    for name, targets in (("targets", p["targets"]), ("small", small)):
        tree = cKDTree(targets)
        for k in (1, 7, 15):
            for bound in (None, _BOUND, _BOUND / 3, _KNN_SMALL_BOUND):
                upper = np.inf if bound is None else np.nextafter(bound, np.inf)
                distances, rows = tree.query(p["queries"], k=k, distance_upper_bound=upper)
                distances = np.reshape(distances, (len(p["queries"]), k))
                distances.setflags(write=False)
                problem[name, k, bound] = distances
    small.setflags(write=False)
    return problem


def _knn_method(built: Any):
    """The built index's ``query_knn``, or a failure saying it has none."""
    method = getattr(built, "query_knn", None)
    _require(callable(method), f"{type(built).__name__} has no query_knn(points, k, max_distance=None): every built "
             "index answers k-nearest-neighbour queries (M x k distances ascending and rows, inf / -1 past the bound)")
    return method


def _knn_answer(built: Any, queries: np.ndarray, k: int, bound: float | None = None):
    return _knn_method(built)(np.array(queries), k, bound)


def _assert_knn(targets, queries, answer, expected, k: int, what: str) -> None:
    """A k-NN answer agrees with cKDTree's ``expected`` distances (M x k, inf where none); ties in any order."""
    m = len(queries)
    what = f"{what}, k={k}"
    _require(isinstance(answer, tuple) and len(answer) == 2, f"{what}: query_knn must return (distances, rows), "
             f"got {type(answer).__name__}")
    distances, rows = answer
    _require(isinstance(distances, np.ndarray) and isinstance(rows, np.ndarray),
             f"{what}: query_knn must return numpy arrays, got {type(distances).__name__} and {type(rows).__name__}")
    _require(distances.shape == rows.shape == (m, k), f"{what}: expected two arrays of shape ({m}, {k}) (always "
             f"2-D, k == 1 too), got {distances.shape} and {rows.shape}")
    _require(distances.dtype == np.float64 and rows.dtype == np.int64,
             f"{what}: query_knn must return float64 distances and int64 rows, got {distances.dtype} and {rows.dtype}")
    hit = np.isfinite(expected)
    found = np.isfinite(distances)
    _require(not (hit & ~found).any(), lambda: f"{what}: {(hit & ~found).sum()} of {hit.sum()} neighbours missing "
             f"(inf or NaN) though they lie within the bound and the target (first: query "
             f"{np.argwhere(hit & ~found)[0][0]})")
    extra = ~hit & found
    _require(not extra.any(), lambda: f"{what}: {extra.sum()} neighbours given beyond the distance bound or past the "
             f"number of target points (first: query {np.argwhere(extra)[0][0]}, place {np.argwhere(extra)[0][1]}, "
             f"distance {distances[tuple(np.argwhere(extra)[0])]:.6g}); those must be (inf, -1)")
    _require((distances[~hit] == np.inf).all(), f"{what}: a missing neighbour must have distance inf")
    _require((rows[~hit] == -1).all(), lambda: f"{what}: a missing neighbour must have row -1 (found "
             f"{rows[~hit][rows[~hit] != -1][:3]})")
    _require((distances[:, 1:] >= distances[:, :-1]).all(), lambda: f"{what}: distances are not ascending in row "
             f"{np.flatnonzero(~(distances[:, 1:] >= distances[:, :-1]).all(axis=1))[0]}")
    close = np.isclose(distances[hit], expected[hit], rtol=1e-9, atol=1e-12)
    if not close.all():
        first = tuple(np.argwhere(hit)[np.flatnonzero(~close)[0]])
        raise _Failed(f"{what}: distances differ from cKDTree's at {(~close).sum()} of {hit.sum()} places "
                      f"(first: query {first[0]}, place {first[1]}, {distances[first]:.9g} instead of "
                      f"{expected[first]:.9g})")
    picked = rows[hit]
    _require(((picked >= 0) & (picked < len(targets))).all(), lambda: f"{what}: rows outside [0, {len(targets)}) "
             f"(first: {picked[(picked < 0) | (picked >= len(targets))][0]})")
    actual = np.linalg.norm(targets[np.where(hit, rows, 0)] - queries[:, None, :], axis=2)
    close = np.isclose(actual[hit], distances[hit], rtol=1e-9, atol=1e-12)
    if not close.all():
        first = tuple(np.argwhere(hit)[np.flatnonzero(~close)[0]])
        raise _Failed(f"{what}: {(~close).sum()} returned rows are not at their distance (first: query {first[0]}, "
                      f"place {first[1]}: row {rows[first]} lies at {actual[first]:.9g}, not {distances[first]:.9g})")
    ordered = np.sort(np.where(hit, rows, -1 - np.arange(k)), axis=1)
    twice = (ordered[:, 1:] == ordered[:, :-1]).any(axis=1)
    _require(not twice.any(), lambda: f"{what}: {twice.sum()} queries list a row twice (first: query "
             f"{np.flatnonzero(twice)[0]}); each of k neighbours is a different target row, duplicates included")


@_named_check("index")
def check_index_knn_exact(component, registry=None) -> None:
    """``query_knn``: the exact k nearest (as cKDTree; k = 1, 7), ascending, rows at their distances; k > N gives
    (inf, -1) past the N-th; no queries give 0 x k arrays."""
    p, q = _index_problem(), _knn_problem()
    index = _create("index", component, registry)
    built = _build(index, p["targets"])
    for k in (1, 7):
        _assert_knn(p["targets"], p["queries"], _knn_answer(built, p["queries"], k), q["targets", k, None], k,
                    "no bound")
    small = _build(index, q["small"])
    _assert_knn(q["small"], p["queries"], _knn_answer(small, p["queries"], 15), q["small", 15, None], 15,
                f"no bound, a target of {_KNN_SMALL} points")
    for k in (1, 7):
        distances, rows = _knn_answer(built, np.zeros((0, 3)), k)
        _require(np.shape(distances) == np.shape(rows) == (0, k),
                 f"no queries, k={k}: expected two arrays of shape (0, {k}), got {np.shape(distances)} and "
                 f"{np.shape(rows)}")


@_named_check("index")
def check_index_knn_distance_bound(component, registry=None) -> None:
    """``query_knn`` with ``max_distance``: exact neighbours within it, (inf, -1) in every place past it."""
    p, q = _index_problem(), _knn_problem()
    index = _create("index", component, registry)
    built = _build(index, p["targets"])
    for bound in (_BOUND, _BOUND / 3):
        for k in (1, 7):
            _assert_knn(p["targets"], p["queries"], _knn_answer(built, p["queries"], k, bound),
                        q["targets", k, bound], k, f"max_distance={bound:g}")
    small = _build(index, q["small"])
    _assert_knn(q["small"], p["queries"], _knn_answer(small, p["queries"], 15, _KNN_SMALL_BOUND),
                q["small", 15, _KNN_SMALL_BOUND], 15,
                f"max_distance={_KNN_SMALL_BOUND:g}, a target of {_KNN_SMALL} points")


@_named_check("index")
def check_index_neighbourhoods(component, registry=None) -> None:
    """``query_neighbourhoods(points, k, radius, least)``, where the built index offers it (it is optional): the
    nearest k within the radius, never fewer than the nearest ``least``, as cKDTree's nearest k filtered so."""
    p = _index_problem()
    built = _build(_create("index", component, registry), p["targets"])
    method = getattr(built, "query_neighbourhoods", None)
    if method is None:  # the surface registrars' normals then take query_knn twice; nothing to check
        return
    tree = cKDTree(p["targets"])
    for k, radius, least in ((7, _BOUND / 3, 3), (7, _BOUND, 7), (15, _BOUND / 3, 1), (7, _BOUND / 3, 0)):
        distances, _ = tree.query(p["queries"], k=k)
        distances = np.reshape(distances, (len(p["queries"]), k))
        expected = np.where((distances <= radius) | (np.arange(k) < least), distances, np.inf)
        _assert_knn(p["targets"], p["queries"], method(np.array(p["queries"]), k, radius, least), expected, k,
                    f"query_neighbourhoods radius={radius:g}, least={least}")


@_named_check("index")
def check_index_knn_bad_input(component, registry=None) -> None:
    """``query_knn``: an InputError for k = 0, k = 2.5 and for points that are not N x 3."""
    p = _index_problem()
    built = _build(_create("index", component, registry), p["targets"])
    method = _knn_method(built)
    for name, points, k in (("k=0", p["queries"][:5], 0), ("k=2.5", p["queries"][:5], 2.5),
                            ("N x 2 points", np.zeros((4, 2)), 3)):
        try:
            method(np.array(points), k)
        except InputError:
            continue
        except Exception as exc:
            raise _Failed(f"query_knn on {name} raised {type(exc).__name__} ({exc}), not InputError") from exc
        raise _Failed(f"query_knn on {name} returned without raising InputError")


# samplers ---------------------------------------------------------------------------------------------------
def _input_cloud(cloud: PointCloud | None) -> PointCloud:
    """A cloud of its own for one check: ``cloud`` copied, or a small Bunny mesh (faces: mesh samplers run too)."""
    if cloud is None:
        return bunny_mesh_subset()
    return PointCloud(np.array(cloud.points), normals=_copy(cloud.normals), faces=_copy(cloud.faces))


def _sample(component, registry, cloud, seed: int = 3):
    return _create("sampler", component, registry).sample(cloud, np.random.default_rng(seed))


def _points_of(sampled: Any) -> np.ndarray:
    """The points of what a sampler returned (a PointCloud, or whatever it wrongly returned instead)."""
    return np.asarray(getattr(sampled, "points", sampled), dtype=np.float64)


@_named_check("sampler")
def check_sampler_returns_point_cloud(component, registry=None, *, cloud=None) -> None:
    """``sample`` returns a PointCloud."""
    sampled = _sample(component, registry, _input_cloud(cloud))
    _require(isinstance(sampled, PointCloud), f"sample returned a {type(sampled).__name__}, not a PointCloud")


@_named_check("sampler")
def check_sampler_returns_new_object(component, registry=None, *, cloud=None) -> None:
    """``sample`` returns a new cloud, never its input (the same object)."""
    given = _input_cloud(cloud)
    sampled = _sample(component, registry, given)
    _require(sampled is not given, "sample returned its input cloud itself; it must return a new PointCloud "
             "(which may share the input's read-only arrays)")


@_named_check("sampler")
def check_sampler_leaves_input_unchanged(component, registry=None, *, cloud=None) -> None:
    """``sample`` leaves its input as it was: the same points, normals and faces."""
    given = _input_cloud(cloud)
    fields = ("points", "normals", "faces")
    before = {name: getattr(given, name) for name in fields}
    copies = {name: None if array is None else array.copy() for name, array in before.items()}
    _sample(component, registry, given)
    for name in fields:
        now = getattr(given, name)
        _require(now is before[name], f"sample replaced its input's {name}")
        if now is not None:
            _require(np.array_equal(now, copies[name]), f"sample modified its input's {name}")
            _require(not now.flags.writeable, f"sample made its input's {name} writeable")


@_named_check("sampler")
def check_sampler_deterministic(component, registry=None, *, cloud=None) -> None:
    """The same generator state gives the same output."""
    given = _input_cloud(cloud)
    first, again = _sample(component, registry, given), _sample(component, registry, given)
    a, b = _points_of(first), _points_of(again)
    _require(a.shape == b.shape and np.array_equal(a, b),
             f"the same generator state gave different output ({a.shape} and {b.shape} points)")
    normals = getattr(first, "normals", None), getattr(again, "normals", None)
    _require((normals[0] is None) == (normals[1] is None) and (normals[0] is None or np.array_equal(*normals)),
             "the same generator state gave different normals")


@_named_check("sampler")
def check_sampler_points_in_bounds(component, registry=None, *, cloud=None) -> None:
    """Finite points, all inside the input's bounding box."""
    given = _input_cloud(cloud)
    points = _points_of(_sample(component, registry, given))
    _require(points.ndim == 2 and points.shape[1] == 3, f"sample returned points of shape {points.shape}")
    _require(np.isfinite(points).all(), "sample returned points that are not finite")
    slack = 1e-9 * given.diagonal
    low, high = given.points.min(axis=0) - slack, given.points.max(axis=0) + slack
    outside = ~((points >= low) & (points <= high)).all(axis=1)
    _require(not outside.any(), lambda: f"{outside.sum()} of {len(points)} points lie outside the input's bounding box "
             f"(first: {points[outside][0].tolist()}, box {low.tolist()} .. {high.tolist()})")


@_named_check("sampler")
def check_sampler_non_empty(component, registry=None, *, cloud=None) -> None:
    """At least one point from a non-empty input."""
    points = _points_of(_sample(component, registry, _input_cloud(cloud)))
    _require(len(points) >= 1, "sample returned an empty cloud from a non-empty input")


# registrars -------------------------------------------------------------------------------------------------
class _ReferenceIndex:
    """An exact BuiltIndex (cKDTree) for the registrar checks, so they do not depend on any index plugin."""

    def __init__(self, points: np.ndarray) -> None:
        self._tree = cKDTree(points)

    def query(self, points, max_distance=None, hint=None):
        bound = np.inf if max_distance is None else max_distance
        distances, rows = self._tree.query(np.asarray(points, dtype=np.float64), distance_upper_bound=bound)
        rows = rows.astype(np.int64)
        rows[rows == self._tree.n] = -1
        return distances, rows

    def query_knn(self, points, k, max_distance=None):
        bound = np.inf if max_distance is None else max_distance
        distances, rows = self._tree.query(np.asarray(points, dtype=np.float64), k=[*range(1, k + 1)],
                                           distance_upper_bound=bound)
        rows = rows.astype(np.int64)
        rows[rows == self._tree.n] = -1
        return distances, rows

    def __repr__(self) -> str:
        return f"reference index over {self._tree.n} points"


def _register(component, registry, source: PointCloud, target: PointCloud):
    registrar = _create("registrar", component, registry)
    index = _ReferenceIndex(target.points) if getattr(registrar, "uses_index", True) else None
    return registrar.register(source, target, RigidTransform.identity(), index)


def _moved_copy():
    """A Bunny subset, the same moved by 10 degrees (and 2% of its diagonal), and that motion."""
    source = bunny_subset()
    truth = rotated(10.0, 0.02, source.diagonal)
    return source, source.transformed(truth), truth


def _registered(component, registry) -> Any:
    """The registration of :func:`_moved_copy`: run once per full run (:func:`check_registrar`), once per check else."""
    shared = _shared.get()
    if shared is None:
        source, target, _ = _moved_copy()
        return _register(component, registry, source, target)
    key = ("moved copy", id(component), id(registry))
    if key not in shared:
        source, target, _ = _moved_copy()
        try:
            shared[key] = (_register(component, registry, source, target), None)
        except Exception as exc:
            shared[key] = (None, exc)
    result, exc = shared[key]
    if exc is not None:
        raise exc
    return result


@_named_check("registrar")
def check_registrar_recovers_motion(component, registry=None, *, max_rotation_error_deg: float = 0.5) -> None:
    """From an exact copy moved by 10 degrees, the motion to within ``max_rotation_error_deg``."""
    result = _registered(component, registry)
    error = angle_to(_moved_copy()[2], result)
    _require(error < max_rotation_error_deg, f"{error:.3g} degrees off on an exact copy moved by 10 degrees "
             f"(at most {max_rotation_error_deg:g} allowed)")


def _assert_rigid(transform: Any, what: str) -> None:
    _require(isinstance(transform, RigidTransform), f"{what} is a {type(transform).__name__}, not a RigidTransform")
    matrix = np.asarray(transform.matrix, dtype=np.float64)
    _require(matrix.shape == (4, 4) and np.isfinite(matrix).all(), f"{what} is not a finite 4 x 4 matrix")
    rotation = matrix[:3, :3]
    _require(np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(rotation), 1.0),
             f"{what} is not rigid: {matrix.tolist()}")
    _require(np.array_equal(matrix[3], [0.0, 0.0, 0.0, 1.0]), f"{what}: last row {matrix[3].tolist()}, not 0 0 0 1")


@_named_check("registrar")
def check_registrar_result_type(component, registry=None) -> None:
    """``register`` returns a RegistrationResult whose transform is a finite rigid RigidTransform."""
    result = _registered(component, registry)
    _require(isinstance(result, RegistrationResult), f"register returned a {type(result).__name__}, "
             "not a RegistrationResult")
    _assert_rigid(result.transform, "the result's transform")


@_named_check("registrar")
def check_registrar_fitness_and_stop_reason(component, registry=None) -> None:
    """A fitness in [0, 1] and a stop reason in words."""
    result = _registered(component, registry)
    fitness = result.fitness
    _require(isinstance(fitness, (float, int, np.floating, np.integer)) and 0.0 <= fitness <= 1.0,
             f"fitness {fitness!r} is not a number in [0, 1]")
    reason = result.stop_reason
    _require(isinstance(reason, str) and reason.strip(), f"stop_reason {reason!r} is not a non-empty string")


def _history(result) -> tuple:
    history = tuple(result.history)
    for k, record in enumerate(history):
        _require(isinstance(record, IterationRecord), f"history[{k}] is a {type(record).__name__}, "
                 "not an IterationRecord")
    return history


@_named_check("registrar")
def check_registrar_history_records(component, registry=None) -> None:
    """Each history record: fitness in [0, 1], an int count of correspondences >= 0, finite rmse, a rigid transform."""
    for k, record in enumerate(_history(_registered(component, registry))):
        what = f"history[{k}]"
        _require(isinstance(record.iteration, (int, np.integer)) and not isinstance(record.iteration, bool),
                 f"{what}.iteration {record.iteration!r} is not an int")
        _require(0.0 <= record.fitness <= 1.0, f"{what}.fitness {record.fitness!r} is not in [0, 1]")
        count = record.correspondences
        _require(isinstance(count, (int, np.integer)) and not isinstance(count, bool) and count >= 0,
                 f"{what}.correspondences {count!r} is not an int >= 0")
        _require(np.isfinite(record.rmse) and record.rmse >= 0, f"{what}.rmse {record.rmse!r} is not finite and >= 0")
        _require(np.isfinite(record.elapsed_s) and record.elapsed_s >= 0,
                 f"{what}.elapsed_s {record.elapsed_s!r} is not finite and >= 0")
        _assert_rigid(record.transform, f"{what}.transform")


@_named_check("registrar")
def check_registrar_history_order(component, registry=None) -> None:
    """The history, when there is one: iterations 0, then increasing; elapsed_s never decreasing."""
    history = _history(_registered(component, registry))
    if not history:
        return
    iterations = [record.iteration for record in history]
    _require(iterations[0] == 0, f"the history starts at iteration {iterations[0]}, not 0 (the initial transform)")
    _require(all(b > a for a, b in zip(iterations, iterations[1:])), f"history iterations are not increasing: "
             f"{iterations[:20]}{' ...' if len(iterations) > 20 else ''}")
    elapsed = [record.elapsed_s for record in history]
    backwards = [k for k in range(1, len(elapsed)) if elapsed[k] < elapsed[k - 1]]
    _require(not backwards, lambda: f"history elapsed_s decreases at record {backwards[0]} "
             f"({elapsed[backwards[0] - 1]} s, then {elapsed[backwards[0]]} s)")


@_named_check("registrar")
def check_registrar_history_matches_result(component, registry=None) -> None:
    """The history, when there is one, ends where the result does: same transform, same iteration count."""
    result = _registered(component, registry)
    history = _history(result)
    if not history:
        return
    last = history[-1]
    a, b = np.asarray(last.transform.matrix), np.asarray(result.transform.matrix)
    _require(np.allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, float(np.abs(b).max()))),
             f"the last history transform differs from the result's transform by {np.abs(a - b).max():.3g}")
    _require(result.iterations == last.iteration, f"result.iterations is {result.iterations!r}, the last history "
             f"record is iteration {last.iteration}")


@_named_check("registrar")
def check_registrar_degenerate_clouds(component, registry=None) -> None:
    """On clouds whose points are all equal, or all on a line: a finite transform, or an InputError; nothing else."""
    line = np.outer(np.linspace(0.0, 1.0, 40), [1.0, 2.0, 3.0])
    for name, points in (("all points equal", np.ones((40, 3))), ("all points on a line", line)):
        degenerate = PointCloud(points)
        try:
            result = _register(component, registry, degenerate, degenerate)
        except InputError:
            continue
        except Exception as exc:
            raise _Failed(f"{name}: raised {type(exc).__name__} ({exc}); stop (converged=False) or raise "
                          "InputError instead") from exc
        _assert_rigid(getattr(result, "transform", None), f"{name}: the result's transform")


# coarse registrars ------------------------------------------------------------------------------------------
#: Rotations a coarse stage must undo from no start at all: about three axes, up to nearly half a turn.
LARGE_ROTATIONS_DEG = (60.0, 120.0, 175.0)
#: What a coarse estimate may be off (a fine registrar takes it from there).
COARSE_TOLERANCE_DEG = 5.0


def _large_motion(angle_deg: float, seed: int) -> RigidTransform:
    axis = np.random.default_rng(seed).normal(size=3)
    return RigidTransform.from_rotvec(axis / np.linalg.norm(axis) * np.radians(angle_deg), [0.01, -0.02, 0.005])


@_named_check("coarse")
def check_coarse_recovers_large_rotations(component, registry=None) -> None:
    """From the identity, a Bunny subset's exact copy turned by 60, 120 and 175 degrees (about three axes) to
    within COARSE_TOLERANCE_DEG: what tells a global stage from a local one."""
    source = bunny_subset()
    misses = []
    for k, angle in enumerate(LARGE_ROTATIONS_DEG):
        truth = _large_motion(angle, k)
        result = _register(component, registry, source, source.transformed(truth))
        error = angle_to(truth, result)
        if not error < COARSE_TOLERANCE_DEG:
            misses.append(f"{error:.3g} deg off a {angle:g} deg turn ({result.stop_reason})")
    _require(not misses, lambda: f"{'; '.join(misses)} (at most {COARSE_TOLERANCE_DEG:g} deg allowed: a coarse "
             "stage must not need a start near the answer)")


@_named_check("coarse")
def check_coarse_seeded(component, registry=None) -> None:
    """The same component on the same clouds gives the same estimate, bit for bit (seeded, or deterministic)."""
    source = bunny_subset()
    target = source.transformed(_large_motion(120.0, 1))
    first, second = (_register(component, registry, source, target) for _ in range(2))
    a, b = np.asarray(first.transform.matrix), np.asarray(second.transform.matrix)
    _require(np.array_equal(a, b), f"two runs differ by {np.abs(a - b).max():.3g}: seed the sampling (a seed "
             "parameter), so that a sweep's results repeat")


@_named_check("coarse")
def check_coarse_featureless_input(component, registry=None) -> None:
    """On a flat square (no feature tells one place from another): ``converged=False`` with the reason in
    ``stop_reason``, or an InputError; never a claimed success."""
    points = np.random.default_rng(3).uniform(-0.05, 0.05, size=(3000, 3))
    points[:, 2] = 0.0
    flat = PointCloud(points)
    try:
        result = _register(component, registry, flat, flat.transformed(_large_motion(90.0, 2)))
    except InputError:
        return
    _require(not result.converged, f"converged ({result.stop_reason!r}) on a featureless flat square: say it "
             "cannot (converged=False, a stop reason such as 'degenerate-correspondences')")
    _require(isinstance(result.stop_reason, str) and result.stop_reason.strip(), "no stop reason on a flat square")


@_named_check("coarse")
def check_coarse_iterations_and_history(component, registry=None) -> None:
    """``iterations`` counts the stage's own loop (RANSAC samples, GNC steps: an int >= 0) or is None (a library
    that does not say); ``history`` is empty, or holds IterationRecords ending at the result (every registrar's
    history checks)."""
    result = _registered(component, registry)
    count = result.iterations
    _require(count is None or (isinstance(count, (int, np.integer)) and not isinstance(count, bool) and count >= 0),
             f"iterations {count!r} is neither None nor an int >= 0")


# every check of a role --------------------------------------------------------------------------------------
def check_index(component, registry: Registry | None = None) -> None:
    """Run every index check (:func:`index_checks`) on ``component``; one AssertionError listing each failure.

    Exact answers against scipy's cKDTree on random clouds with duplicate
    points, with and without a distance bound, with good, wrong and no hints;
    (inf, -1) for misses; float64 distances and int64 rows; ``query`` takes
    ``hint``; ``build`` returns a new object and leaves the index unchanged;
    an InputError for bad input.  ``query_knn``: the exact k nearest, as M x k
    arrays, ascending, (inf, -1) past the bound or the N-th neighbour, and an
    InputError for a bad ``k`` or bad points.
    """
    _run_checks("index", component, registry)


def check_sampler(component, registry: Registry | None = None, cloud: PointCloud | None = None) -> None:
    """Run every sampler check (:func:`sampler_checks`) on ``component``; one AssertionError listing each failure.

    On ``cloud`` (by default a small Bunny mesh, so samplers that need faces
    run too): a new, non-empty PointCloud of finite points inside the input's
    bounding box; the input untouched; the same output from the same generator state.
    """
    _run_checks("sampler", component, registry, cloud=cloud)


def check_registrar(component, registry: Registry | None = None, *, max_rotation_error_deg: float = 0.5) -> None:
    """Run every registrar check (:func:`registrar_checks`) on ``component``; one AssertionError listing each failure.

    Recovers a 10 degree motion of a Bunny subset from its exact copy to
    within ``max_rotation_error_deg``; a RegistrationResult with a finite rigid
    transform, a fitness in [0, 1] and a stop reason; a consistent history;
    on degenerate clouds (all points equal, all on a line) a finite transform
    or an InputError, never anything else.  The checks that look at the
    registration of the moved copy share one (each run alone registers it).
    """
    _run_checks("registrar", component, registry, max_rotation_error_deg=max_rotation_error_deg)


def check_coarse(component, registry: Registry | None = None) -> None:
    """Run every registrar check and every coarse check (:func:`coarse_checks`) on ``component``; one
    AssertionError listing each failure.

    Beyond the registrar's contract: from the identity, large rotations (60, 120, 175 degrees) of a Bunny subset
    to within 5 degrees; the same estimate twice; on a featureless flat square ``converged=False`` with a reason
    (or an InputError); ``iterations`` an int >= 0 or None.
    """
    failures = []
    for kind in ("registrar", "coarse"):
        try:
            _run_checks(kind, component, registry)
        except AssertionError as exc:
            failures.append(str(exc))
    if failures:
        raise AssertionError("\n".join(failures))
