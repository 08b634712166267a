"""RunRecord: what one run produced, as one JSON object; the schema of ``regpipe run --json`` and of results.jsonl.

One frozen attrs type defines every key, once:

- made once, by :meth:`RunRecord.of` from a :class:`~regpipe.pipeline.RunReport` (with a bench task's identity,
  its problem's initial rotation and the success thresholds when there is a task), or by
  :meth:`RunRecord.failed` for a task that ended in an error or a timeout (the same keys, null where nothing was
  measured);
- checked when made: every field has a validator, so a record that exists is a valid one;
- written once, by :meth:`RunRecord.to_dict` (``regpipe run --json``, each line of results.jsonl);
- read back once, by :meth:`RunRecord.from_dict`, which names the first bad key
  (``history[0].rotation_error_deg must be an angle of 0 to 180 degrees or null, got []``) and reads records of earlier versions:
  a key added since (``transform``, ``fingerprint``, ``recall``, ``correspondence_rmse``, ``fitness_bound``,
  ``chosen``, ``timings.scale_s``, history
  ``correspondences``, ``timings.warmup_s``) reads as null; a key it does not know is left out.

No number in a record is NaN or Infinity: each number field turns a non-finite value into None when the record is
made (an error relative to a zero diagonal is undefined, not infinite), so what to_dict gives is JSON as it is.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import attr
import attrs
import numpy as np

from regpipe.errors import InputError
from regpipe.result import finite_or_none
from regpipe.transform import RigidTransform

from regpipe.pipeline import RunReport, Timings

if TYPE_CHECKING:  # only their attributes are read here
    from regpipe.metrics import PoseError, RecallCriterion
    from regpipe.result import IterationRecord, RegistrationResult
    from regpipe.transform import RigidTransform

STATUSES = ("ok", "timeout", "error")


class RecordError(InputError):
    """A value a run record cannot hold; the message names its key."""


def show(value: Any, limit: int = 60) -> str:
    """The offending value as JSON, cut short: a message stays one readable line."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):  # not JSON data at all (made in Python): say what it is
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@attrs.frozen
class Kind:
    """What a value must be: a test and its words (``a string``); an attrs validator that names the key."""

    test: Callable[[Any], bool]
    what: str

    def check(self, value: Any, key: str) -> None:
        if not self.test(value):
            raise RecordError(f"{key} must be {self.what}, got {show(value)}")

    def __call__(self, instance, attribute, value) -> None:
        self.check(value, attribute.name)

    def or_null(self) -> Kind:
        return Kind(lambda v: v is None or self.test(v), f"{self.what} or null")


