"""Small named stopping rules for iterative registrars, and the reasons they give.

Each rule looks at the two latest iteration states and returns a
:class:`StopReason` or None.  A registrar runs them in order and stops at the
first reason; ``RegistrationResult.stop_reason`` holds its text.
"""

from __future__ import annotations

import enum
import math

import attrs
import numpy as np

from regpipe.kit import _steps


class StopReason(str, enum.Enum):
    """Why an iterative registrar stopped; the value is what results and reports show."""

    RELATIVE_CHANGE = "relative-change"
    SMALL_MOTION = "small-motion"
    CYCLE = "cycle"
    MAX_ITERATIONS = "max-iterations"
    TIME_BUDGET = "time-budget"
    TOO_FEW_CORRESPONDENCES = "too-few-correspondences"
    DEGENERATE_CORRESPONDENCES = "degenerate-correspondences"

    @property
    def converged(self) -> bool:
        """Whether stopping for this reason means the estimate settled (not a limit or a failure)."""
        return self in CONVERGED_REASONS

    def __str__(self) -> str:
        return self.value


#: Reasons that mean convergence (RegistrationResult.converged is True).
CONVERGED_REASONS = frozenset({StopReason.RELATIVE_CHANGE, StopReason.SMALL_MOTION, StopReason.CYCLE})


@attrs.frozen
class State:
    """What the checkers see of one iteration."""

    iteration: int
    rmse: float
    fitness: float
    motion: float = 0.0  # RMS displacement of the source points by the last update
    elapsed: float = 0.0  # seconds since registration started
    returned: float = math.inf  # RMS displacement from where the update before the last one left them


@attrs.frozen
class RelativeChange:
    """Stop when rmse and fitness both change by less than a fraction of their previous values.

    Strictly less: tolerances of 0 turn the rule off, as in Open3D's criteria.
    """

    relative_rmse: float
    relative_fitness: float

    def __call__(self, previous: State, current: State) -> StopReason | None:
        d_rmse = abs(previous.rmse - current.rmse)
        d_fit = abs(previous.fitness - current.fitness)
        if d_rmse < self.relative_rmse * previous.rmse and d_fit < self.relative_fitness * previous.fitness:
            return StopReason.RELATIVE_CHANGE
        return None


@attrs.frozen
class SmallMotion:
    """Stop when the last update moved the source points by less than ``threshold`` (RMS; 0 turns it off)."""

    threshold: float

    def __call__(self, previous: State, current: State) -> StopReason | None:
        return StopReason.SMALL_MOTION if current.motion < self.threshold else None


@attrs.frozen
class Cycle:
    """Stop when two updates bring the source points back within ``threshold`` (RMS) of where they were.

    Pairs that flip between two sets make ICP step back and forth between two poses for ever, each step large,
    rmse and fitness alternating: neither SmallMotion nor RelativeChange sees it, and the loop would run to its
    iteration limit.  The estimate has settled (on the last pose of the two), so this counts as convergence.
    0 turns it off.
    """

    threshold: float

    def __call__(self, previous: State, current: State) -> StopReason | None:
        return StopReason.CYCLE if current.returned < self.threshold else None


@attrs.frozen
class MaxIterations:
    """Stop after a fixed number of iterations (not a sign of convergence)."""

    count: int

    def __call__(self, previous: State, current: State) -> StopReason | None:
        return StopReason.MAX_ITERATIONS if current.iteration >= self.count else None


@attrs.frozen
class TimeBudget:
    """Stop once registration has run for ``seconds`` (not a sign of convergence).

    Checked after each iteration, so the last iteration may end past the budget.
    """

    seconds: float

    def __call__(self, previous: State, current: State) -> StopReason | None:
        return StopReason.TIME_BUDGET if current.elapsed >= self.seconds else None


def rms_motion(rotation: np.ndarray, translation: np.ndarray, mean: np.ndarray, covariance: np.ndarray) -> float:
    """RMS of |R p + t - p| over points p with this mean and (biased) covariance: no N x 3 temporaries.

    Independent of where the origin is, unlike the size of ``t`` itself.  The arithmetic is the ICP loop's own
    (regpipe/kit/_steps.pyx, C: nothing to compile).
    """
    return _steps.rms_motion(*(np.ascontiguousarray(value, dtype=np.float64)
                               for value in (rotation, translation, mean, covariance)))
