"""Argument checks shared by the built-in neighbour indexes."""

from __future__ import annotations

import numpy as np

from regpipe.errors import InputError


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


def mark_misses(distances: np.ndarray, indices: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """Answers beyond ``bound`` become (inf, -1), as the protocol says; in place."""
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


class Unbuilt:
    """Mixin: a clear error for querying an index before building it."""

    def _require_built(self, built) -> None:
        if built is None:
            raise InputError(f"{type(self).__name__}: call build(points) before query()")
