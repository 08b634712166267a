"""Helpers for testing regpipe plugins: run the CLI as users do, load one plugin alone, break its library on purpose.

Plugin test suites import these instead of writing them again::

    from regpipe.testing import only_plugin, run_cli, listing

    rows = listing(run_cli("plugins", "--json", env=only_plugin("my-plugin")))

``cli`` and ``run_all`` run several commands side by side, for suites whose
commands spend most of their time importing a large library.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from regpipe.cloud import PointCloud
from regpipe.registry import Registry
from regpipe.result import RegistrationResult
from regpipe.transform import RigidTransform

Command = tuple[list[str], dict[str, str]]


def cli(*args: str, env: dict[str, str] | None = None) -> Command:
    """The command line of ``regpipe ARGS`` and the environment (this one plus ``env``) to run it in."""
    return [sys.executable, "-m", "regpipe", *args], {**os.environ, **(env or {})}


def run_cli(*args: str, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``regpipe ARGS`` in a subprocess and wait for it; never raises on its exit status."""
    command, full_env = cli(*args, env=env)
    return subprocess.run(command, capture_output=True, text=True, env=full_env, timeout=timeout)


def run_all(commands: dict[str, Command], timeout: float = 300) -> dict[str, subprocess.CompletedProcess]:
    """Run CLI commands side by side (most of their time goes to imports); name -> CompletedProcess."""
    started = {
        name: subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, (args, env) in commands.items()
    }
    done = {}
    for name, process in started.items():
        out, err = process.communicate(timeout=timeout)
        done[name] = subprocess.CompletedProcess(process.args, process.returncode, out, err)
    return done


def only_plugin(name: str) -> dict[str, str]:
    """Environment that loads no plugin but the one with entry-point name ``name`` (and regpipe's builtins)."""
    return {"REGPIPE_DISABLE_PLUGIN_AUTOLOAD": "1", "REGPIPE_PLUGINS": name}


def shadowing(folder: Path, module: str, error: str) -> dict[str, str]:
    """Environment whose PYTHONPATH puts a package ``module`` that raises ``error`` ahead of the real one.

    ``error`` is Python source for an exception, e.g. ``'ImportError("built for another Python")'``.
    """
    package = Path(folder) / module
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(f"raise {error}\n")
    return {"PYTHONPATH": os.pathsep.join(p for p in (str(folder), os.environ.get("PYTHONPATH")) if p)}


def installed_components() -> set[tuple[str, str]]:
    """(kind, name) of every component the installed plugins provide, loaded in this process."""
    registry = Registry()
    registry.load_entry_points(autoload=True)
    return {(p.component.kind, p.component.name) for p in registry.provided()}


def listing(done: subprocess.CompletedProcess) -> list[dict]:
    """The rows of a finished ``regpipe plugins --json``."""
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def rotated(angle_deg: float, translation_fraction: float, diagonal: float) -> RigidTransform:
    """A fixed rigid motion: ``angle_deg`` about a tilted axis and ``translation_fraction`` of ``diagonal``."""
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    direction = np.array([0.3, 0.4, -0.5]) / np.linalg.norm([0.3, 0.4, -0.5])
    return RigidTransform.from_rotvec(np.deg2rad(angle_deg) * axis, translation_fraction * diagonal * direction)


def moved_bunny_files(folder: Path, angle_deg: float = 15.0, translation_fraction: float = 0.02):
    """The bundled Bunny moved by :func:`rotated`, for the CLI: (truth, FOLDER/target.npy, FOLDER/truth.txt)."""
    from regpipe import datasets

    bunny = datasets.load("stanford-bunny")
    truth = rotated(angle_deg, translation_fraction, bunny.diagonal)
    folder = Path(folder)
    np.save(folder / "target.npy", bunny.transformed(truth).points)
    truth.save(folder / "truth.txt")
    return truth, folder / "target.npy", folder / "truth.txt"


def angle_to(truth: RigidTransform, result: RegistrationResult) -> float:
    """Rotation error of ``result`` against ``truth``, in degrees."""
    return (result.transform @ truth.inverse()).angle_deg


# conformance checks: does a component keep its role's contract? -------------------------------------------
def _bunny_subset(step: int = 7):
    from regpipe import datasets

    bunny = datasets.load("stanford-bunny")
    return bunny.select(np.arange(0, len(bunny), step))


