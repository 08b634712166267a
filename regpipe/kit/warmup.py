"""Warm-up: pay for compilation before a timed stage, never inside one.

Most of regpipe's kernels are compiled by numba on their first call in a
process (or loaded from its on-disk cache, which also takes time); the ones
built from Cython when regpipe is installed (warm-kdtree's) need neither.  A component whose
first call is slower than the rest defines an optional method::

    def warm_up(self) -> None:
        '''Run once on tiny inputs, exercising every kernel a real call would.'''

:func:`warm_up` calls it once per process for each component (by type and
parameters), and returns the seconds it took, so the pipeline and the bench
report compilation beside the stage times instead of inside them.  The tiny
clouds below are what the built-ins warm up on: they have the same array types
and flags as the pipeline's data (read-only float64 points, int64 faces), so
what is compiled for them is what a real run calls.

Whether a warm-up compiled or loaded its kernels from numba's on-disk cache is
told by numba itself: :func:`watch` counts numba's ``numba:compile`` events
(its documented event API), which numba fires in ``Dispatcher.compile`` only
after its cache had no entry for the signature, around the real compilation; a
load from the cache fires none.  So a watched warm-up with no such event
compiled nothing (it loaded from the cache, or was warm already).  The seconds
of the last warm-up that compiled are kept beside numba's cache
(:data:`TIMES_FILE`), so the line that says it is compiling can say how long
it took here last time.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path

import attrs
import numpy as np
from numba.core import event  # numba's event API: "numba:compile" is fired around real compilations only

from regpipe.cloud import PointCloud
from regpipe.files import atomic_write
from regpipe.kit.kdtree import KDTreeIndex

_warm: set[tuple[type, str]] = set()  # see _key
_lock = threading.Lock()  # Dask runs tasks in threads; warm each component once

#: What a first compile takes when none was measured here: the default pipeline (warm-kdtree, icp-plane) on two
#: cores with an empty NUMBA_CACHE_DIR, 2.3 s measured (benchmarks/first_run.py; warm-kdtree compiles nothing).
TYPICAL_COMPILE_S = 3.0
#: Beside numba's cache: the seconds of the last warm-up that compiled, by what was warmed (see watch's label).
TIMES_FILE = "regpipe-compile-times.json"
_KEPT_TIMES = 64  # labels remembered, the latest


def warm_up(*components: object) -> float:
    """Warm each component up (once per process); the seconds spent, 0.0 when all were warm."""
    start = time.perf_counter()
    warmed = False
    for component in components:
        method = getattr(component, "warm_up", None)
        if not callable(method):
            continue
        key = _key(component)
        with _lock:
            if key in _warm:
                continue
            _watched(method)
            _warm.add(key)
            warmed = True
    if warmed:
        for watched in list(_watches):
            if watched.on_warmed is not None:
                watched.on_warmed(watched)
    return time.perf_counter() - start


@attrs.define(eq=False)
class Watch:
    """What the warm-ups inside :func:`watch` did: components warmed up, their seconds, numba's compilations."""

    label: str | None = None
    on_compiling: Callable[[float, bool], None] | None = None
    on_warmed: Callable[[Watch], None] | None = None
    warmed: int = 0  # components warmed up (not warm before)
    seconds: float = 0.0  # the seconds their warm-ups took
    compiled: int = 0  # numba compilations in them (cache misses); 0: all loaded from the cache
    announced: bool = False  # on_compiling was called

    def estimate(self) -> tuple[float, bool]:
        """Seconds a compile of what is warmed here should take, and whether that was measured on this machine
        (else it is TYPICAL_COMPILE_S)."""
        seconds = None if self.label is None else measured_compile_s(self.label)
        return (TYPICAL_COMPILE_S, False) if seconds is None else (seconds, True)


_watches: list[Watch] = []


@contextlib.contextmanager
def watch(on_compiling: Callable[[float, bool], None] | None = None, *, label: str | None = None,
          on_warmed: Callable[[Watch], None] | None = None) -> Iterator[Watch]:
    """Watch the warm-ups run inside: the :class:`Watch` counts what they warmed and compiled.

    ``on_compiling(estimate_s, measured)`` is called once, when numba starts compiling the first kernel (not
    when everything loads from the cache), with :meth:`Watch.estimate`; ``on_warmed(watch)`` after each
    :func:`warm_up` call that warmed something.  ``label`` names what is warmed (a pipeline, a sweep's
    pipelines): when the warm-ups compiled, their seconds are kept under it beside numba's cache, for the next
    estimate of that label.
    """
    watched = Watch(label, on_compiling, on_warmed)
    _watches.append(watched)
    try:
        yield watched
    finally:
        _watches.remove(watched)
    if watched.compiled and label is not None:
        remember_compile_s(label, watched.seconds)


def compiling_line(estimate_s: float, measured: bool) -> str:
    """The line that says kernels are being compiled, and about how long that takes."""
    about = (f"about {estimate_s:.0f} s, as measured here last time" if measured
             else f"about {estimate_s:.0f} s on two cores for the default pipeline")
    return f"compiling regpipe's kernels once for this machine ({about}; later runs load them from the cache)"


def warmed_line(seconds: float, compiled: int) -> str:
    """The line after a warm-up: compiled, or loaded from the cache (no numba compilation at all)."""
    if compiled:
        return f"kernels compiled in {seconds:.1f} s (cached for later runs)"
    return f"kernels loaded from cache in {seconds:.1f} s"


