"""results.jsonl: one JSON line per finished task, appended whole, read back tolerantly.

A line is written with a single ``write`` of the complete text and newline, so
a killed run leaves at most one unterminated tail, which the next run cuts off
before appending.
"""

from __future__ import annotations

import json
import os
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
    if not path.exists():
        return []
    records = []
    with open(path, encoding="utf-8") as stream:
        for number, line in enumerate(stream, 1):
            if not line.endswith("\n"):
                break  # an unterminated tail: not a finished task
            try:
                record = json.loads(line)
            except json.JSONDecodeError as exc:
                raise InputError(f"{path}:{number}: not a JSON record ({exc})") from None
            if not isinstance(record, dict) or not {"problem", "pipeline", "trial"} <= set(record):
                raise InputError(f"{path}:{number}: not a task record")
            records.append(record)
    return records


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