def check_index(spec: str, registry: Registry | None = None) -> None:
    """Assert that the index ``spec`` keeps the NeighborIndex contract, against scipy's cKDTree.

    Exact answers on random clouds with duplicate points, with and without a
    distance bound, with good, wrong and missing hints; (inf, -1) for misses;
    float64 distances and int64 rows; an InputError for bad input.
    """
    from scipy.spatial import cKDTree

    from regpipe.builtins.icp import takes_hint
    from regpipe.errors import InputError
    from regpipe.registry import default_registry

    registry = registry or default_registry()
    rng = np.random.default_rng(7)
    targets = rng.normal(size=(2000, 3))
    targets[1000:1200] = targets[:200]  # duplicates: ties allowed, distances must still agree
    queries = np.vstack([rng.normal(size=(600, 3)) * 1.5, targets[:50]])
    reference = cKDTree(targets)
    index = registry.create("index", spec).build(targets)
    hints = {"none": None, "wrong": rng.integers(-1, len(targets), len(queries)).astype(np.int64)}
    hinted = takes_hint(index)  # the same test icp applies before passing hints
    for bound in (None, 0.15):
        expected, _ = reference.query(queries, distance_upper_bound=np.inf if bound is None else bound)
        for name, hint in hints.items():
            if hint is not None and not hinted:
                continue
            distances, indices = index.query(queries, bound, hint=hint) if hinted else index.query(queries, bound)
            distances, indices = np.asarray(distances), np.asarray(indices)
            assert distances.dtype == np.float64 and indices.dtype == np.int64, (
                f"{spec}: query must return float64 distances and int64 rows, got {distances.dtype}, {indices.dtype}")
            assert distances.shape == indices.shape == (len(queries),), f"{spec}: answers of the wrong shape"
            hit = np.isfinite(expected)
            assert np.array_equal(np.isfinite(distances), hit), f"{spec}: misses differ from the reference ({name} hint)"
            assert (indices[~hit] == -1).all(), f"{spec}: a miss must have row -1"
            np.testing.assert_allclose(distances[hit], expected[hit], rtol=1e-9, atol=1e-12,
                                       err_msg=f"{spec}: distances differ from cKDTree ({name} hint, bound {bound})")
            actual = np.linalg.norm(targets[indices[hit]] - queries[hit], axis=1)
            np.testing.assert_allclose(actual, expected[hit], rtol=1e-9, atol=1e-12,
                                       err_msg=f"{spec}: returned rows are not at the returned distances")
        if hinted:  # the answers themselves as hints
            _, good = reference.query(queries)
            distances, _ = index.query(queries, bound, hint=good.astype(np.int64))
            np.testing.assert_allclose(np.where(np.isfinite(expected), distances, 0.0),
                                       np.where(np.isfinite(expected), expected, 0.0), rtol=1e-9, atol=1e-12)
    for bad in (np.zeros((4, 2)), np.full((4, 3), np.nan)):
        try:
            registry.create("index", spec).build(bad)
        except InputError:
            continue
        raise AssertionError(f"{spec}: build on {bad.shape} points with {bad.flat[0]} did not raise InputError")


def check_sampler(spec: str, registry: Registry | None = None, cloud=None) -> None:
    """Assert that the sampler ``spec`` keeps the Sampler contract on ``cloud`` (default: a Bunny subset).

    A new finite PointCloud inside the input's bounding box, the input untouched,
    and the same output from the same generator state.
    """
    from regpipe.registry import default_registry

    registry = registry or default_registry()
    cloud = _bunny_subset() if cloud is None else cloud
    before = cloud.points.copy()
    sampler = registry.create("sampler", spec)
    first = sampler.sample(cloud, np.random.default_rng(3))
    again = sampler.sample(cloud, np.random.default_rng(3))
    assert isinstance(first, PointCloud), f"{spec}: sample returned {type(first).__name__}, not a PointCloud"
    assert len(first) >= 1, f"{spec}: sample returned an empty cloud"
    assert np.array_equal(cloud.points, before), f"{spec}: sample modified its input"
    slack = 1e-9 * cloud.diagonal
    low, high = cloud.points.min(axis=0) - slack, cloud.points.max(axis=0) + slack
    assert ((first.points >= low) & (first.points <= high)).all(), f"{spec}: points outside the input's bounding box"
    assert np.array_equal(first.points, again.points), f"{spec}: the same generator state gave different output"


def check_registrar(spec: str, registry: Registry | None = None, *, max_rotation_error_deg: float = 0.5) -> None:
    """Assert that the registrar ``spec`` keeps the Registrar contract.

    Recovers a 10 degree motion of a Bunny subset from its exact copy to within
    ``max_rotation_error_deg``; returns a RegistrationResult with a rigid transform,
    a fitness in [0, 1] and a stop reason; on degenerate clouds (all points equal,
    all on a line) it stops with a finite transform or raises InputError, never
    anything else.
    """
    from regpipe.errors import InputError
    from regpipe.registry import default_registry

    registry = registry or default_registry()
    cloud = _bunny_subset()
    truth = rotated(10.0, 0.02, cloud.diagonal)
    target = cloud.transformed(truth)

    def run(source, target):
        registrar = registry.create("registrar", spec)
        index = registry.create("index", "kdtree").build(target.points) if getattr(registrar, "uses_index", True) else None
        return registrar.register(source, target, RigidTransform.identity(), index)

    result = run(cloud, target)
    assert isinstance(result, RegistrationResult), f"{spec}: register returned {type(result).__name__}"
    assert isinstance(result.transform, RigidTransform) and np.isfinite(result.transform.matrix).all()
    assert 0.0 <= result.fitness <= 1.0 and result.stop_reason, f"{spec}: fitness {result.fitness}, stop reason {result.stop_reason!r}"
    error = angle_to(truth, result)
    assert error < max_rotation_error_deg, f"{spec}: {error:.3g} degrees off on an exact copy moved by 10 degrees"
    line = np.outer(np.linspace(0.0, 1.0, 40), [1.0, 2.0, 3.0])
    for name, points in (("all points equal", np.ones((40, 3))), ("all points on a line", line)):
        degenerate = PointCloud(points)
        try:
            outcome = run(degenerate, degenerate)
        except InputError:
            continue
        assert isinstance(outcome, RegistrationResult) and np.isfinite(outcome.transform.matrix).all(), (
            f"{spec}: {name}: no finite transform")
