"""``regpipe run``'s pipeline in a child process: a crash in native code, or a run past ``--time-limit``, ends the
child, and the command says so in one line.

The run goes to a child when a part of the pipeline is a plugin's (an adapter wraps native code that can
segfault or abort: KISS-Matcher does on some data) or when ``--time-limit`` is given; regpipe's own parts run in
the command's process.  The child is spawned (not forked: the parent's thread pools stay sane), gets the pipeline
and the clouds pickled, warms up and runs, and sends back the RunReport.  Its stdout is its stderr, so nothing it
prints reaches ``--json``'s document.  Ctrl-C and SIGTERM reach the parent, which stops the child and exits as
usual (130, 143).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
import traceback
from typing import Any

import attrs

from regpipe.errors import PluginError, RegpipeError
from regpipe.kit import warmup
from regpipe.plugin_calls import described, is_own


class RunTimeout(RegpipeError):
    """The run took longer than ``--time-limit``."""


def plugin_parts(pipeline) -> list[tuple[str, Any]]:
    """The (role, component) parts of ``pipeline`` that are not regpipe's own."""
    parts = [("sampler", pipeline.sampler), ("target sampler", pipeline.target_sampler), ("index", pipeline.index),
             ("coarse stage", pipeline.coarse), ("registrar", pipeline.registrar)]
    return [(role, part) for role, part in parts if part is not None and not is_own(part)]


def picklable(pipeline) -> str | None:
    """None when ``pipeline`` can be sent to a child process, else why not (a part holding a lambda, a handle)."""
    import pickle

    try:
        pickle.dumps(pipeline)
    except Exception as exc:  # noqa: BLE001 - any failure to pickle is the answer
        return f"{type(exc).__name__}: {exc}"
    return None


def run_in_child(pipeline, source, target, *, initial, ground_truth, seed, label: str, on_compiling, on_warmed,
                 time_limit_s: float | None, debug: bool = False):
    """``(pipeline.run(...), the warm-up's Watch)``, run in a spawned child; a crash of the child, or a run past
    ``time_limit_s``, is a RegpipeError naming the plugin parts."""
    context = multiprocessing.get_context("spawn")
    receive, send = context.Pipe(duplex=False)
    process = context.Process(target=_child, daemon=True, args=(
        send, pipeline, source, target, initial, ground_truth, seed, label, on_compiling, on_warmed, debug))
    started = time.perf_counter()
    process.start()
    send.close()
    try:
        while True:  # a short poll, so that Ctrl-C and SIGTERM are handled at once
            if receive.poll(0.1):
                try:
                    message = receive.recv()
                except EOFError:  # the child died before it could answer
                    process.join()
                    raise PluginError(_crash_line(pipeline, process.exitcode)) from None
                break
            if not process.is_alive() and not receive.poll():
                raise PluginError(_crash_line(pipeline, process.exitcode))
            if time_limit_s is not None and time.perf_counter() - started > time_limit_s:
                raise RunTimeout(f"the run took longer than --time-limit {time_limit_s:g} s and was stopped "
                                 "(warm-up and compiling included)")
    finally:
        if process.is_alive():
            process.kill()
        process.join()
        receive.close()
    kind, *rest = message
    if kind == "ok":
        return rest[0], rest[1]
    if kind == "error":  # a RegpipeError, as raised in the child
        raise rest[0]
    name, text, trace = rest
    raise ChildBug(name, text, trace)


class ChildBug(Exception):
    """An exception the child did not expect (a bug in regpipe or a plugin): ``kind`` its type's name, ``trace``
    its traceback there."""

    def __init__(self, kind: str, text: str, trace: str):
        super().__init__(text)
        self.kind, self.trace = kind, trace


def _crash_line(pipeline, exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        how = f"crashed ({signal.Signals(-exitcode).name})"
    else:
        how = f"ended without an answer (exit status {exitcode})"
    parts = plugin_parts(pipeline)
    if len(parts) == 1:
        role, part = parts[0]
        return f"{role} {described(part)} {how}: its native code failed on this input or these parameters"
    if parts:
        names = ", ".join(f"{role} {described(part)}" for role, part in parts)
        return f"the run {how} in one of the plugins' parts: {names}"
    return f"the run {how}"


def _end_with_parent() -> None:
    """Linux: this process gets SIGKILL when its parent dies (a `kill -9` of the command leaves no run behind)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _child(send, pipeline, source, target, initial, ground_truth, seed, label, on_compiling, on_warmed,
           debug) -> None:
    from regpipe import runtime
    from regpipe.cli.guards import debug_warnings

    runtime.configure()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops this process
    _end_with_parent()
    os.dup2(2, 1)  # what the run prints goes to stderr, never into --json's stdout
    try:
        with debug_warnings(debug), warmup.watch(on_compiling, label=label, on_warmed=on_warmed) as watched:
            report = pipeline.run(source, target, initial=initial, ground_truth=ground_truth, seed=seed)
        message = ("ok", report, attrs.evolve(watched, on_compiling=None, on_warmed=None))
    except RegpipeError as exc:
        message = ("error", exc)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which decides
        message = ("bug", type(exc).__name__, str(exc), traceback.format_exc())
    try:
        send.send(message)
    except Exception as exc:  # noqa: BLE001 - an answer that does not pickle is a bug, said as one
        send.send(("bug", type(exc).__name__, f"cannot send the run's answer: {exc}", traceback.format_exc()))
