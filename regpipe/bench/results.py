"""results.jsonl: one JSON line per finished task (a RunRecord, regpipe/record.py), appended whole, read back tolerantly.

A line is written with a single ``write`` of the complete text and newline, so
a killed run leaves at most one unterminated tail, which the next run cuts off
before appending.  An errored task run again appends its new record (the latest line of a task
is its record); ``--retry-failed`` moves the records it replaces into results.retried.jsonl;
runs.jsonl holds one line per ``regpipe bench`` invocation.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path

import attrs

from regpipe.errors import InputError
from regpipe.files import write_bytes_atomically
from regpipe.record import RecordError, RunRecord, show

RESULTS = "results.jsonl"
RETRIED = "results.retried.jsonl"  # records replaced by --retry-failed, kept verbatim
STALE = "results.stale.jsonl"  # records of an earlier configuration of their task, kept verbatim
RUNS = "runs.jsonl"
FAILED = ("timeout", "error")  # what --retry-failed runs again
RERUN = ("error",)  # what any bench runs again: an error is not a result (a timeout is)
COUNTS = ("ok", "error", "timeout", "skipped", "retried")  # what one invocation did, in runs.jsonl

Key = tuple[str, str, int]  # RunRecord.key: (problem, pipeline, trial)


def regular_file(path: Path) -> bool:
    """Whether ``path`` exists; an InputError if it is there but not a regular file.

    A FIFO would block a read forever and a link to /dev/zero never end it, so
    the files of a results folder are read only when they are regular files.
    """
    try:
        mode = path.stat().st_mode  # stat, unlike open, never blocks on a FIFO
    except FileNotFoundError:
        return False
    if stat.S_ISREG(mode):
        return True
    kind = next((name for test, name in _KINDS if test(mode)), "not a file")
    if path.is_symlink():
        kind = f"a link to {kind} ({os.path.realpath(path)})"
    raise InputError(f"{path}: not a regular file but {kind}; a results folder's files must be regular files")


_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a directory"))


def repair(path: Path) -> None:
    """Cut an unterminated last line (a write cut short by a kill); end a whole one (only its newline was lost)."""
    if not regular_file(path) or path.stat().st_size == 0:
        return
    with open(path, "rb+") as stream:
        data = stream.read()
        if data.endswith(b"\n"):
            return
        start = data.rfind(b"\n") + 1
        if _whole(data[start:]):
            stream.write(b"\n")
        else:
            stream.truncate(start)


def _whole(tail: bytes) -> bool:
    """Whether an unterminated last line is a complete task record (a JSON prefix of one never parses)."""
    return _record(tail)[1] is None


def read(path: Path, skipped: list[str] | None = None) -> list[RunRecord]:
    """One record per task; a line that is not one is an InputError naming ``path:line`` (the user must look),
    or, given a ``skipped`` list, is left out and said there (``path:line: why``: the report goes on without it).

    A task recorded twice (an errored task run again, a folder from before --retry-failed, or
    edited by hand) counts once: its last line wins, as it is the latest run of that task.
    """
    regular_file(path)  # a missing file holds no records; a FIFO or a device is refused
    latest: dict[Key, RunRecord] = {}
    for _, record in _entries(path, skipped):
        latest[record.key] = record
    return list(latest.values())


def _entries(path: Path, skipped: list[str] | None = None) -> Iterator[tuple[bytes, RunRecord]]:
    """(line as written, record) for every finished line of ``path``."""
    if not path.exists():
        return
    with open(path, "rb") as stream:  # bytes: an undecodable line is reported with its number
        for number, raw in enumerate(stream, 1):
            if not raw.endswith(b"\n") and not _whole(raw):
                break  # an unterminated tail cut short: not a finished task
            record, why = _record(raw)
            if why and skipped is None:
                raise InputError(f"{path}:{number}: {why}")
            if why:
                skipped.append(f"{path}:{number}: {why}")
                continue
            yield raw, record


def _record(raw: bytes) -> tuple[RunRecord | None, str | None]:
    """The task record of one line, or what is wrong with it."""
    data, why = _parse(raw)
    if why is not None:
        return None, why
    try:
        return RunRecord.from_dict(data), None
    except RecordError as exc:
        return None, f"not a task record ({exc})"


def _parse(raw: bytes) -> tuple[object, str | None]:
    """The JSON value of one line, or what is wrong with it."""
    try:
        return json.loads(raw.decode("utf-8"), parse_constant=_no_constant), None
    except UnicodeDecodeError as exc:
        return None, f"not UTF-8 text ({exc.reason} at byte {exc.start})"
    except ValueError as exc:  # JSONDecodeError, or NaN / Infinity
        return None, f"not a JSON record ({exc})"
    except RecursionError:
        return None, "not a JSON record (nested too deeply)"


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON; records hold null for a non-finite number")


class Appender:
    """Appends records to results.jsonl, each one durable once ``add`` returns."""

    def __init__(self, path: Path):
        repair(path)
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def add(self, record: dict) -> None:
        line = (json.dumps(record, allow_nan=False) + "\n").encode("utf-8")
        end = os.lseek(self.fd, 0, os.SEEK_END)
        try:
            written = os.write(self.fd, line)
            while written < len(line):  # regular files write all at once; be correct anyway
                written += os.write(self.fd, line[written:])
            os.fsync(self.fd)
        except OSError as exc:  # a full disk: leave the file as it was, and say which file
            try:
                os.ftruncate(self.fd, end)
            except OSError:
                pass  # the torn tail is cut by repair() on the next run
            raise OSError(exc.errno, exc.strerror, str(self.path)) from exc

    def close(self) -> None:
        os.close(self.fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --retry-failed, changed configurations ------------------------------------------
def set_aside(path: Path, keys: Iterable[Key], archive: str = RETRIED, *, superseded: bool = True) -> int:
    """Move every line of ``keys`` from ``path`` to ``archive`` (a file name beside it).

    With ``superseded`` (--retry-failed), also every line a later one of its task supersedes.
    The archive is written (atomically) before the live file is: a crash in between leaves
    those lines in both files, never in neither, and the next try archives each line once.
    Returns the number of lines moved.
    """
    keys = set(keys)
    entries = [(raw, record.key) for raw, record in _entries(path)]
    last = {k: i for i, (_, k) in enumerate(entries)}
    moves = [k in keys or (superseded and last[k] != i) for i, (_, k) in enumerate(entries)]
    keep = [raw for (raw, _), moved in zip(entries, moves) if not moved]
    move = [raw for (raw, _), moved in zip(entries, moves) if moved]
    if move:
        mode = stat.S_IMODE(path.stat().st_mode)
        kept = path.with_name(archive)
        old = kept.read_bytes() if regular_file(kept) else b""  # regular_file: a FIFO there must not hang us
        if old and not old.endswith(b"\n"):
            old += b"\n"
        seen = set(old.splitlines(keepends=True))
        write_bytes_atomically(kept, old + b"".join(raw for raw in move if raw not in seen), mode)
        write_bytes_atomically(path, b"".join(keep), mode)
    return len(move)


# runs.jsonl ------------------------------------------------------------------------
@attrs.frozen
class Runs:
    """The readable lines of runs.jsonl, and a note for each line skipped."""

    runs: tuple[dict, ...]
    skipped: tuple[str, ...]


def add_run(path: Path, run: dict) -> None:
    """Append one invocation's line, durably (a torn tail of a killed writer is cut first)."""
    with Appender(path) as appender:
        appender.add(run)


def read_runs(path: Path) -> Runs:
    """Every line of runs.jsonl that is a JSON object; the others are skipped with a note (it only informs)."""
    if not regular_file(path):
        return Runs((), ())
    runs, skipped = [], []
    with open(path, "rb") as stream:
        for number, raw in enumerate(stream, 1):
            run, why = _parse(raw) if raw.endswith(b"\n") else (None, "unterminated (a write cut short)")
            if why is None and not isinstance(run, dict):
                why = f"expected an object, got {show(run)}"
            if why:
                skipped.append(f"{path.name}:{number}: {why}")
            else:
                runs.append(run)
    return Runs(tuple(runs), tuple(skipped))
