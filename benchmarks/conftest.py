"""Shared fixtures of the pytest-benchmark suites (benchmarks/test_speed_*.py).

    python -m pytest benchmarks --benchmark-only

Clouds (the ``case`` fixture, one benchmark per cloud): the bundled Bunny
subsampled to every 6th point (5,992 points), the full Bunny (35,947) and,
when REGPIPE_DATA_DIR is set, the Dragon (437,645; skipped otherwise).  ICP
registers a copy of the cloud moved by 15 degrees / 2% of its diagonal onto it;
the index queries are that copy moved 0.2 degrees / 0.05% further, and their
hints the first copy's nearest neighbours (as in a later ICP iteration).  The
distance bound is 10% of the diagonal throughout, as in benchmarks/icp_dragon.py.

No measured round includes compilation (numba) or first-call costs: ``measure``
calls the function once before pytest-benchmark times it; ``measure_fresh``
gives every round (and one warm-up round) a fresh object from an untimed setup.
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import functools
import os
import shlex
from dataclasses import dataclass

import numpy as np
import pytest

import regpipe

MAX_DISTANCE_REL = 0.1  # the correspondence bound, as a fraction of the diagonal
THREADS = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def pytest_configure(config):
    """Time the benchmarks when this folder is collected.

    The repository's pytest settings (pyproject.toml) add ``--benchmark-disable`` so
    that the default test run never times anything; pytest-benchmark refuses
    ``--benchmark-only`` beside it.  This conftest is loaded only when benchmarks/
    is collected, and then timing is what was asked for, unless the command line
    (or PYTEST_ADDOPTS) itself says ``--benchmark-disable``.
    """
    if not config.pluginmanager.hasplugin("benchmark"):
        return
    asked = [*config.invocation_params.args, *shlex.split(os.environ.get("PYTEST_ADDOPTS", ""))]
    if "--benchmark-disable" not in asked:
        config.option.benchmark_enable = True


def pytest_benchmark_update_machine_info(config, machine_info):
    """Saved runs (--benchmark-autosave, --benchmark-json) also record the versions and threads behind the timings."""
    from importlib.metadata import PackageNotFoundError, version

    import numba

    versions = {}
    for name in ("regpipe", "numpy", "scipy", "numba", "open3d", "small_gicp"):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    # what is asked for, not what runs: this is also called before any kernel has run, to compare with saved runs
    machine_info["regpipe_benchmarks"] = {
        "versions": versions,
        "numba_threading_layer": numba.config.THREADING_LAYER,
        "numba_threads": numba.config.NUMBA_NUM_THREADS,
        "cores": THREADS,
    }


@dataclass(frozen=True)
class Case:
    name: str
    target: regpipe.PointCloud  # the cloud; indexes are built on it
    source: regpipe.PointCloud  # the target moved by 15 degrees / 2% of its diagonal
    later: np.ndarray  # the source moved 0.2 degrees / 0.05% further: the queries
    hint: np.ndarray  # the source's nearest target rows: the previous iteration's answers for ``later``
    max_distance: float

    @property
    def n(self) -> int:
        return len(self.target)


def motion(angle_deg: float, fraction: float, diagonal: float, seed: int) -> regpipe.RigidTransform:
    rng = np.random.default_rng(seed)
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    return regpipe.RigidTransform.from_rotvec(
        np.deg2rad(angle_deg) * axis / np.linalg.norm(axis), fraction * diagonal * direction / np.linalg.norm(direction)
    )


def load(name: str) -> regpipe.PointCloud:
    if name == "bunny-6k":
        bunny = regpipe.datasets.load("stanford-bunny")
        return bunny.select(np.arange(0, len(bunny), 6))
    if name == "bunny-36k":
        return regpipe.datasets.load("stanford-bunny")
    if not os.environ.get("REGPIPE_DATA_DIR"):
        pytest.skip("the Dragon needs REGPIPE_DATA_DIR (the Stanford data; see README.md, Data)")
    return regpipe.datasets.load("stanford-dragon")


@functools.cache
def make_case(name: str) -> Case:
    cloud = load(name)
    target = regpipe.PointCloud(cloud.points)  # points only: faces and normals play no part here
    source = target.transformed(motion(15.0, 0.02, target.diagonal, seed=1))
    later = motion(0.2, 0.0005, target.diagonal, seed=2).apply(source.points)
    max_distance = MAX_DISTANCE_REL * target.diagonal
    _, hint = regpipe.create("index", "kdtree").build(target.points).query(source.points, max_distance)
    return Case(name, target, source, later, hint, max_distance)


@pytest.fixture(scope="session", params=["bunny-6k", "bunny-36k", "dragon-438k"])
def case(request) -> Case:
    return make_case(request.param)


@functools.cache
def _built(name: str, spec: str):
    return regpipe.create("index", spec).build(make_case(name).target.points)


@pytest.fixture(scope="session")
def built_index():
    """``built_index(case, spec)``: a regpipe index built once on the case's target and kept for the session."""
    return lambda case, spec: _built(case.name, spec)


