"""Point-to-point ICP (Besl & McKay 1992) on any NeighborIndex."""

from __future__ import annotations

import time

import attrs
import numpy as np

from regpipe.alignment import DegenerateCorrespondences, best_fit_transform
from regpipe.builtins._validators import at_least_one, non_negative, positive
from regpipe.builtins.convergence import CONVERGED_REASONS, MaxIterations, RelativeChange, SmallMotion, State, rms_motion
from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.errors import InputError
from regpipe.hookspecs import hookimpl
from regpipe.protocols import NeighborIndex
from regpipe.result import IterationRecord, RegistrationResult
from regpipe.transform import RigidTransform


@attrs.frozen
class PointToPointICP:
    """Point-to-point ICP: nearest-neighbour pairs, distance rejection, closed-form SVD update.

    Stops at the first of: rmse and fitness change by less than their relative
    tolerances; an update moves the source points by less than
    ``min_motion_rel`` times the target diagonal (RMS); ``max_iterations``;
    fewer than 3 correspondences or collinear ones (not converged).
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
        )
        rotation, translation = initial.rotation.copy(), initial.translation.copy()
        history: list[IterationRecord] = []

        def measure(iteration: int, motion: float = 0.0) -> tuple[State, np.ndarray, np.ndarray]:
            moved = src @ rotation.T + translation
            distances, indices = index.query(moved, self.max_correspondence_distance)
            valid = indices >= 0
            count = int(valid.sum())
            rmse = float(np.sqrt(np.mean(distances[valid] ** 2))) if count else 0.0
            fitness = count / len(src)
            transform = RigidTransform.from_rotation_translation(rotation, translation)
            history.append(IterationRecord(iteration, time.perf_counter() - start, rmse, fitness, count, transform))
            return State(iteration, rmse, fitness, motion), moved[valid], dst[indices[valid]]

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
