"""The ``regpipe`` command line: :func:`main`, which runs one command and turns what goes wrong into an exit status.

One module per concern: the arguments (:mod:`regpipe.cli.parser`), the cloud arguments (``clouds``), everything
printed through rich (``tables``), and the commands: ``run`` (one pipeline and its verdict), ``sample``,
``listing`` (``plugins``, ``datasets``) and ``bench`` (``bench``, ``report``: the only ones that import
regpipe.bench).

Exit statuses: 0 done; 1 ``run --fail-on-miss`` missed, or an internal error (a bug: rerun with ``--debug``);
2 the user's error (usage, input, a file that cannot be used, out of memory), said in one line;
130 interrupted (Ctrl-C); 143 terminated (SIGTERM, raised as an interrupt so that cleanups run).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading

from regpipe import runtime
from regpipe.cli import guards
from regpipe.cli.parser import UsageError, build_parser
from regpipe.errors import RegpipeError, one_line

__all__ = ["COMMANDS", "Terminated", "UsageError", "console", "main"]

#: Each command's module and function, imported when the command runs: `regpipe --help` imports none of them.
COMMANDS = {
    "plugins": ("listing", "cmd_plugins"), "datasets": ("listing", "cmd_datasets"), "sample": ("sample", "cmd_sample"),
    "run": ("run", "cmd_run"), "bench": ("bench", "cmd_bench"), "report": ("bench", "cmd_report"),
}


def command(name: str):
    """The function that runs command ``name``."""
    import importlib

    module, function = COMMANDS[name]
    return getattr(importlib.import_module(f"regpipe.cli.{module}"), function)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that cleanups run (workers stopped, the run logged) as for Ctrl-C."""


def _terminate(signum, frame):
    raise Terminated


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit status."""
    runtime.configure()  # first: before any plugin or numba pool starts an OpenMP runtime (regpipe.runtime)
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        # --json: stdout is the document alone, whatever plugin code prints (regpipe.cli.guards)
        with guards.json_stdout() if "--json" in argv else contextlib.nullcontext(), guards.debug_warnings(debug):
            return _main(argv, debug)
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, previous)


def console() -> int:
    """The ``regpipe`` command: :func:`main`, then an exit that no thread left running by plugin code can hold up."""
    status = main()
    left = guards.leftover_threads()
    if left:
        names = ", ".join(repr(t.name) for t in left[:3]) + (", ..." if len(left) > 3 else "")
        print(f"regpipe: note: {len(left)} thread(s) left running by plugin code ({names}); exiting without "
              "waiting for them", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def _main(argv: list[str], debug: bool) -> int:
    try:
        args = build_parser().parse_args(argv)
        return command(args.command)(args)
    except RegpipeError as exc:
        if debug:
            raise
        print(f"regpipe: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except Terminated:
        print("regpipe: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("regpipe: interrupted", file=sys.stderr)
        return 130
    except MemoryError:  # sizes come from the user's data and parameters
        if debug:
            raise
        print("regpipe: error: out of memory: use a smaller input or smaller sizes (n, ratio, trials)", file=sys.stderr)
        return 2
    except OSError as exc:  # a file or folder the user named cannot be used: their fix, not a bug
        if debug:
            raise
        if exc.filename is None:
            return _internal_error(exc)
        print(f"regpipe: error: {exc.filename}: {exc.strerror or one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:
        if debug:
            if getattr(exc, "trace", None):  # where a child process raised it (regpipe.cli.child.ChildBug)
                print(exc.trace, file=sys.stderr, end="")
            raise
        return _internal_error(exc)


def _internal_error(exc: BaseException) -> int:
    kind = getattr(exc, "kind", type(exc).__name__)
    print(f"regpipe: internal error: {kind}: {one_line(exc)} "
          "(rerun with --debug for the traceback)", file=sys.stderr)
    return 1
