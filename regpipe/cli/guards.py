"""What plugin code may leave in a command: text on stdout under ``--json``, threads that keep the process alive,
other libraries' warnings.

- Under ``--json``, stdout is the JSON document alone. While the command runs, Python's ``sys.stdout`` and file
  descriptor 1 both point at stderr, so a plugin's ``print()`` or ``os.write(1, ...)`` lands there; the command
  writes its JSON to :func:`json_output`, the real stdout kept aside.
- A thread plugin code started and left running (not a daemon) would keep the process from exiting after the
  command is done: :func:`leftover_threads` finds them, and the ``regpipe`` command then exits without waiting,
  saying so on stderr.
- Warnings raised by other libraries (numba on an old TBB, matplotlib on odd data) are not regpipe's to show: under
  :func:`debug_warnings` they go to the debug output (stderr, with ``--debug``) and nowhere otherwise; regpipe
  itself says what matters in its own one-line messages.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import threading
import warnings
from collections.abc import Iterator
from typing import TextIO

_JSON_OUTPUT: TextIO | None = None


def json_output() -> TextIO:
    """Where a command writes its ``--json`` document: the real stdout, kept aside by :func:`json_stdout`."""
    return _JSON_OUTPUT if _JSON_OUTPUT is not None else sys.stdout


@contextlib.contextmanager
def json_stdout() -> Iterator[None]:
    """While inside: ``sys.stdout`` and, where stdout is a real file descriptor, fd 1 write to stderr, and
    :func:`json_output` to the stdout that was."""
    global _JSON_OUTPUT
    previous_stdout, previous_output = sys.stdout, _JSON_OUTPUT
    saved = None
    try:
        descriptor = sys.stdout.fileno() if sys.stdout is not None else None
    except (AttributeError, OSError, io.UnsupportedOperation):  # captured (pytest's capsys), or no stdout
        descriptor = None
    if descriptor == 1:
        sys.stdout.flush()
        saved = os.dup(1)
        os.dup2(2, 1)
        _JSON_OUTPUT = open(saved, "w", encoding="utf-8", closefd=False)  # noqa: SIM115 - closed below
    else:
        _JSON_OUTPUT = previous_stdout
    sys.stdout = sys.stderr
    try:
        yield
    finally:
        sys.stdout = previous_stdout
        if saved is not None:
            try:
                _JSON_OUTPUT.flush()
            finally:
                _JSON_OUTPUT.close()
                os.dup2(saved, 1)
                os.close(saved)
        _JSON_OUTPUT = previous_output


def leftover_threads() -> list[threading.Thread]:
    """Threads that are alive, not daemons, and not the main thread or an idle pool worker of the standard
    library (those end at exit): what would keep the interpreter waiting."""
    main = threading.main_thread()
    return [t for t in threading.enumerate()
            if t is not main and t.is_alive() and not t.daemon and not _pool_worker(t)]


def _pool_worker(thread: threading.Thread) -> bool:
    # concurrent.futures' workers leave at interpreter exit once their queue says so
    target = getattr(thread, "_target", None)
    return getattr(target, "__module__", "").startswith("concurrent.futures")


@contextlib.contextmanager
def debug_warnings(debug: bool) -> Iterator[None]:
    """While inside, every warning is shown as one ``regpipe: debug: ...`` line on stderr with ``debug``, else
    dropped."""
    def show(message, category, filename, lineno, file=None, line=None):
        if debug:
            where = os.path.basename(filename)
            print(f"regpipe: debug: {category.__name__} ({where}:{lineno}): {' '.join(str(message).split())}",
                  file=sys.stderr)

    with warnings.catch_warnings():
        warnings.simplefilter("default")  # each distinct warning once
        warnings.showwarning = show
        yield
