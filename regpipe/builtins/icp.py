"""Point-to-point ICP (Besl & McKay 1992) on any NeighborIndex."""

from __future__ import annotations

import inspect
import time

import attrs
import numpy as np
from numba import njit, prange

from regpipe.alignment import DegenerateCorrespondences, best_fit_transform
from regpipe.builtins._validators import at_least_one, non_negative, positive
from regpipe.builtins.convergence import (
    CONVERGED_REASONS,
    MaxIterations,
    RelativeChange,
    SmallMotion,
    State,
    TimeBudget,
    rms_motion,
)
from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.errors import InputError, PluginError
from regpipe.hookspecs import hookimpl
from regpipe.protocols import NeighborIndex
from regpipe.result import IterationRecord, RegistrationResult
from regpipe.transform import RigidTransform


@njit(parallel=True, cache=True)
def _move(points, rotation, translation, out):
    """out = points @ rotation.T + translation, row by row (no BLAS call, no temporaries)."""
    for i in prange(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for r in range(3):
            out[i, r] = rotation[r, 0] * x + rotation[r, 1] * y + rotation[r, 2] * z + translation[r]


@njit(parallel=True, cache=True)
def _pairs(moved, target, indices, distances):
    """The kept pairs (index >= 0), as two K x 3 column-major arrays, and the sum of their squared distances.

    Column-major because the fit and the motion check reduce over rows, which
    numpy does several times faster on contiguous columns.
    """
    m = indices.shape[0]
    chunks = min(m, 64)
    kept = np.zeros(chunks + 1, np.int64)
    squares = 0.0
    for c in prange(chunks):
        for i in range(c * m // chunks, (c + 1) * m // chunks):
            if indices[i] >= 0:
                kept[c + 1] += 1
                squares += distances[i] * distances[i]
    offsets = np.cumsum(kept)
    source_pairs = np.empty((3, offsets[-1])).T
    target_pairs = np.empty((3, offsets[-1])).T
    for c in prange(chunks):
        k = offsets[c]
        for i in range(c * m // chunks, (c + 1) * m // chunks):
            j = indices[i]
            if j >= 0:
                for d in range(3):
                    source_pairs[k, d] = moved[i, d]
                    target_pairs[k, d] = target[j, d]
                k += 1
    return source_pairs, target_pairs, squares


def checked_answer(index: NeighborIndex, distances, indices, queries: int, targets: int):
    """The query's answer as (float64, int64) arrays, or a PluginError naming the index that broke its contract."""
    name = type(index).__name__
    distances, indices = np.asarray(distances), np.asarray(indices)
    if distances.shape != (queries,) or indices.shape != (queries,):
        raise PluginError(f"index {name} answered {queries} queries with arrays of shapes "
                          f"{distances.shape} and {indices.shape}")
    if not np.issubdtype(indices.dtype, np.integer) or not np.issubdtype(distances.dtype, np.floating):
        raise PluginError(f"index {name} returned dtypes {distances.dtype} and {indices.dtype}, not float and int")
    if queries and (indices.min() < -1 or indices.max() >= targets):
        raise PluginError(f"index {name} returned rows outside [-1, {targets})")
    return distances.astype(np.float64, copy=False), indices.astype(np.int64, copy=False)


def takes_hint(index: NeighborIndex) -> bool:
    """Whether ``index.query`` accepts the ``hint`` keyword (indexes older than it do not)."""
    try:
        parameters = inspect.signature(index.query).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == "hint" or p.kind is p.VAR_KEYWORD for p in parameters)


@attrs.frozen
class PointToPointICP:
    """Point-to-point ICP: nearest-neighbour pairs, distance rejection, closed-form SVD update.

    Stops at the first of: rmse and fitness change by less than their relative
    tolerances; an update moves the source points by less than
    ``min_motion_rel`` times the target diagonal (RMS); ``max_iterations``;
    ``max_time_s`` seconds spent (checked after each iteration); fewer than 3 correspondences or collinear ones (not converged).
    """

    max_correspondence_distance: float | None = attrs.field(
        default=None, validator=positive, metadata={"doc": "reject pairs farther apart (None: keep all)"}
    )
    max_iterations: int = attrs.field(default=30, validator=at_least_one, metadata={"doc": "iteration limit"})
    relative_rmse: float = attrs.field(default=1e-6, validator=non_negative, metadata={"doc": "rmse change to stop"})
    relative_fitness: float = attrs.field(
        default=1e-6, validator=non_negative, metadata={"doc": "fitness change to stop"}
    )
    min_motion_rel: float = attrs.field(
        default=1e-9,
        validator=non_negative,
        metadata={"doc": "stop when an update moves the points less than this (RMS, x target diagonal)"},
    )
    max_time_s: float | None = attrs.field(
        default=None,
        validator=positive,
        metadata={"doc": "stop after the iteration that passes this many seconds (None: no limit)"},
    )

    uses_index = True

    def register(
        self,
        source: PointCloud,
        target: PointCloud,
        initial: RigidTransform,
        index: NeighborIndex | None,
    ) -> RegistrationResult:
        if index is None:
            raise InputError("icp needs a neighbour index built on the target")
        source.require(3, "icp (source)")
        target.require(3, "icp (target)")
        start = time.perf_counter()
        src, dst = source.points, target.points
        checks = (
            RelativeChange(self.relative_rmse, self.relative_fitness),
            SmallMotion(self.min_motion_rel * target.diagonal),
            MaxIterations(self.max_iterations),
        ) + ((TimeBudget(self.max_time_s),) if self.max_time_s is not None else ())
        rotation, translation = initial.rotation.copy(), initial.translation.copy()
        history: list[IterationRecord] = []
        moved = np.empty_like(src)  # one buffer for every iteration's moved source
        # Last iteration's answers start this iteration's searches, for indexes that take hints.
        hinted = takes_hint(index)
        hint = None

        def measure(iteration: int, motion: float = 0.0) -> tuple[State, np.ndarray, np.ndarray]:
            nonlocal hint
            _move(src, rotation, translation, moved)
            if hinted:
                distances, indices = index.query(moved, self.max_correspondence_distance, hint=hint)
                hint = indices
            else:
                distances, indices = index.query(moved, self.max_correspondence_distance)
            distances, indices = checked_answer(index, distances, indices, len(src), len(dst))
            paired_src, paired_dst, squares = _pairs(moved, dst, indices, distances)
            count = len(paired_src)
            rmse = float(np.sqrt(squares / count)) if count else 0.0
            fitness = count / len(src)
            transform = RigidTransform.from_rotation_translation(rotation, translation)
            elapsed = time.perf_counter() - start
            history.append(IterationRecord(iteration, elapsed, rmse, fitness, count, transform))
            return State(iteration, rmse, fitness, motion, elapsed), paired_src, paired_dst

        state, paired_src, paired_dst = measure(0)
        stop_reason = None
        while stop_reason is None:
            try:
                step_r, step_t = best_fit_transform(paired_src, paired_dst)
            except DegenerateCorrespondences as exc:
                stop_reason = "too-few-correspondences" if len(paired_src) < 3 else "degenerate-correspondences"
                note = str(exc)
                break
            rotation, translation = step_r @ rotation, step_r @ translation + step_t
            previous = state
            state, paired_src, paired_dst = measure(previous.iteration + 1, rms_motion(step_r, step_t, paired_src))
            for check in checks:
                stop_reason = check(previous, state)
                if stop_reason:
                    break
            note = ""
        last = history[-1]
        return RegistrationResult(
            transform=last.transform,
            converged=stop_reason in CONVERGED_REASONS,
            iterations=last.iteration,
            fitness=last.fitness,
            inlier_rmse=last.rmse,
            stop_reason=stop_reason,
            history=history,
            notes=note,
        )


@hookimpl
def regpipe_components():
    return [Component("registrar", "icp", PointToPointICP, aliases=("icp-point-to-point",))]
