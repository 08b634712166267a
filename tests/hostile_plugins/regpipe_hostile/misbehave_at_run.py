"""Components that misbehave while a pipeline runs (after loading and building went well).

Each is provoked through ``regpipe run`` and ``Pipeline.run``: the run must end in one line naming the plugin
(exit status 2), or in the right result with the plugin's noise kept off ``--json``'s stdout.
"""

import os
import sys
import threading
import time
import warnings

import numpy as np

import regpipe
from regpipe import RegistrationResult, RigidTransform
from regpipe.kit.kdtree import KDTreeIndex


class _Registrar:
    uses_index = False

    def register(self, source, target, initial, index):
        self.act()
        return RegistrationResult(RigidTransform.identity(), True, 1, 1.0, 0.0, "relative-change")


class ExitZero(_Registrar):
    def act(self):
        sys.exit(0)


class ExitThree(_Registrar):
    def act(self):
        raise SystemExit(3)


class GeneratorExits(_Registrar):
    def act(self):
        raise GeneratorExit


class Interrupts(_Registrar):
    """Raises KeyboardInterrupt with no Ctrl-C from anyone."""

    def act(self):
        raise KeyboardInterrupt


class Prints(_Registrar):
    """Writes to stdout both ways: Python's print and the file descriptor."""

    def act(self):
        print("hello from the plugin's print")
        os.write(1, b"hello from the plugin's fd 1\n")


class LeavesAThread(_Registrar):
    """Starts a thread that would keep the process alive for an hour."""

    def act(self):
        threading.Thread(target=time.sleep, args=(3600,), name="plugin-sleeper").start()


class SamplerLeavingAThread:
    """A sampler that starts a thread that would keep the process alive for an hour, and returns the cloud."""

    def sample(self, cloud, rng):
        threading.Thread(target=time.sleep, args=(3600,), name="sampler-sleeper").start()
        return cloud


class NanMatrix(_Registrar):
    """Builds a RigidTransform from a NaN matrix: regpipe's InputError, raised inside the plugin."""

    def act(self):
        RigidTransform(np.full((4, 4), np.nan))


class Divides(_Registrar):
    def act(self):
        return 1 / 0


class Warns(_Registrar):
    """Warns as third-party libraries do (numba on an old TBB, matplotlib on odd data)."""

    def act(self):
        warnings.warn("a library's warning, on two\nlines", UserWarning)


class Unpicklable(_Registrar):
    """Holds a lambda: it cannot be sent to another process."""

    def __init__(self):
        self.act = lambda: None


class Segfaults(_Registrar):
    """Native code that dereferences a null pointer, as a crashing adapter's library would."""

    def act(self):
        import ctypes

        ctypes.string_at(0)


class Aborts(_Registrar):
    """Native code that fails an assertion (KISS-Matcher's "noise_bound != 0" did this)."""

    def act(self):
        os.abort()


class _Unbounded:
    """A k-d tree that answers with the nearest point however far: it ignores max_distance."""

    def __init__(self, built):
        self.built = built

    def query(self, points, max_distance=None, hint=None):
        return self.built.query(points, None, hint=hint)

    def query_knn(self, points, k, max_distance=None):
        return self.built.query_knn(points, k, max_distance)


class UnboundedIndex:
    def build(self, points):
        return _Unbounded(KDTreeIndex().build(points))


class _BrokenNeighbourhoods:
    """A k-d tree whose optional neighbourhood search (what the surface registrars' normals ask for) divides by 0."""

    def __init__(self, built):
        self.built = built

    def query(self, points, max_distance=None, hint=None):
        return self.built.query(points, max_distance, hint=hint)

    def query_knn(self, points, k, max_distance=None):
        return self.built.query_knn(points, k, max_distance)

    def query_neighbourhoods(self, points, k, radius, least):
        return 1 / 0


class BrokenNeighbourhoodsIndex:
    def build(self, points):
        return _BrokenNeighbourhoods(KDTreeIndex().build(points))


REGISTRARS = {"run-exit0": ExitZero, "run-exit3": ExitThree, "run-generator-exit": GeneratorExits,
              "run-interrupt": Interrupts, "run-prints": Prints, "run-thread": LeavesAThread,
              "run-nan-matrix": NanMatrix, "run-divides": Divides, "run-warns": Warns,
              "run-segfault": Segfaults, "run-abort": Aborts, "run-unpicklable": Unpicklable}


@regpipe.hookimpl
def regpipe_components():
    return ([regpipe.Component("registrar", name, cls) for name, cls in REGISTRARS.items()]
            + [regpipe.Component("index", "run-unbounded", UnboundedIndex),
               regpipe.Component("index", "run-broken-neighbourhoods", BrokenNeighbourhoodsIndex),
               regpipe.Component("sampler", "run-thread-sampler", SamplerLeavingAThread)])
