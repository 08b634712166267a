"""Neighbour indexes: argument checks for their authors, answer checks and hint adaptation for their callers.

An index's author checks its arguments with :func:`check_target` (in
``build``), :func:`check_points`, :func:`check_max_distance` and
:func:`check_hint` (in ``query``), :func:`check_k` (in ``query_knn``), and
marks answers past the bound with :func:`mark_misses` (1-D answers of
``query`` and M x k answers of ``query_knn`` alike).  A caller (a registrar)
queries through :func:`nearest`, which checks the answer and raises a
PluginError naming the index that broke its contract.
"""

from __future__ import annotations

import functools
import inspect

import numpy as np

from regpipe.errors import InputError, PluginError
from regpipe.plugin_calls import GuardedIndex, described, is_own


def check_points(points: np.ndarray, what: str) -> np.ndarray:
    """Points as a C-contiguous N x 3 float64 array, or InputError."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"{what}: expected an N x 3 array, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise InputError(f"{what}: points must be finite")
    return points


def check_target(points: np.ndarray, what: str) -> np.ndarray:
    """Target points for ``build``: as check_points, and not empty."""
    points = check_points(points, what)
    if not len(points):
        raise InputError(f"{what}: the target has no points")
    return points


def check_max_distance(max_distance: float | None) -> float:
    if max_distance is None:
        return np.inf
    if not max_distance > 0:  # also rejects NaN
        raise InputError(f"max_distance must be > 0 or None, got {max_distance!r}")
    return float(max_distance)


def check_k(k) -> int:
    """The neighbour count of ``query_knn`` as an int >= 1, or InputError (a bool or a float such as 2.0 is refused)."""
    if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)) or k < 1:
        raise InputError(f"k must be an integer >= 1, got {k!r}")
    return int(k)


def mark_misses(distances: np.ndarray, indices: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """Answers beyond ``bound`` become (inf, -1), as the protocol says; in place (any shape: 1-NN or M x k)."""
    far = distances > bound
    distances[far] = np.inf
    indices[far] = -1
    return distances, indices


def check_hint(hint: np.ndarray | None, queries: int, targets: int) -> np.ndarray | None:
    """A hint as a length-M int64 array of rows in [-1, targets), or None."""
    if hint is None:
        return None
    hint = np.asarray(hint)
    if hint.shape != (queries,) or not np.issubdtype(hint.dtype, np.integer):
        raise InputError(f"hint: expected {queries} integer indices (one per query point), got {hint.dtype} {hint.shape}")
    hint = np.ascontiguousarray(hint, dtype=np.int64)
    if len(hint) and (hint.min() < -1 or hint.max() >= targets):
        raise InputError(f"hint: indices must lie in [-1, {targets}), found {hint.min()}..{hint.max()}")
    return hint


def nearest(index, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
    """``index.query(points, max_distance, hint=hint)``, its answer checked: (distances, C-contiguous int64 rows).

    A PluginError names the index when the answer has the wrong shapes or
    dtypes, or, for an index that is not regpipe's own (a plugin's, under the
    pipeline's GuardedIndex), breaks the bound (a finite distance past
    ``max_distance``, a miss that is not (inf, -1)): an index that ignored the
    bound would otherwise change results unseen.  Rows outside [-1, targets) are the caller's to
    catch (it knows the target count; the built-in ICP does so in its single
    pass).
    """
    distances, rows = index.query(points, max_distance, hint=hint)
    return checked_answer(index, distances, rows, len(points), max_distance)


def checked_answer(index, distances, rows, queries: int,
                   max_distance: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An index's answer to ``queries`` points as (float64, int64) arrays, or a PluginError naming the index."""
    name = index_name(index)
    distances, rows = np.asarray(distances), np.asarray(rows)
    if distances.shape != (queries,) or rows.shape != (queries,):
        raise PluginError(f"index {name} answered {queries} queries with arrays of shapes "
                          f"{distances.shape} and {rows.shape}")
    if rows.dtype.kind not in "iu" or distances.dtype.kind != "f":
        raise PluginError(f"index {name} returned dtypes {distances.dtype} and {rows.dtype}, not float and int")
    distances = np.ascontiguousarray(distances, dtype=np.float64)
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if is_own(index) and not isinstance(index, GuardedIndex):  # regpipe's own keep the bound (their conformance
        # checks say so): no extra pass per query
        return distances, rows
    bound = np.inf if max_distance is None else max_distance
    missed = ~(distances <= bound) | (rows == -1)  # past the bound, inf, NaN, or said to be a miss
    if missed.any() and not (np.isposinf(distances[missed]).all() and (rows[missed] == -1).all()):
        at = int(np.flatnonzero(missed & ~(np.isposinf(distances) & (rows == -1)))[0])
        raise PluginError(f"index {name} answered query {at} with (distance {float(distances[at])!r}, row {rows[at]}) "
                          f"under max_distance {max_distance!r}: past the bound, or for a miss, the protocol asks "
                          "for (inf, -1); this is a bug in its plugin")
    return distances, rows


def index_name(index) -> str:
    """The class name of a built index, for messages; with its distribution for a plugin's (the pipeline guards
    those)."""
    return described(index.inner) if isinstance(index, GuardedIndex) else type(index).__name__


def takes_hint(query) -> bool:
    """Whether a ``query`` method accepts the ``hint`` keyword, as the protocol asks.

    The pipeline checks each index it builds with it (a PluginError naming the index, before any query), and so
    does the conformance check ``check_index_query_takes_hint``.
    """
    return _takes_hint(getattr(query, "__func__", query))  # a bound method's function: one answer per class


@functools.lru_cache(maxsize=256)
def _takes_hint(query) -> bool:
    try:
        parameters = inspect.signature(query).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == "hint" or p.kind is p.VAR_KEYWORD for p in parameters)
