"""regpipe.testing's conformance checks: every built-in passes them, and they catch what breaks a contract."""

import attrs
import numpy as np
import pytest
from scipy.spatial import cKDTree

import regpipe
from regpipe import Component, PointCloud, RegistrationResult, Registry
from regpipe.testing import check_index, check_registrar, check_sampler

BUILTIN_INDEXES = ["kdtree", "brute", "delaunay", "warm-kdtree"]
BUILTIN_SAMPLERS = ["identity", "random(ratio=0.5)", "random(n=100)", "voxel(size=0.004)", "lloyd(ratio=0.5)"]


@pytest.mark.parametrize("spec", BUILTIN_INDEXES)
def test_builtin_indexes_keep_the_contract(spec):
    check_index(spec)


@pytest.mark.parametrize("spec", BUILTIN_SAMPLERS)
def test_builtin_samplers_keep_the_contract(spec):
    check_sampler(spec)


def test_surface_sampler_keeps_the_contract_on_the_mesh():
    check_sampler("surface(n=2000)", cloud=regpipe.datasets.load("stanford-bunny"))


def test_icp_keeps_the_contract():
    check_registrar("icp(max_iterations=100)")


def test_every_builtin_is_checked():
    registry = Registry()
    registry.load_entry_points(autoload=False)
    checked = {("index", s.split("(")[0]) for s in BUILTIN_INDEXES} | {
        ("sampler", s.split("(")[0]) for s in BUILTIN_SAMPLERS} | {("sampler", "surface"), ("registrar", "icp")}
    assert {(p.component.kind, p.component.name) for p in registry.provided()} == checked


# the checks fail where they should ---------------------------------------------------------------------------
def registry_with(kind, name, factory):
    registry = Registry()
    registry.load_entry_points(autoload=False)
    registry.add(Component(kind, name, factory))
    return registry


class SecondNearest:
    """Answers the second-nearest point: a plausible but wrong index."""

    def build(self, points):
        self.points, self.tree = points, cKDTree(points)
        return self

    def query(self, points, max_distance=None):
        d, i = self.tree.query(points, k=2)
        return d[:, 1].copy(), i[:, 1].astype(np.int64)


class Float32Answers(SecondNearest):
    def query(self, points, max_distance=None):
        d, i = self.tree.query(points, distance_upper_bound=np.inf if max_distance is None else max_distance)
        return d.astype(np.float32), i.astype(np.int64)


@attrs.define
class ShiftingSampler:
    """Moves the points (outside the bounding box)."""

    def sample(self, cloud, rng):
        return PointCloud(cloud.points + 1.0)


@attrs.define
class UnrepeatableSampler:
    """Ignores the generator it is given."""

    def sample(self, cloud, rng):
        keep = np.random.default_rng().choice(len(cloud), len(cloud) // 2, replace=False)
        return cloud.select(keep)


@attrs.define
class LazyRegistrar:
    """Returns the initial guess."""

    uses_index = False

    def register(self, source, target, initial, index):
        return RegistrationResult(transform=initial, converged=True, iterations=0, fitness=1.0, inlier_rmse=0.0,
                                  stop_reason="none")


@attrs.define
class CrashingOnDegenerateRegistrar(LazyRegistrar):
    def register(self, source, target, initial, index):
        if source.diagonal == 0 or np.linalg.matrix_rank(source.points - source.points.mean(0)) < 2:
            raise ZeroDivisionError("degenerate")
        return regpipe.create("registrar", "icp(max_iterations=100)").register(
            source, target, initial, regpipe.create("index", "kdtree").build(target.points))


@pytest.mark.parametrize(
    "kind, factory, check, spec, message",
    [
        ("index", SecondNearest, check_index, "second", "distances differ from cKDTree"),
        ("index", Float32Answers, check_index, "float32", "float64 distances"),
        ("sampler", ShiftingSampler, check_sampler, "shift", "outside the input's bounding box"),
        ("sampler", UnrepeatableSampler, check_sampler, "unrepeatable", "same generator state gave different"),
        ("registrar", LazyRegistrar, check_registrar, "lazy", "degrees off on an exact copy"),
    ],
)
def test_checks_fail_on_broken_components(kind, factory, check, spec, message):
    with pytest.raises(AssertionError, match=message):
        check(spec, registry_with(kind, spec, factory))


def test_registrar_check_fails_on_a_crash_on_degenerate_clouds():
    with pytest.raises(ZeroDivisionError):
        check_registrar("crashes", registry_with("registrar", "crashes", CrashingOnDegenerateRegistrar))
