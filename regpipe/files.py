"""Writing files so that a failure never costs the file that was there: temp file, fsync, rename.

A write that fails (a full disk, a killed process) leaves the old file
untouched and the temporary one removed; readers see the old file or the new
one, whole, never a truncated mix.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", *, permissions: int | None = None,
                 **open_args) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path`` (durably).

    ``permissions`` default to those of the file being replaced, else what a
    plain ``open`` would give under the process's umask (``mkstemp`` would
    leave 0o600).  A link at ``path`` is followed: the file it
    points to is replaced.  Anything but a regular file there (a device, a
    named pipe, a socket, a folder) is refused, and left as it is.  A failure
    is an OSError naming ``path`` (not the temporary file, nor none, as a full
    disk's write error would).
    """
    named = Path(path)  # what errors name: the path the caller gave
    path = Path(os.path.realpath(named))  # a link is written through, as an in-place write would, not replaced
    kind = _special_kind(path)
    if kind is not None:  # renaming over it would replace the device, pipe or socket with a file
        raise OSError(errno.EINVAL, f"not a regular file ({kind}): only regular files or new paths are written",
                      str(named))
    if permissions is None:
        try:
            permissions = path.stat().st_mode & 0o7777
        except OSError:
            permissions = 0o666 & ~_umask()
    try:
        fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")  # same folder: same disk
    except OSError as exc:  # a missing or read-only folder: the file the caller asked for cannot be made
        raise _naming(exc, named) from exc
    try:
        with os.fdopen(fd, mode, **open_args) as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(temp, permissions)
        os.replace(temp, path)
    except OSError as exc:
        Path(temp).unlink(missing_ok=True)
        if exc.filename not in (None, temp):  # the caller's own error about another file
            raise
        raise _naming(exc, named) from exc
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
    sync_folder(path.parent)


_SPECIAL = ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
            (stat.S_ISFIFO, "a named pipe"), (stat.S_ISSOCK, "a socket"))


def _special_kind(path: Path) -> str | None:
    """What ``path`` is when it exists and is not a regular file; None for a regular file or no file."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    return next((kind for test, kind in _SPECIAL if test(mode)), None)


def _naming(exc: OSError, path: Path) -> OSError:
    """``exc`` naming ``path``: a full disk's write error names no file, mkstemp's the temporary one."""
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


def _umask() -> int:
    """The process's umask (Linux reports it; elsewhere set and restore it, which is safe single-threaded)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_bytes_atomically(path: str | os.PathLike, data: bytes, permissions: int | None = None) -> None:
    """Replace ``path`` by ``data``: a crash leaves the old file or the new one, whole."""
    with atomic_write(path, "wb", permissions=permissions) as stream:
        stream.write(data)


def sync_folder(folder: str | os.PathLike) -> None:
    """Make a rename durable (POSIX); where folders cannot be opened (Windows) there is nothing to do."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
