"""What a registrar returns: the final estimate and the history of how it got there."""

from __future__ import annotations

import math

import attrs

from regpipe.transform import RigidTransform

_non_negative = attrs.validators.ge(0)


def finite_or_none(value):
    """``value``, or None where it is a float that is not finite (JSON has no NaN or inf)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def json_safe(value):
    """``value`` with every non-finite float, however deeply nested, replaced by None (JSON has no NaN or inf)."""
    if isinstance(value, float):
        return finite_or_none(value)
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    return value


def _fraction(instance, attribute, value) -> None:
    if not (0.0 <= value <= 1.0):
        raise ValueError(f"{attribute.name} must lie in [0, 1], got {value}")


def _finite_non_negative(instance, attribute, value) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{attribute.name} must be finite and >= 0, got {value}")


@attrs.frozen
class IterationRecord:
    """State after one iteration (iteration 0 is the initial transform).

    ``elapsed_s`` counts from the start of the registration; ``rmse`` and
    ``fitness`` are measured at ``transform`` over the correspondences within
    the maximum correspondence distance.
    """

    iteration: int = attrs.field(validator=_non_negative)
    elapsed_s: float = attrs.field(validator=_finite_non_negative)
    rmse: float = attrs.field(validator=_finite_non_negative)
    fitness: float = attrs.field(validator=_fraction)
    correspondences: int = attrs.field(validator=_non_negative)
    transform: RigidTransform = attrs.field(validator=attrs.validators.instance_of(RigidTransform))


@attrs.frozen
class RegistrationResult:
    """The estimate of a registrar.

    ``transform`` maps source points into the target frame.  ``fitness`` is
    the fraction of source points with a correspondence, ``inlier_rmse`` the
    RMS distance over those.  ``iterations`` is None when the registrar cannot
    tell (some external libraries return only the pose); ``notes`` carries such
    caveats in words.
    """

    transform: RigidTransform = attrs.field(validator=attrs.validators.instance_of(RigidTransform))
    converged: bool = attrs.field(validator=attrs.validators.instance_of(bool))
    iterations: int | None = attrs.field(validator=attrs.validators.optional(_non_negative))
    fitness: float = attrs.field(validator=_fraction)
    inlier_rmse: float = attrs.field(validator=_finite_non_negative)
    stop_reason: str = attrs.field(validator=attrs.validators.instance_of(str))
    history: tuple[IterationRecord, ...] = attrs.field(default=(), converter=tuple)
    notes: str = ""
