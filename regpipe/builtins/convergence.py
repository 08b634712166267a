"""Small named stopping rules for iterative registrars.

Each checker looks at the two latest iteration states and returns a stop
reason (a short kebab-case string) or None.  A registrar runs them in order
and stops at the first reason.
"""

from __future__ import annotations

import attrs
import numpy as np

#: Reasons a registrar reports in RegistrationResult.stop_reason.
CONVERGED_REASONS = frozenset({"relative-change", "small-increment"})


@attrs.frozen
class State:
    """What the checkers see of one iteration."""

    iteration: int
    rmse: float
    fitness: float
    increment_rotation_rad: float = 0.0
    increment_translation: float = 0.0


@attrs.frozen
class RelativeChange:
    """Stop when rmse and fitness both change by less than a fraction of their previous values."""

    relative_rmse: float
    relative_fitness: float

    def __call__(self, previous: State, current: State) -> str | None:
        d_rmse = abs(previous.rmse - current.rmse)
        d_fit = abs(previous.fitness - current.fitness)
        if d_rmse <= self.relative_rmse * previous.rmse and d_fit <= self.relative_fitness * previous.fitness:
            return "relative-change"
        return None


@attrs.frozen
class SmallIncrement:
    """Stop when the last update moved less than the given rotation and translation."""

    rotation_rad: float
    translation: float

    def __call__(self, previous: State, current: State) -> str | None:
        if current.increment_rotation_rad <= self.rotation_rad and current.increment_translation <= self.translation:
            return "small-increment"
        return None


@attrs.frozen
class MaxIterations:
    """Stop after a fixed number of iterations (not a sign of convergence)."""

    count: int

    def __call__(self, previous: State, current: State) -> str | None:
        return "max-iterations" if current.iteration >= self.count else None


def rotation_angle(rotation: np.ndarray) -> float:
    """Angle in radians of a rotation matrix, accurate near zero."""
    # sin from the skew part, cos from the trace: atan2 keeps precision at both ends.
    skew = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])
    return float(np.arctan2(0.5 * np.linalg.norm(skew), 0.5 * (np.trace(rotation) - 1.0)))
