"""results.jsonl: one JSON line per finished task, appended whole, read back tolerantly.

A line is written with a single ``write`` of the complete text and newline, so
a killed run leaves at most one unterminated tail, which the next run cuts off
before appending.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from regpipe.errors import InputError

RESULTS = "results.jsonl"


def repair(path: Path) -> None:
    """Cut an unterminated last line (a write cut short by a kill)."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as stream:
        data = stream.read()
        if data.endswith(b"\n"):
            return
        stream.truncate(data.rfind(b"\n") + 1)


def read(path: Path) -> list[dict]:
    """Every finished record; a line that is not one is an InputError naming ``path:line`` (the user must look)."""
    if not path.exists():
        return []
    records = []
    with open(path, "rb") as stream:  # bytes: an undecodable line is reported with its number
        for number, raw in enumerate(stream, 1):
            if not raw.endswith(b"\n"):
                break  # an unterminated tail: not a finished task
            try:
                record = json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
            except UnicodeDecodeError as exc:
                raise InputError(f"{path}:{number}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
            except ValueError as exc:  # JSONDecodeError, or NaN / Infinity
                raise InputError(f"{path}:{number}: not a JSON record ({exc})") from None
            except RecursionError:
                raise InputError(f"{path}:{number}: not a JSON record (nested too deeply)") from None
            problem = _record_problem(record)
            if problem:
                raise InputError(f"{path}:{number}: not a task record ({problem})")
            records.append(record)
    return records


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON; records hold null for a non-finite number")


STATUSES = ("ok", "timeout", "error")
_HISTORY_NUMBERS = ("elapsed_s", "rotation_error_deg", "translation_error_rel")


def _show(value, limit: int = 60) -> str:
    """The offending value as JSON, cut short: a message stays one readable line."""
    text = json.dumps(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _number(value) -> bool:
    """A finite JSON number or null (huge integers compare exactly, so they fail the bound too)."""
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool)
                             and abs(value) <= sys.float_info.max)


def _trial(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _timings(value) -> bool:
    return isinstance(value, dict) and all(_number(v) for v in value.values())


# The keys the summary, plots and resume read, in the order they are checked: (test, what it must be, required).
# "ok" means required in records of finished tasks only; others are checked when present.
_KEYS = {
    "problem": (lambda v: isinstance(v, str), "a string", True),
    "pipeline": (lambda v: isinstance(v, str), "a string", True),
    "trial": (_trial, "an integer >= 0", True),
    "status": (lambda v: v in STATUSES, "one of " + ", ".join(STATUSES), True),
    "success": (lambda v: isinstance(v, bool), "true or false", True),
    "initial_rotation_deg": (_number, "a number or null", False),
    "rotation_error_deg": (_number, "a number or null", "ok"),
    "translation_error_rel": (_number, "a number or null", "ok"),
    "iterations": (_number, "a number or null", "ok"),
    "time_to_accuracy_s": (_number, "a number or null", False),
    "timings": (_timings, "an object of numbers", "ok"),
    "history": (lambda v: isinstance(v, list), "an array", "ok"),
}


def _record_problem(record) -> str | None:
    """What makes ``record`` unusable by the summary, plots and resume, or None."""
    if not isinstance(record, dict):
        return f"expected an object, got {_show(record)}"
    for key, (test, what, required) in _KEYS.items():
        if key not in record:
            if required is True or (required == "ok" and record["status"] == "ok"):
                return f"no key {key!r}"
        elif not test(record[key]):
            return f"{key} must be {what}, got {_show(record[key])}"
    return _history_problem(record["history"]) if "history" in record else None


def _history_problem(history: list) -> str | None:
    for i, entry in enumerate(history):
        if not isinstance(entry, dict):
            return f"history[{i}] must be an object, got {_show(entry)}"
        for key in _HISTORY_NUMBERS:
            if key not in entry:
                return f"history[{i}]: no key {key!r}"
            if not _number(entry[key]):
                return f"history[{i}].{key} must be a number or null, got {_show(entry[key])}"
    return None


class Appender:
    """Appends records to results.jsonl, each one durable once ``add`` returns."""

    def __init__(self, path: Path):
        repair(path)
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def add(self, record: dict) -> None:
        line = (json.dumps(record, allow_nan=False) + "\n").encode("utf-8")
        written = os.write(self.fd, line)
        while written < len(line):  # regular files write all at once; be correct anyway
            written += os.write(self.fd, line[written:])
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
