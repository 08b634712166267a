"""attrs validators shared by the built-in components."""

from __future__ import annotations

import math


def positive(instance, attribute, value) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ValueError(f"parameter {attribute.name!r} must be a finite number > 0, got {value!r}")


def non_negative(instance, attribute, value) -> None:
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise ValueError(f"parameter {attribute.name!r} must be a finite number >= 0, got {value!r}")


def at_least_one(instance, attribute, value) -> None:
    if value is not None and value < 1:
        raise ValueError(f"parameter {attribute.name!r} must be >= 1, got {value!r}")


def open_unit_interval(instance, attribute, value) -> None:
    if value is not None and not (0.0 < value <= 1.0):
        raise ValueError(f"parameter {attribute.name!r} must lie in (0, 1], got {value!r}")
