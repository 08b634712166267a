"""One rule that orders pipelines, for every table, "best" and "won" of a report and its Pareto figure.

A pipeline that succeeds more often ranks first.  Among equal success, the
lower median rotation error wins, unless the two errors are within the
rule's tolerance of each other (``error_tolerance_deg``: a tenth of the
success threshold by default, so 0.065 and 0.992 degrees under a 1 degree
threshold are not "equal", while two pipelines ending on the same optimum
are); then the lower median time to success.

Errors are compared in steps of the tolerance (each median rounded down to a
whole number of tolerances), so the order is a true order: "within the
tolerance" is not transitive, rounding is.  Time to success is
summary.time_to_success, over the successful trials; a pipeline without any
is ordered by its median total time, after those with one.
"""

from __future__ import annotations

import math
from typing import Iterable

import attrs

from regpipe.metrics import SUCCESS_ROTATION_DEG

#: The default error tolerance, as a fraction of the success threshold's rotation.
TOLERANCE_OF_THRESHOLD = 0.1


def _positive(instance, attribute, value) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{attribute.name} must be a finite number > 0, got {value!r}")


@attrs.frozen
class RankingRule:
    """The order of pipelines (see the module's docstring); ``describe`` says it in one sentence for the page."""

    error_tolerance_deg: float = attrs.field(default=TOLERANCE_OF_THRESHOLD * SUCCESS_ROTATION_DEG,
                                             validator=_positive)

    @classmethod
    def for_threshold(cls, rotation_deg: float) -> RankingRule:
        """The rule whose tolerance is TOLERANCE_OF_THRESHOLD of a sweep's success rotation threshold."""
        return cls(TOLERANCE_OF_THRESHOLD * rotation_deg)

    def key(self, row: dict) -> tuple:
        """Sort key of a summary row (summary.summarise's keys): smaller ranks first."""
        error = row.get("rotation_error_deg_median")
        step = math.inf if error is None else math.floor(error / self.error_tolerance_deg)
        to_success = row.get("time_to_success_s_median")
        total = row.get("total_s_median")
        return (-row["success_rate"], step, to_success is None,
                math.inf if to_success is None else to_success, math.inf if total is None else total,
                row["pipeline"])

    def order(self, rows: Iterable[dict]) -> list[dict]:
        """``rows`` best first."""
        return sorted(rows, key=self.key)

    def best(self, rows: Iterable[dict]) -> dict[str, dict]:
        """Per problem, its first row by this rule."""
        out: dict[str, dict] = {}
        for row in rows:
            current = out.get(row["problem"])
            if current is None or self.key(row) < self.key(current):
                out[row["problem"]] = row
        return out

    def describe(self) -> str:
        return ("Pipelines are ranked by success rate; at equal success by median rotation error, errors in the same "
                f"{self.error_tolerance_deg:g} deg step counting as equal; then by median time to success, over the "
                "successful trials (a pipeline with none: by its median total time, after those with one).")
