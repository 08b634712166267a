"""Parallel runtimes that cannot starve one another: set before any of them loads.

Several thread pools load into one regpipe process: numba's (its ``omp`` layer on the system libgomp, or ``tbb``
or ``workqueue``), Open3D's TBB, and the libgomp copies bundled by kiss_matcher and small_gicp. After a parallel
region libgomp's threads spin (about 3 ms by default) before they sleep, on cores the next library's threads
need; on two cores, or beside another busy process, one library's spinning pool starves the next one's.
:func:`configure` gives them a passive wait policy: a thread with no work sleeps at once.

Each runtime reads these variables once, when it starts (libgomp when it is loaded, numba's pool at its first
parallel launch), so :func:`configure` must run before: ``import regpipe`` calls it (numba's pool starts later,
at its first parallel run), the ``regpipe`` command first thing, bench workers before they load plugins, the
scripts in benchmarks/ before their other imports. A variable already set
(by the user, or a parent process) is left as it is: an explicit setting wins. docs/benchmarks.md
("Libraries in one process") has the measurements behind the choice.

The standard library only: this module is imported before anything else.
"""

from __future__ import annotations

import os
import sys

__all__ = ["RUNTIME_VARIABLES", "SETTINGS", "RuntimeState", "configure", "in_effect", "loaded_runtimes", "state",
           "wait_variables"]

#: What :func:`configure` sets where unset: OMP_WAIT_POLICY for every OpenMP runtime (libgomp: spin count 0;
#: LLVM's and Intel's read it too), KMP_BLOCKTIME for LLVM/Intel OpenMP (ms a thread waits before it sleeps).
SETTINGS: dict[str, str] = {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}

#: The variables that decide how the parallel runtimes wait and how many threads they start, as recorded.
RUNTIME_VARIABLES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME", "OMP_NUM_THREADS", "NUMBA_NUM_THREADS",
                     "NUMBA_THREADING_LAYER")

# libraries whose presence in the process means an OpenMP or TBB runtime has started (read its settings already)
_RUNTIME_FILES = ("libgomp", "libiomp", "libomp.so", "libtbb", "omppool", "tbbpool")

#: The state of this process, set by the first :func:`configure`; None before.
_STATE: RuntimeState | None = None


class RuntimeState:
    """What :func:`configure` did: ``set`` (name -> value it set), ``kept`` (name -> the value found, left as it
    was), ``already_loaded`` (runtime libraries loaded before it ran, which may not see what it set)."""

    __slots__ = ("already_loaded", "kept", "set")

    def __init__(self, set: dict[str, str], kept: dict[str, str], already_loaded: tuple[str, ...]):
        self.set, self.kept, self.already_loaded = set, kept, already_loaded

    def __repr__(self) -> str:
        return f"RuntimeState(set={self.set!r}, kept={self.kept!r}, already_loaded={self.already_loaded!r})"

    def line(self) -> str:
        """One line for a log: what was set and what was kept."""
        parts = [f"set {', '.join(f'{k}={v}' for k, v in self.set.items())}" if self.set else "set nothing"]
        if self.kept:
            parts.append(f"kept {', '.join(f'{k}={v}' for k, v in self.kept.items())}")
        if self.already_loaded:
            parts.append(f"loaded before: {', '.join(self.already_loaded)}")
        return "parallel runtimes: " + "; ".join(parts)

    def to_dict(self) -> dict:
        return {"set": dict(self.set), "kept": dict(self.kept), "already_loaded": list(self.already_loaded)}


def configure(environ=None) -> RuntimeState:
    """Set :data:`SETTINGS` in ``environ`` (``os.environ``) where unset; what was set and kept.

    Safe to call again (later calls set nothing that an earlier one set, and report the first call's settings as
    ``set`` only for the call that set them). A user's ``OMP_WAIT_POLICY`` (e.g. ``ACTIVE``) is kept, and then
    KMP_BLOCKTIME too is left alone, so one explicit choice decides how every runtime waits.
    ``REGPIPE_KEEP_RUNTIMES=1`` sets nothing (to measure the libraries as they come, as
    benchmarks/interference.py's ``--no-passive`` does).
    """
    global _STATE
    target = os.environ if environ is None else environ
    done: dict[str, str] = {}
    kept = {name: target[name] for name in (*SETTINGS, "GOMP_SPINCOUNT") if name in target}
    keep = target.get("REGPIPE_KEEP_RUNTIMES", "") not in ("", "0")
    if not keep and "OMP_WAIT_POLICY" not in target:  # a user's wait policy decides for every runtime
        for name, value in SETTINGS.items():
            if name not in target:
                target[name] = done[name] = value
    state = RuntimeState(done, kept, loaded_runtimes())
    if environ is None and _STATE is None:
        _STATE = state
    return state


def wait_variables(environ=None) -> dict[str, str]:
    """The wait-policy variables set in ``environ`` (``os.environ``) now: what a worker process should be given."""
    source = os.environ if environ is None else environ
    return {name: source[name] for name in (*SETTINGS, "GOMP_SPINCOUNT") if name in source}


def state() -> RuntimeState | None:
    """What the first :func:`configure` of this process did (None: never called)."""
    return _STATE


def loaded_runtimes() -> tuple[str, ...]:
    """File names of the OpenMP / TBB runtimes (and numba's pools) loaded in this process now (Linux; () elsewhere)."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            paths = {line.split()[-1] for line in maps if "/" in line}
    except OSError:
        return ()
    return tuple(sorted({os.path.basename(p) for p in paths if any(f in os.path.basename(p) for f in _RUNTIME_FILES)}))


def in_effect(environ=None) -> dict:
    """The runtime variables of ``environ`` (``os.environ``; None: unset), numba's thread count and the threading
    layer it runs on (None until this process has launched a parallel region), and what :func:`configure` set."""
    source = os.environ if environ is None else environ
    values: dict = {name: source.get(name) for name in RUNTIME_VARIABLES}
    numba = sys.modules.get("numba")  # never imported here: only read where regpipe already has it
    if numba is not None:
        values["numba_num_threads"] = getattr(getattr(numba, "config", None), "NUMBA_NUM_THREADS", None)
    parallel = sys.modules.get("numba.np.ufunc.parallel")
    layer = None
    if parallel is not None and getattr(parallel, "_is_initialized", False):
        try:
            layer = parallel.threading_layer()
        except ValueError:
            layer = None
    values["numba_threading_layer"] = layer
    values["set_by_regpipe"] = sorted(_STATE.set) if _STATE is not None else []
    return values