def bounded(indices: np.ndarray, squared: np.ndarray, max_distance: float):
    """A library's 1-NN answer in regpipe's terms: (distances, int64 rows), inf / -1 beyond ``max_distance``."""
    indices = np.asarray(indices).reshape(-1)
    # small_gicp's rows are uint64 with "none" as its maximum: the same bits as -1
    indices = indices.view(np.int64).copy() if indices.dtype == np.uint64 else indices.astype(np.int64)
    distances = np.sqrt(np.asarray(squared).reshape(-1))
    far = (indices < 0) | (distances > max_distance)
    distances[far], indices[far] = np.inf, -1
    return distances, indices


@pytest.fixture
def measure(benchmark):
    """``measure(fn, *args, **kwargs)``: one untimed call (compiles, warms caches), then pytest-benchmark's rounds."""

    def measure(fn, *args, **kwargs):
        fn(*args, **kwargs)
        return benchmark(fn, *args, **kwargs)

    return measure


@pytest.fixture
def measure_fresh(benchmark, request):
    """``measure_fresh(fn, make=None)``: times ``fn(make())`` (``fn()`` without ``make``), a fresh ``make()``
    (untimed) every round: for builds, which must not reuse an object built in an earlier round.

    One warm-up round first, then ``--benchmark-min-rounds`` rounds (default 5).
    """
    rounds = max(1, int(request.config.getoption("benchmark_min_rounds")))

    def measure_fresh(fn, make=None):
        setup = (lambda: ((), {})) if make is None else (lambda: ((make(),), {}))
        return benchmark.pedantic(fn, setup=setup, rounds=rounds, warmup_rounds=1)

    return measure_fresh


@pytest.fixture(scope="session")
def threads() -> int:
    """The cores this process may use, given to small_gicp (one thread unless told; the others use all cores)."""
    return THREADS


@pytest.fixture(scope="session")
def nn_answer():
    """``nn_answer(indices, squared_distances, max_distance)``: a library's answer as regpipe's query returns it."""
    return bounded


@pytest.fixture(scope="session")
def o3d():
    """Open3D, loaded as benchmarks/icp_dragon.py does (libusb-1.0 from libusb-package first); skipped if absent."""
    try:
        import ctypes

        import libusb_package

        ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
        import open3d
    except Exception as exc:  # not installed, or its native library does not load
        pytest.skip(f"Open3D cannot be imported: {type(exc).__name__}: {exc}")
    return open3d


@pytest.fixture(scope="session")
def sg():
    """small_gicp; skipped if absent."""
    try:
        import small_gicp
    except Exception as exc:
        pytest.skip(f"small_gicp cannot be imported: {type(exc).__name__}: {exc}")
    return small_gicp
