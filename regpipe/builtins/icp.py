"""Point-to-point ICP (Besl & McKay 1992) on any NeighborIndex."""

from __future__ import annotations

import inspect
import time

import attrs
import numpy as np
from numba import njit, prange

from regpipe.alignment import DegenerateCorrespondences, fit_from_moments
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
from regpipe.warmup import moved as moved_points, tiny_cloud


@njit(parallel=True, cache=True)
def _move(points, rotation, translation, out):
    """out = points @ rotation.T + translation, row by row (no BLAS call, no temporaries)."""
    for i in prange(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for r in range(3):
            out[i, r] = rotation[r, 0] * x + rotation[r, 1] * y + rotation[r, 2] * z + translation[r]


@njit(parallel=True, cache=True)
def _pair_moments(moved, target, indices, centre):
    """One pass over the pairs (row >= 0): everything the fit and the rmse need.

    Coordinates are taken about ``centre`` (a point near the clouds), so the
    sums lose no precision far from the origin.  Returns [pairs, sum of squared
    distances, source sum (3), target sum (3), sum of source x target (9,
    row-major)] and how many rows lie outside [-1, len(target)), an index's
    broken answer.  Distances are recomputed from the points, so they are
    exact whatever the index reports.  Scalar accumulators: the compiler keeps
    them in registers.
    """
    m = indices.shape[0]
    n = target.shape[0]
    chunks = max(1, min(m // 256, 64))
    partial = np.zeros((chunks, 17))
    bad = np.zeros(chunks, np.int64)
    cx, cy, cz = centre[0], centre[1], centre[2]
    for c in prange(chunks):
        k = sq = a0 = a1 = a2 = b0 = b1 = b2 = 0.0
        x00 = x01 = x02 = x10 = x11 = x12 = x20 = x21 = x22 = 0.0
        broken = 0
        for i in range(c * m // chunks, (c + 1) * m // chunks):
            j = indices[i]
            if j < 0 or j >= n:
                if j != -1:
                    broken += 1
                continue
            s0, s1, s2 = moved[i, 0] - cx, moved[i, 1] - cy, moved[i, 2] - cz
            t0, t1, t2 = target[j, 0] - cx, target[j, 1] - cy, target[j, 2] - cz
            d0, d1, d2 = s0 - t0, s1 - t1, s2 - t2
            k += 1.0
            sq += d0 * d0 + d1 * d1 + d2 * d2
            a0 += s0
            a1 += s1
            a2 += s2
            b0 += t0
            b1 += t1
            b2 += t2
            x00 += s0 * t0
            x01 += s0 * t1
            x02 += s0 * t2
            x10 += s1 * t0
            x11 += s1 * t1
            x12 += s1 * t2
            x20 += s2 * t0
            x21 += s2 * t1
            x22 += s2 * t2
        row = partial[c]
        row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7] = k, sq, a0, a1, a2, b0, b1, b2
        row[8], row[9], row[10], row[11], row[12] = x00, x01, x02, x10, x11
        row[13], row[14], row[15], row[16] = x12, x20, x21, x22
        bad[c] = broken
    return partial.sum(axis=0), bad.sum()


@attrs.frozen
class Pairs:
    """One iteration's correspondences, summarised by their moments (see _pair_moments)."""

    count: int
    rmse: float
    source_mean: np.ndarray  # of the paired, moved source points
    target_mean: np.ndarray
    cross: np.ndarray  # sum (s - s_mean)(t - t_mean)^T / count

    @classmethod
    def from_moments(cls, moments: np.ndarray, centre: np.ndarray) -> Pairs:
        count, rmse, source_mean, target_mean, cross = _summarise(moments, centre)
        return cls(int(count), rmse, source_mean, target_mean, cross)


@njit(cache=True)  # once per iteration: numpy's per-call overhead on 3-vectors would cost more than the sums
def _summarise(moments, centre):
    """Pair count, rmse, means and cross-covariance from the sums of _pair_moments taken about ``centre``."""
    count = moments[0]
    if count == 0:
        return 0.0, 0.0, centre.copy(), centre.copy(), np.zeros((3, 3))
    s_mean, t_mean = moments[2:5] / count, moments[5:8] / count
    cross = moments[8:17].copy().reshape(3, 3) / count - np.outer(s_mean, t_mean)
    return count, np.sqrt(moments[1] / count), s_mean + centre, t_mean + centre, cross


def checked_answer(index: NeighborIndex, distances, indices, queries: int) -> np.ndarray:
    """The query's rows as a C-contiguous int64 array, or a PluginError naming the index that broke its contract.

    (Rows outside [-1, targets) are caught by _pair_moments, in its single pass.)
    """
    name = type(index).__name__
    distances, indices = np.asarray(distances), np.asarray(indices)
    if distances.shape != (queries,) or indices.shape != (queries,):
        raise PluginError(f"index {name} answered {queries} queries with arrays of shapes "
                          f"{distances.shape} and {indices.shape}")
    if indices.dtype.kind not in "iu" or distances.dtype.kind != "f":
        raise PluginError(f"index {name} returned dtypes {distances.dtype} and {indices.dtype}, not float and int")
    return np.ascontiguousarray(indices, dtype=np.int64)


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
        # The source's centroid and covariance, moved along with it, give the moments about a point near the
        # clouds (precision far from the origin) and the motion of every update without a pass over the points.
        centre = src.mean(axis=0)
        spread = np.cov(src, rowvar=False, bias=True) if len(src) > 1 else np.zeros((3, 3))
        history: list[IterationRecord] = []
        moved = np.empty_like(src)  # one buffer for every iteration's moved source
        # Last iteration's answers start this iteration's searches, for indexes that take hints.
        hinted = takes_hint(index)
        hint = None

        def measure(iteration: int, motion: float = 0.0) -> tuple[State, Pairs]:
            nonlocal hint
            _move(src, rotation, translation, moved)
            if hinted:
                distances, indices = index.query(moved, self.max_correspondence_distance, hint=hint)
            else:
                distances, indices = index.query(moved, self.max_correspondence_distance)
            indices = hint = checked_answer(index, distances, indices, len(src))
            at = rotation @ centre + translation
            moments, bad = _pair_moments(moved, dst, indices, at)
            if bad:
                raise PluginError(f"index {type(index).__name__} returned rows outside [-1, {len(dst)})")
            pairs = Pairs.from_moments(moments, at)
            transform = RigidTransform.from_rotation_translation(rotation, translation)
            elapsed = time.perf_counter() - start
            history.append(IterationRecord(iteration, elapsed, pairs.rmse, pairs.count / len(src), pairs.count, transform))
            return State(iteration, pairs.rmse, pairs.count / len(src), motion, elapsed), pairs

        state, pairs = measure(0)
        stop_reason, note = None, ""
        while stop_reason is None:
            try:
                if pairs.count < 3:
                    raise DegenerateCorrespondences(f"{pairs.count} correspondences, at least 3 are needed")
                step_r, step_t = fit_from_moments(pairs.source_mean, pairs.target_mean, pairs.cross)
            except DegenerateCorrespondences as exc:
                stop_reason = "too-few-correspondences" if pairs.count < 3 else "degenerate-correspondences"
                note = str(exc)
                break
            motion = rms_motion(step_r, step_t, rotation @ centre + translation, rotation @ spread @ rotation.T)
            rotation, translation = step_r @ rotation, step_r @ translation + step_t
            previous = state
            state, pairs = measure(previous.iteration + 1, motion)
            for check in checks:
                stop_reason = check(previous, state)
                if stop_reason:
                    break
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

    def warm_up(self) -> None:
        """Compile the loop's kernels (see regpipe.warmup), on scipy's kd-tree, which needs none."""
        from regpipe.builtins.indexes import KDTreeIndex

        cloud = tiny_cloud()
        target = PointCloud(moved_points(cloud))
        # every pair kept whatever the user's bound, so the fit and the motion test run too
        short = attrs.evolve(self, max_iterations=2, max_time_s=None, max_correspondence_distance=None)
        short.register(cloud, target, RigidTransform.identity(), KDTreeIndex().build(target.points))


@hookimpl
def regpipe_components():
    return [Component("registrar", "icp", PointToPointICP, aliases=("icp-point-to-point",))]
