"""attrs validators shared by the built-in components."""

from __future__ import annotations

import numpy as np

import math


def is_finite_positive(value) -> bool:
    """A finite number > 0 (NaN and infinities are not): the rule of :func:`positive`, of the bench config's
    positive keys (``bench.success``, ``time_limit_s``) and of ``regpipe run --success-*``, written once."""
    return math.isfinite(value) and value > 0


def positive(instance, attribute, value) -> None:
    if value is not None and not is_finite_positive(value):
        raise ValueError(f"parameter {attribute.name!r} must be a finite number > 0, got {value!r}")


def positive_or_infinite(instance, attribute, value) -> None:
    """> 0, infinity allowed (a bound that is off), NaN not."""
    if value is not None and not (value > 0):
        raise ValueError(f"parameter {attribute.name!r} must be a number > 0 (inf: no bound), got {value!r}")


def non_negative(instance, attribute, value) -> None:
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise ValueError(f"parameter {attribute.name!r} must be a finite number >= 0, got {value!r}")


def at_least_one(instance, attribute, value) -> None:
    if value is not None and value < 1:
        raise ValueError(f"parameter {attribute.name!r} must be >= 1, got {value!r}")


def open_unit_interval(instance, attribute, value) -> None:
    if value is not None and not (0.0 < value <= 1.0):
        raise ValueError(f"parameter {attribute.name!r} must lie in (0, 1], got {value!r}")


def fraction_below_one(instance, attribute, value) -> None:
    """(0, 1), both ends open: a probability short of certainty, a ratio that must leave room."""
    if value is not None and not (0.0 < value < 1.0):
        raise ValueError(f"parameter {attribute.name!r} must lie in (0, 1), got {value!r}")


#: Most points a sampler may be asked to make (about 2.4 GB of coordinates alone).
MAX_SAMPLE_POINTS = 100_000_000


def point_count(instance, attribute, value) -> None:
    if value is not None and not 1 <= value <= MAX_SAMPLE_POINTS:
        raise ValueError(f"parameter {attribute.name!r} must lie in [1, {MAX_SAMPLE_POINTS:,}], got {value!r}")


def count_or_zero(instance, attribute, value) -> None:
    """An integer >= 0 (0: off), not a bool."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"parameter {attribute.name!r} must be an integer >= 0, got {value!r}")


def seed_value(instance, attribute, value) -> None:
    if value is not None and value < 0:
        raise ValueError(f"parameter {attribute.name!r} must be a non-negative integer or None, got {value!r}")


#: More threads than this is a typo, and some libraries crash on it.
MAX_THREADS = 1024


def thread_count(instance, attribute, value) -> None:
    """-1 (all cores) or 1..MAX_THREADS, as scipy's ``workers`` takes."""
    if value is not None and not (value == -1 or 1 <= value <= MAX_THREADS):
        raise ValueError(f"parameter {attribute.name!r} must be -1 (all cores) or 1..{MAX_THREADS}, got {value!r}")
