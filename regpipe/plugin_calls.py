"""Calling plugin code: whatever it raises or prints is the plugin's, named as such, and never ends the command.

Loading (imports, hooks, factories) and running (sampling, building an index, each query, registering) go through
the same rules:

- Any BaseException plugin code raises is the plugin's failure: a ``SystemExit(0)`` must not end the command
  looking like success, nor a ``GeneratorExit`` print a traceback.  The one exception let through is the user's
  Ctrl-C, told apart from a KeyboardInterrupt the plugin raised itself by a real SIGINT arriving meanwhile.
- What it prints goes to stderr: stdout may be ``--json`` output.
- An error it raises names it: ``registrar KissMatcher (regpipe-kiss-matcher): ...``; a regpipe error keeps its
  type (a plugin may rightly say the input is bad), anything else becomes a PluginError.

regpipe's own components are called directly: their errors are regpipe's to word, and a query in a loop pays nothing.
"""

from __future__ import annotations

import contextlib
import functools
import signal
import sys
import threading
from typing import Any

from regpipe.errors import DatasetError, InputError, PluginError, RegpipeError, SpecError, one_line

OWN_PACKAGE = "regpipe"


class SigintWatch:
    """Notes whether a real SIGINT (the user's Ctrl-C) arrives while plugin code runs.

    The handler in place is kept and called, so Ctrl-C still raises where it
    did; only the note is added.  Signals reach the main thread alone: in any
    other thread, or when SIGINT is ignored or left to the OS, nothing is
    installed and no KeyboardInterrupt can come from the user.
    """

    def __init__(self) -> None:
        self.received = False
        self._previous = None

    def __enter__(self) -> SigintWatch:
        if threading.current_thread() is threading.main_thread():
            previous = signal.getsignal(signal.SIGINT)
            if callable(previous):
                self._previous = previous
                signal.signal(signal.SIGINT, self._note)
        return self

    def _note(self, signum, frame) -> None:
        self.received = True
        self._previous(signum, frame)

    def __exit__(self, *exc_info) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def call_plugin(function, *args, **kwargs) -> tuple[Any, BaseException | None]:
    """``(function(...), None)``, or ``(None, exc)`` for anything plugin code raised but the user's Ctrl-C; its
    prints go to stderr."""
    with SigintWatch() as watch:
        try:
            with contextlib.redirect_stdout(sys.stderr):
                return function(*args, **kwargs), None
        except BaseException as exc:
            if watch.received and isinstance(exc, KeyboardInterrupt):
                raise
            return None, exc


def is_own(component: Any) -> bool:
    """Whether ``component`` is one of regpipe's own (its class defined in the regpipe package)."""
    module = type(component).__module__ or ""
    return module == OWN_PACKAGE or module.startswith(OWN_PACKAGE + ".")


@functools.lru_cache(maxsize=None)
def _distribution_of(package: str) -> str:
    from importlib import metadata

    found = metadata.packages_distributions().get(package)
    return found[0] if found else package


def described(component: Any) -> str:
    """``KissMatcher (regpipe-kiss-matcher)``: the class, and the distribution that provides it."""
    cls = type(component)
    package = (cls.__module__ or "?").partition(".")[0]
    where = "defined in __main__" if package == "__main__" else _distribution_of(package)
    return f"{cls.__name__} ({where})"


def label(role: str, component: Any) -> str:
    """``registrar KissMatcher (regpipe-kiss-matcher)``: the role, then :func:`described`."""
    return f"{role} {described(component)}"


def run_plugin(role: str, component: Any, function, *args, **kwargs) -> Any:
    """``function(*args, **kwargs)``, plugin code of ``component`` in ``role``, under this module's rules; the
    call as it is for regpipe's own components."""
    if is_own(component):
        return function(*args, **kwargs)
    value, exc = call_plugin(function, *args, **kwargs)
    if exc is None:
        return value
    name = label(role, component)
    if isinstance(exc, RegpipeError):  # its words, the same kind of error, under its name
        kind = next(k for k in (InputError, SpecError, DatasetError, PluginError, RegpipeError) if isinstance(exc, k))
        raise kind(f"{name}: {one_line(exc)}") from exc
    if isinstance(exc, Exception):
        raise PluginError(f"{name} raised {one_line(exc, with_type=True)}; this is a bug in its plugin") from exc
    raise PluginError(f"{name} raised {type(exc).__name__}({one_line(exc) if str(exc) else ''}): plugin code may "
                      "not end the process; this is a bug in its plugin") from None


class GuardedIndex:
    """A plugin's built index whose queries' failures are named as its own: a SystemExit, GeneratorExit or any
    exception from ``query``, ``query_knn`` or ``query_neighbourhoods`` becomes a PluginError naming it.  Lighter than :func:`run_plugin`
    (queries run in loops): a KeyboardInterrupt passes as the user's, and prints are left to the command's
    stdout guard."""

    def __init__(self, built: Any, index: Any) -> None:
        self.inner, self._index = built, index

    def _call(self, method: str, *args, **kwargs):
        try:
            return getattr(self.inner, method)(*args, **kwargs)
        except (KeyboardInterrupt, RegpipeError):
            raise
        except BaseException as exc:
            raise PluginError(f"{label('index', self._index)} raised {one_line(exc, with_type=True)} in {method}; "
                              "this is a bug in its plugin") from None

    def query(self, points, max_distance=None, hint=None):
        return self._call("query", points, max_distance, hint=hint)

    def __getattr__(self, name: str):  # query_knn where the built index has it, and anything else it offers
        value = getattr(self.inner, name)
        guarded = name in ("query_knn", "query_neighbourhoods") and callable(value)
        return functools.partial(self._call, name) if guarded else value
