"""One writer per results folder: an OS lock on DIR/.lock, held while a sweep may write into DIR.

``flock`` belongs to the open file, so the kernel releases it when the holder
exits however it ends (``kill -9`` included): there is no stale lock to clean
up.  The file itself stays: deleting a lock file races with a process that has
just opened it.  Its text is the holder's pid, for the message of the one refused.
"""

from __future__ import annotations

import contextlib
import os
import stat
import time
from collections.abc import Iterator
from pathlib import Path

from regpipe.errors import InputError, RegpipeError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no flock; a second writer goes undetected there
    fcntl = None

LOCK = ".lock"


class FolderBusy(RegpipeError):
    """The results folder is being written by another ``regpipe bench``."""


@contextlib.contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """Hold the folder's lock for the block, or raise FolderBusy at once naming the holder's pid."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    path = Path(folder) / LOCK
    # no following links, no waiting on a FIFO: only a regular file of the folder's own is a lock
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0), 0o644)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError(f"{path}: not a regular file; delete it (regpipe bench makes its lock there)")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FolderBusy(f"{folder}: another `regpipe bench` is writing to it ({_holder(path)}); "
                             "wait for it to end or use another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)  # no pid of a finished holder left behind
    finally:
        os.close(fd)  # releases the lock


def _holder(path: Path) -> str:
    """``pid N`` from the lock file; the holder writes it just after locking, so wait a moment for it."""
    for _ in range(20):
        try:
            text = path.read_text(encoding="ascii", errors="replace").strip()
        except OSError:
            text = ""
        if text.isdigit():
            return f"pid {text}"
        time.sleep(0.01)
    return "pid unknown"