def _is_finite_number(value) -> bool:
    """An int or a float (not a bool) that a float holds finitely: not NaN, not +-inf, no integer past the float
    range (huge integers compare exactly, so they fail the bound too)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and abs(value) <= sys.float_info.max


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= sys.maxsize


STRING = Kind(lambda v: isinstance(v, str), "a string")
COUNT = Kind(_is_count, "an integer >= 0")
NUMBER = Kind(_is_finite_number, "a number")
#: Longest time a record may hold: about 30 years; beyond is no measurement (and axes of 1e308 s overflow)
MAX_SECONDS = 1e9
SECONDS = Kind(lambda v: _is_finite_number(v) and 0 <= v <= MAX_SECONDS, "a number of seconds from 0 to 1e9")
#: A rotation error: no rotation is further than 180 degrees from another (a hair over, for round-off)
ANGLE = Kind(lambda v: _is_finite_number(v) and 0 <= v <= 180 + 1e-9, "an angle of 0 to 180 degrees")
BOOL = Kind(lambda v: isinstance(v, bool), "true or false")
STATUS = Kind(lambda v: v in STATUSES, "one of " + ", ".join(STATUSES))


def _value(kind: Kind, need: str | None = None, default: Any = None, *, read=None, converter=None):
    """A record field of ``kind``, null allowed where the default is None (a lone run, a failed task).

    ``need``, what a record read back must have: "always" the key, "task" (in a task's record) a value, not
    null: its identity and success; "ok" (in a finished task's record) the key; None: nothing.
    ``read``: how a JSON value becomes the field's (nested records); a plain value is taken as it is.
    """
    return attrs.field(default=default, converter=converter, validator=kind.or_null() if default is None else kind,
                       metadata={"kind": kind, "need": need, "read": read})


def _number(need: str | None = None, kind: Kind = NUMBER):
    return _value(kind, need, converter=finite_or_none)


def _seconds(need: str | None = None):
    return _number(need, SECONDS)


@attrs.frozen(kw_only=True)
class HistoryRow:
    """One iteration (iteration 0: the initial state); error keys null without ground truth."""

    iteration: int | None = _value(COUNT)
    elapsed_s: float | None = _seconds("always")  # the plots draw error against time and iteration
    rmse: float | None = _number()
    fitness: float | None = _number()
    correspondences: int | None = _value(COUNT)
    rotation_error_deg: float | None = _number("always", kind=ANGLE)
    translation_error: float | None = _number()
    translation_error_rel: float | None = _number("always")

    @classmethod
    def of(cls, state: IterationRecord, error: PoseError | None) -> HistoryRow:
        return cls(iteration=state.iteration, elapsed_s=state.elapsed_s, rmse=state.rmse, fitness=state.fitness,
                   correspondences=state.correspondences,
                   rotation_error_deg=None if error is None else error.rotation_deg,
                   translation_error=None if error is None else error.translation,
                   translation_error_rel=None if error is None else error.translation_rel)


def _number_or_null(value) -> bool:
    value = finite_or_none(value)
    return value is None or _is_finite_number(value)


# what the JSON of the nested records must be, and what the fields hold once read
_TIMINGS_JSON = Kind(lambda v: isinstance(v, dict) and all(map(_number_or_null, v.values())), "an object of numbers")
_HISTORY_JSON = Kind(lambda v: isinstance(v, list), "an array")
TIMINGS = Kind(lambda v: isinstance(v, Timings), "Timings")
HISTORY = Kind(lambda v: isinstance(v, tuple) and all(isinstance(row, HistoryRow) for row in v),
               "a tuple of HistoryRow")


def _read_timings(value: Any, key: str) -> Timings:
    """The pipeline's Timings from JSON: each stage's seconds a number >= 0 or null (absent in older records)."""
    _TIMINGS_JSON.check(value, key)
    seconds = {}
    for field in attrs.fields(Timings):
        if field.name in value:
            seconds[field.name] = finite_or_none(value[field.name])
            SECONDS.or_null().check(seconds[field.name], f"{key}.{field.name}")
    return Timings(**seconds)


def _read_history(value: Any, key: str) -> tuple[HistoryRow, ...]:
    _HISTORY_JSON.check(value, key)
    return tuple(_read(HistoryRow, row, f"{key}[{i}]") for i, row in enumerate(value))


def _is_matrix(value) -> bool:
    return (isinstance(value, (list, tuple)) and len(value) == 4
            and all(isinstance(row, (list, tuple)) and len(row) == 4 and all(map(_is_finite_number, row))
                    for row in value))


def _matrix(value):
    """Rows as tuples (a frozen record holds no lists); anything else is left for the validator to refuse."""
    return tuple(map(tuple, value)) if _is_matrix(value) else value


def _is_rigid(value) -> bool:
    if not _is_matrix(value):
        return False
    try:
        RigidTransform(np.array(value, dtype=np.float64))
    except InputError:
        return False
    return True


MATRIX = Kind(_is_rigid, "a rigid 4 x 4 transform (an orthonormal rotation block, a last row of 0 0 0 1)")


@attrs.frozen(kw_only=True)
class CoarseStage:
    """A coarse stage's estimate (where the fine registrar started) and its errors; null errors without ground truth."""

    transform: tuple[tuple[float, ...], ...] | None = _value(MATRIX, converter=_matrix)
    rotation_error_deg: float | None = _number(kind=ANGLE)
    translation_error: float | None = _number()
    translation_error_rel: float | None = _number()
    converged: bool | None = _value(BOOL)
    stop_reason: str | None = _value(STRING)
    notes: str | None = _value(STRING)

    @classmethod
    def of(cls, result: RegistrationResult, error: PoseError | None) -> CoarseStage:
        return cls(transform=result.transform.tolist(), converged=result.converged, stop_reason=result.stop_reason,
                   notes=result.notes, rotation_error_deg=None if error is None else error.rotation_deg,
                   translation_error=None if error is None else error.translation,
                   translation_error_rel=None if error is None else error.translation_rel)


def _is_scalar_object(value) -> bool:
    return isinstance(value, dict) and all(isinstance(k, str) for k in value) and all(
        v is None or isinstance(v, (str, bool)) or _is_finite_number(v) for v in value.values())


def _is_chosen(value) -> bool:
    """What Chosen.to_dict writes: the scale's numbers and, per stage, the parameters chosen."""
    return (isinstance(value, dict) and all(_is_finite_number(value.get(k)) for k in SCALE_KEYS)
            and all(_is_scalar_object(value.get(stage, {})) for stage in ("registrar", "coarse")))


SCALE_KEYS = ("spacing", "source_spacing", "diagonal")
CHOSEN = Kind(_is_chosen, "an object with spacing, source_spacing, diagonal and the registrar's and coarse stage's "
                          "chosen parameters")
_COARSE_JSON = Kind(lambda v: isinstance(v, dict), "an object")
COARSE = Kind(lambda v: isinstance(v, CoarseStage), "CoarseStage")


def _read_coarse(value: Any, key: str) -> CoarseStage | None:
    if value is None:
        return None
    _COARSE_JSON.check(value, key)
    return _read(CoarseStage, value, key)


@attrs.frozen(kw_only=True)
class RunRecord:
    """One run: a bench task's (results.jsonl) or a lone one's (``regpipe run --json``, task keys null).

    Keys, in the order they are written and checked: the task's identity (``problem``, ``pipeline`` and
    ``trial`` name it; ``seed`` is the pipeline's sampling seed, ``problem_seed`` its problem's, ``fingerprint``
    its configuration's: bench/fingerprint.py), then what came of it (``status``, ``error``: the message of a
    failed task, ``success``: both errors under the sweep's thresholds, ``recall``: the problem's benchmark
    criterion met, null without a criterion, ground truth or a finished run), the errors against ground truth
    (null without it; ``correspondence_rmse``, the 3DMatch RMSE, also null without an information matrix), the
    estimate, its ``fitness`` and ``inlier_rmse`` within ``fitness_bound`` (the pipeline's score, the same for
    every registrar), the lengths ``chosen`` from the data, the sizes, the stage times, ``time_to_accuracy_s`` (the registration time at which
    an iteration first met both thresholds), the registrar's ``notes``, the ``coarse`` stage's estimate and errors
    (null without one) and the fine registrar's per-iteration ``history``.
    """

    problem: str | None = _value(STRING, "task")
    pipeline: str | None = _value(STRING, "task")
    trial: int | None = _value(COUNT, "task")
    seed: int | None = _value(COUNT)
    problem_seed: int | None = _value(COUNT)
    fingerprint: str | None = _value(STRING)
    status: str = _value(STATUS, "always", "ok")
    error: str | None = _value(STRING)
    success: bool | None = _value(BOOL, "task")
    recall: bool | None = _value(BOOL)  # regpipe.metrics.RecallCriterion.met; null: no criterion or no ground truth
    initial_rotation_deg: float | None = _number(kind=ANGLE)
    overlap: float | None = _number()  # the fraction of the source its target sees (regpipe.metrics.overlap)
    rotation_error_deg: float | None = _number("ok", kind=ANGLE)
    translation_error: float | None = _number()
    translation_error_rel: float | None = _number("ok")
    correspondence_rmse: float | None = _number()  # regpipe.metrics.correspondence_rmse; null: no information matrix
    transform: tuple[tuple[float, ...], ...] | None = _value(MATRIX, converter=_matrix)
    iterations: int | float | None = _value(NUMBER, "ok")  # registrars that cannot tell give null
    converged: bool | None = _value(BOOL)
    stop_reason: str | None = _value(STRING)
    fitness: float | None = _number()  # within fitness_bound, measured by the pipeline (pipeline.Score)
    inlier_rmse: float | None = _number()
    fitness_bound: float | None = _number()  # null: the registrar's own figures (records from before scores)
    chosen: dict | None = _value(CHOSEN)  # the data's scale and the parameters chosen from it (pipeline.Chosen)
    source_points: int | None = _value(COUNT)  # after sampling
    target_points: int | None = _value(COUNT)
    timings: Timings | None = _value(TIMINGS, "ok", read=_read_timings)
    time_to_accuracy_s: float | None = _seconds()
    notes: str | None = _value(STRING)
    coarse: CoarseStage | None = _value(COARSE, read=_read_coarse)  # null: no coarse stage
    history: tuple[HistoryRow, ...] = _value(HISTORY, "ok", (), read=_read_history, converter=tuple)

    @property
    def key(self) -> tuple[str, str, int]:
        """(problem, pipeline, trial): which task this is the record of."""
        return (self.problem, self.pipeline, self.trial)

    @classmethod
    def of(cls, report: RunReport, *, thresholds: tuple[float, float] | None = None,
           initial_rotation_deg: float | None = None, overlap: float | None = None,
           criterion: RecallCriterion | None = None, information=None, truth: RigidTransform | None = None,
           **task: Any) -> RunRecord:
        """The record of ``report``; for a bench task, ``task`` is its identity (problem, pipeline, trial, seed,
        problem_seed, fingerprint), ``initial_rotation_deg`` and ``overlap`` its problem's, and ``thresholds``
        (rotation_deg, translation_rel) decide ``success`` and ``time_to_accuracy_s``.

        ``criterion`` (its problem's benchmark's, ``Problem.recall``) decides ``recall``; ``information`` (6 x 6,
        ``Problem.information``) and the ground ``truth`` give ``correspondence_rmse``, which the criterion's
        ``rmse`` threshold, if it has one, also judges."""
        r, e, score = report.result, report.error, report.score
        rmse = None
        if information is not None and truth is not None:
            from regpipe.metrics import correspondence_rmse

            rmse = correspondence_rmse(r.transform, truth, information)
        recall = None if criterion is None else criterion.met(e, rmse)  # before an inf is nulled
        errors = report.history_errors if report.history_errors is not None else (None,) * len(r.history)
        success = time_to_accuracy = None
        if thresholds is not None:
            rotation_limit, translation_limit = thresholds

            def met(error: PoseError | None) -> bool:  # compared before any non-finite value is nulled
                return (error is not None and error.rotation_deg < rotation_limit
                        and error.translation_rel < translation_limit)

            success = met(e)
            time_to_accuracy = next((state.elapsed_s for state, error in zip(r.history, errors) if met(error)), None)
        return cls(
            **task, status="ok", success=success, recall=recall, initial_rotation_deg=initial_rotation_deg,
            overlap=overlap, rotation_error_deg=None if e is None else e.rotation_deg,
            translation_error=None if e is None else e.translation,
            translation_error_rel=None if e is None else e.translation_rel, correspondence_rmse=rmse,
            transform=r.transform.tolist(), iterations=r.iterations, converged=r.converged,
            stop_reason=r.stop_reason, fitness=r.fitness if score is None else score.fitness,
            inlier_rmse=r.inlier_rmse if score is None else score.inlier_rmse,
            fitness_bound=None if score is None else score.bound,
            chosen=None if report.chosen is None else report.chosen.to_dict(),
            source_points=report.source_points, target_points=report.target_points, timings=report.timings,
            time_to_accuracy_s=time_to_accuracy, notes=r.notes,
            coarse=None if report.coarse is None else CoarseStage.of(report.coarse, report.coarse_error),
            history=tuple(HistoryRow.of(state, error) for state, error in zip(r.history, errors)),
        )

    @classmethod
    def failed(cls, status: str, message: str, elapsed_s: float | None = None, **task: Any) -> RunRecord:
        """A task that ended in an error or a timeout after ``elapsed_s``: not a success, nothing else measured
        (``recall`` null: the summary counts the trial as a miss where its problem has a criterion)."""
        return cls(**task, status=status, error=message, success=False, timings=Timings(total_s=elapsed_s))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data: nested records as objects, tuples as arrays, None as null."""
        return attr.asdict(self, retain_collection_types=False)  # attrs.asdict would keep the tuples

    @classmethod
    def from_dict(cls, data: Any, *, task: bool = True) -> RunRecord:
        """The record ``data`` (a JSON object) holds; a RecordError naming the first bad key.

        ``task``: the record of a bench task (a line of results.jsonl) must name its task and say whether it
        succeeded; False reads a lone run's (``regpipe run --json``) too.
        """
        if not isinstance(data, dict):
            raise RecordError(f"expected an object, got {show(data)}")
        return _read(cls, data, "", task=task)


def _read(cls, data: Any, where: str, *, task: bool = False):
    """An instance of the record class ``cls`` from the JSON object ``data`` at key path ``where``.

    Key by key in field order, so the first bad key is the one named; a key it does not know is left out.
    """
    if not isinstance(data, dict):
        raise RecordError(f"{where} must be an object, got {show(data)}")
    values = {}
    for field in attrs.fields(cls):
        name, need, kind = field.name, field.metadata["need"], field.metadata["kind"]
        key = f"{where}.{name}" if where else name
        if name not in data:
            if need == "always" or need == "task" and task or need == "ok" and values.get("status") == "ok":
                raise RecordError(f"{where}: no key {name!r}" if where else f"no key {name!r}")
            continue
        value = data[name]
        if need == "task" and task:
            kind.check(value, key)  # not null: a task's record names its task and says how it went
        if field.metadata["read"] is not None:
            value = field.metadata["read"](value, key)
        elif field.converter is not None:
            value = field.converter(value)
        field.validator.check(value, key)
        values[name] = value
    return cls(**values)


def as_records(records: Iterable[RunRecord | dict]) -> list[RunRecord]:
    """Records as RunRecords: a dict (a JSON line read by other code) is read through the one schema."""
    return [r if isinstance(r, RunRecord) else RunRecord.from_dict(r) for r in records]