def _watched(method: Callable[[], object]) -> None:
    """Run one component's warm-up; with watches open, time it and count numba's compilations in it."""
    if not _watches:
        method()
        return
    counter = _Compilations()
    start = time.perf_counter()
    try:
        with event.install_listener("numba:compile", counter):
            method()
    finally:
        spent = time.perf_counter() - start
        for watched in list(_watches):
            watched.seconds += spent
            watched.compiled += counter.count
    for watched in list(_watches):
        watched.warmed += 1


def _announce() -> None:
    for watched in list(_watches):
        if not watched.announced:
            watched.announced = True
            if watched.on_compiling is not None:
                watched.on_compiling(*watched.estimate())


class _Compilations(event.Listener):
    """Counts the compilations numba starts on this thread (another thread's are not this warm-up's)."""

    def __init__(self):
        self.thread, self.count = threading.get_ident(), 0

    def on_start(self, started) -> None:
        if threading.get_ident() == self.thread:
            self.count += 1
            if self.count == 1:
                _announce()

    def on_end(self, ended) -> None:
        pass


def _times_path() -> Path | None:
    """TIMES_FILE beside numba's cache: in NUMBA_CACHE_DIR when set, else in the __pycache__ folder beside the kit's
    sources, where numba caches them by default; None when that folder cannot be written (nor can numba's cache)."""
    import numba

    folder = numba.config.CACHE_DIR
    if folder:
        return Path(folder) / TIMES_FILE
    here = Path(__file__).parent / "__pycache__"
    return here / TIMES_FILE if os.access(here, os.W_OK) else None


def _times() -> dict[str, float]:
    path = _times_path()
    try:
        data = json.loads(path.read_text(encoding="utf-8")) if path is not None else {}
    except (OSError, ValueError):  # none yet, or unreadable: no measurement
        return {}
    if not isinstance(data, dict):
        return {}
    return {k: float(v) for k, v in data.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
            and 0 < v < float("inf")}


def _digest(label: str) -> str:
    return hashlib.sha256(label.encode("utf-8")).hexdigest()[:16]


def measured_compile_s(label: str) -> float | None:
    """The seconds the last warm-up of ``label`` that compiled took on this machine; None when none is kept."""
    return _times().get(_digest(label))


def remember_compile_s(label: str, seconds: float) -> None:
    """Keep ``seconds`` as ``label``'s compile time beside numba's cache (nothing when it cannot be written)."""
    path = _times_path()
    if path is None:
        return
    times = _times()
    times.pop(_digest(label), None)
    times[_digest(label)] = round(seconds, 3)
    kept = dict(list(times.items())[-_KEPT_TIMES:])
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path, "w", encoding="utf-8") as stream:
            json.dump(kept, stream)
    except OSError:  # a read-only cache folder: the next estimate is the typical one
        pass


def _key(component: object) -> tuple[type, str]:
    """Type and parameters (their repr, as attrs writes it: they may choose other kernels).

    A class without a repr of its own would give each instance a new key
    (the default repr holds the address), so it is warmed once per type.
    """
    kind = type(component)
    return kind, ("" if kind.__repr__ is object.__repr__ else repr(component))


@cache
def tiny_cloud(points: int = 400) -> PointCloud:
    """A small, seeded cloud on a bumpy sphere: a surface, like real data (not flat, no duplicates)."""
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(points, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radius = 1.0 + 0.1 * np.sin(3 * directions[:, 0]) * np.cos(2 * directions[:, 1])
    return PointCloud(directions * radius[:, None])


@cache
def tiny_mesh(subdivisions: int = 2) -> PointCloud:
    """A small triangle mesh (a subdivided octahedron, pushed onto the bumpy sphere), with faces."""
    vertices = [np.array(v, float) for v in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))]
    faces = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    for _ in range(subdivisions):
        midpoint: dict[tuple[int, int], int] = {}

        def middle(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in midpoint:
                midpoint[key] = len(vertices)
                vertices.append((vertices[a] + vertices[b]) / 2)
            return midpoint[key]

        faces = [f for a, b, c in faces
                 for ab, bc, ca in [(middle(a, b), middle(b, c), middle(c, a))]
                 for f in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
    points = np.array(vertices)
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    radius = 1.0 + 0.1 * np.sin(3 * points[:, 0]) * np.cos(2 * points[:, 1])
    return PointCloud(points * radius[:, None], faces=np.array(faces, dtype=np.int64))


def moved(cloud: PointCloud, degrees: float = 5.0, shift: float = 0.02) -> np.ndarray:
    """The cloud's points turned about z and shifted: writable queries, as an ICP iteration makes them."""
    angle = np.deg2rad(degrees)
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return cloud.points @ rotation.T + shift


def reference_index(points: np.ndarray):
    """A built index that needs no warm-up (the kit's scipy kd-tree), for warming registrars up on their own."""
    return KDTreeIndex().build(points)


def exercise_index(index) -> None:
    """Build ``index`` on the tiny cloud and query it as ICP and normals estimation do.

    Unbounded without a hint first, then bounded with the first answers as the
    hint: the calls an ICP run makes, with the same array types.  Then, when
    the built index has ``query_knn``, the 20 nearest neighbours of the
    target's own (read-only) points, as normals estimation asks, and a bounded
    k-NN query of moved points.
    """
    cloud = tiny_cloud()
    built = index.build(cloud.points)
    _, hint = built.query(moved(cloud))
    built.query(moved(cloud, 6.0), 0.5, hint=hint)
    query_knn = getattr(built, "query_knn", None)
    if query_knn is not None:
        query_knn(cloud.points, 20)
        query_knn(moved(cloud), 20, 0.5)
