"""regpipe.testing itself: its names, how the checks take components and report, its fixtures and CLI helpers.

tests/test_conformance.py runs the checks on the built-ins and on components broken for each check.
"""

import re

import numpy as np
import pytest
from scipy.spatial import cKDTree

import regpipe
import regpipe.testing
from regpipe import Component, ComponentSpec, PointCloud, Registry, kit
from regpipe.testing import (
    angle_to,
    bunny_mesh_subset,
    bunny_subset,
    check_index,
    check_index_exact_nearest,
    check_registrar,
    check_sampler,
    check_sampler_returns_point_cloud,
    cli,
    describe,
    index_checks,
    listing,
    only_plugin,
    registrar_checks,
    rotated,
    sampler_checks,
    shadowing,
)

# what plugin suites (plugins/*/tests, examples/*/tests) import, from before regpipe.testing was a package
OLD_NAMES = ["only_plugin", "run_cli", "listing", "check_sampler", "check_index", "check_registrar", "rotated",
             "angle_to", "moved_bunny_files", "shadowing", "run_all", "cli", "installed_components"]


def test_every_old_name_is_still_there():
    for name in OLD_NAMES:
        assert callable(getattr(regpipe.testing, name)), name
    assert set(OLD_NAMES) <= set(regpipe.testing.__all__)
    for name in regpipe.testing.__all__:
        assert hasattr(regpipe.testing, name), name


def test_the_package_is_split_by_concern():
    import importlib

    from regpipe.testing import checks, fixtures

    cli_module = importlib.import_module("regpipe.testing.cli")  # regpipe.testing.cli is the function cli
    assert cli_module.run_cli is regpipe.testing.run_cli and cli_module.installed_components
    assert fixtures.moved_bunny_files is regpipe.testing.moved_bunny_files
    assert checks.check_index is regpipe.testing.check_index
    for module in (checks, cli_module, fixtures):
        assert set(module.__all__) <= set(regpipe.testing.__all__), module.__name__


def test_check_lists_are_named_by_role_and_documented():
    for role, checks in (("index", index_checks()), ("sampler", sampler_checks()),
                         ("registrar", registrar_checks())):
        assert checks and all(c.__name__.startswith(f"check_{role}_") and c.__doc__ for c in checks)
        assert all(getattr(regpipe.testing, c.__name__) is c for c in checks)
    assert index_checks() is not index_checks()  # a copy: changing it changes no run
    assert len({c.__name__ for c in index_checks()}) == len(index_checks()) == 12


# components as specs or objects, through a registry -------------------------------------------------------
class Exact:
    def build(self, points):
        return BuiltExact(kit.check_target(points, "exact build"))


class BuiltExact:
    def __init__(self, points):
        self.tree = cKDTree(points)

    def query(self, points, max_distance=None, hint=None):
        points = kit.check_points(points, "exact query")
        bound = kit.check_max_distance(max_distance)
        distances, rows = self.tree.query(points)
        return kit.mark_misses(distances, rows.astype(np.int64), bound)

    def query_knn(self, points, k, max_distance=None):
        points = kit.check_points(points, "exact query_knn")
        k = kit.check_k(k)
        bound = kit.check_max_distance(max_distance)
        distances, rows = self.tree.query(points, k=k)
        distances, rows = np.reshape(distances, (len(points), k)), np.reshape(rows, (len(points), k)).astype(np.int64)
        rows[rows == self.tree.n] = -1
        return kit.mark_misses(distances, rows, bound)


class SecondNearest(Exact):
    def build(self, points):
        built = super().build(points)
        built.query = lambda points, max_distance=None, hint=None: self._second(built.tree, points)
        return built

    @staticmethod
    def _second(tree, points):
        distances, rows = tree.query(kit.check_points(points, "second query"), k=2)
        return distances[:, 1].copy(), rows[:, 1].astype(np.int64)


def registry_with(kind, name, factory):
    registry = Registry()
    registry.load_entry_points(autoload=False)
    registry.add(Component(kind, name, factory))
    return registry


@pytest.mark.parametrize("component", ["kdtree", "kdtree(leafsize=8)", {"name": "kdtree", "leafsize": 8},
                                       ComponentSpec("kdtree", {"leafsize": 8})], ids=["str", "params", "dict", "spec"])
def test_a_spec_in_any_form(component):
    check_index(component)


def test_an_object():
    check_index(Exact())
    check_index(regpipe.create("index", "kdtree"))


def test_a_spec_resolved_through_the_given_registry():
    registry = registry_with("index", "exact", Exact)
    check_index("exact", registry)
    check_index_exact_nearest("exact", registry=registry)
    with pytest.raises(AssertionError, match="raised SpecError: unknown index 'exact'"):
        check_index_exact_nearest("exact")  # not in the default registry


def test_one_assertion_error_lists_every_failed_check():
    with pytest.raises(AssertionError) as caught:
        check_index("second", registry_with("index", "second", SecondNearest))
    message = str(caught.value)
    assert message.startswith("index second: 5 of 12 checks failed:\n")
    assert re.findall(r"^- (check_\w+): ", message, flags=re.MULTILINE) == [
        "check_index_exact_nearest", "check_index_distance_bound", "check_index_wrong_hint", "check_index_good_hint",
        "check_index_build_leaves_index_unchanged"]
    assert "distances differ from cKDTree's" in message


def test_a_bad_spec_is_a_failure_not_a_raw_error():
    with pytest.raises(AssertionError, match=r"check_index_exact_nearest: raised SpecError: unknown index"):
        check_index("no-such-index")
    with pytest.raises(AssertionError, match=r"check_sampler_returns_point_cloud: raised SpecError"):
        check_sampler_returns_point_cloud("random(ratio=7)")


class AssertingInside:
    def sample(self, cloud, rng):
        raise AssertionError("my own assert")


def test_a_components_own_assert_is_an_unexpected_exception_too():
    with pytest.raises(AssertionError, match=r"^check_sampler_returns_point_cloud: raised AssertionError: my own "
                                             r"assert \(at test_testing.py:\d+ in sample\)"):
        check_sampler_returns_point_cloud(AssertingInside())


def test_describe():
    assert describe(" kdtree(leafsize=8) ") == "kdtree(leafsize=8)"
    assert describe({"name": "voxel", "size": 0.1}) == "voxel(size=0.1)"
    assert describe(ComponentSpec("icp")) == "icp"
    assert describe(Exact()) == "Exact"


# sampler and registrar options ------------------------------------------------------------------------------
class Recording:
    """Remembers the clouds it is given."""

    seen: list = []

    def sample(self, cloud, rng):
        Recording.seen.append(cloud)
        return cloud.select(np.arange(0, len(cloud), 2))


def test_sampler_checks_run_on_the_given_cloud_each_check_on_a_copy():
    cloud = PointCloud(np.random.default_rng(0).normal(size=(50, 3)))
    Recording.seen.clear()
    check_sampler(Recording(), cloud=cloud)
    assert len(Recording.seen) >= len(sampler_checks())
    assert all(seen is not cloud and np.array_equal(seen.points, cloud.points) for seen in Recording.seen)


def test_sampler_checks_default_to_a_mesh_so_mesh_samplers_run():
    check_sampler("surface(n=500)")
    with pytest.raises(AssertionError, match="raised InputError: surface sampling needs a mesh"):
        check_sampler("surface(n=500)", cloud=bunny_subset())


def test_registrar_tolerance():
    with pytest.raises(AssertionError) as caught:
        check_registrar("icp", max_rotation_error_deg=0.0)
    assert re.findall(r"^- (check_\w+): ", str(caught.value), flags=re.MULTILINE) == [
        "check_registrar_recovers_motion"]
    assert "at most 0 allowed" in str(caught.value)


def test_registrar_on_the_given_registry():
    check_registrar("mine", registry_with("registrar", "mine", lambda: regpipe.create("registrar", "icp")))


# fixtures ---------------------------------------------------------------------------------------------------
def test_bunny_subsets_are_small_and_their_own():
    subset, mesh = bunny_subset(), bunny_mesh_subset()
    assert len(subset) == 5136 and subset.faces is None
    assert 5000 < len(mesh) < 12000 and len(mesh.faces) == 3473
    assert np.unique(mesh.faces).size == len(mesh)  # every vertex is used by a triangle
    assert subset.points is not bunny_subset().points and mesh.points is not bunny_mesh_subset().points
    assert np.array_equal(subset.points, bunny_subset().points)


def test_rotated_and_angle_to():
    truth = rotated(10.0, 0.02, 2.0)
    assert truth.angle_deg == pytest.approx(10.0)
    assert np.linalg.norm(truth.translation) == pytest.approx(0.04)
    result = regpipe.RegistrationResult(transform=truth, converged=True, iterations=1, fitness=1.0,
                                        inlier_rmse=0.0, stop_reason="exact")
    assert angle_to(truth, result) == pytest.approx(0.0, abs=1e-9)


def test_moved_bunny_files(tmp_path):
    truth, target, truth_file = regpipe.testing.moved_bunny_files(tmp_path)
    assert target == tmp_path / "target.npy" and truth_file.exists()
    assert truth.angle_deg == pytest.approx(15.0)
    assert np.load(target).shape == regpipe.datasets.load("stanford-bunny").points.shape


# the CLI helpers (the plugins' suites run them for real) -------------------------------------------------------
def test_cli_helpers(tmp_path):
    command, env = cli("plugins", "--json", env=only_plugin("mine"))
    assert command[1:] == ["-m", "regpipe", "plugins", "--json"]
    assert env["REGPIPE_PLUGINS"] == "mine" and env["REGPIPE_DISABLE_PLUGIN_AUTOLOAD"] == "1"
    shadow = shadowing(tmp_path, "somelib", 'ImportError("broken on purpose")')
    assert shadow["PYTHONPATH"].split(":")[0] == str(tmp_path)
    assert (tmp_path / "somelib" / "__init__.py").read_text() == 'raise ImportError("broken on purpose")\n'
    import subprocess

    ok = subprocess.CompletedProcess([], 0, '[{"name": "x"}]', "")
    assert listing(ok) == [{"name": "x"}]
    with pytest.raises(AssertionError, match="boom"):
        listing(subprocess.CompletedProcess([], 1, "", "boom"))


def test_rotated_with_a_seed_draws_its_axis_and_direction():
    drawn = rotated(10.0, 0.02, 2.0, seed=1)
    assert drawn.angle_deg == pytest.approx(10.0) and np.linalg.norm(drawn.translation) == pytest.approx(0.04)
    assert np.array_equal(drawn.matrix, rotated(10.0, 0.02, 2.0, seed=1).matrix)  # the same motion for a seed
    assert not np.allclose(drawn.matrix, rotated(10.0, 0.02, 2.0, seed=2).matrix)
    assert not np.allclose(drawn.matrix, rotated(10.0, 0.02, 2.0).matrix)  # not the fixed axis
    rng = np.random.default_rng(1)  # the draw: the axis, then the direction
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(drawn.rotation @ axis, axis, atol=1e-12)
    np.testing.assert_allclose(drawn.translation, 0.04 * direction / np.linalg.norm(direction), atol=1e-15)


def test_moved_bunny_files_in_the_format_the_target_name_says(tmp_path):
    truth, target, truth_file = regpipe.testing.moved_bunny_files(tmp_path, seed=1, target="moved.ply")
    assert target == tmp_path / "moved.ply" and target.read_bytes().startswith(b"ply")
    bunny = regpipe.datasets.load("stanford-bunny")
    moved = regpipe.read_cloud(target)
    np.testing.assert_allclose(moved.points, bunny.transformed(truth).points, atol=1e-12)
    assert moved.faces is not None and len(moved.faces) == len(bunny.faces)  # PLY keeps the faces
    assert np.allclose(regpipe.RigidTransform.load(truth_file).matrix, rotated(15.0, 0.02, bunny.diagonal, 1).matrix)


@pytest.mark.slow
def test_run_cli_runs_in_the_folder_given(tmp_path):
    from regpipe.testing import run_cli

    done = run_cli("sample", "dataset:stanford-bunny", "--sampler", "random(n=10)", "--output", "here.npy",
                   cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert np.load(tmp_path / "here.npy").shape == (10, 3)


# the adapter suite (the plugins' suites run it for real) --------------------------------------------------------
def test_the_adapter_suite_leaves_out_what_a_distribution_does_not_declare():
    from regpipe.testing.adapters import AdapterSuite

    class TestSamplerOnly(AdapterSuite):
        plugin, distribution, components = "mine", "my-dist", {("sampler", "mine")}
        samplers = ["mine"]

    for left_out in ("test_registrar_keeps_the_contract", "test_index_keeps_the_contract",
                     "test_regpipes_icp_on_the_index_matches_it_on_kdtree",
                     "test_the_registrar_aligns_the_moved_bunny_through_the_cli",
                     "test_a_broken_library_leaves_everything_else_loaded"):
        assert getattr(TestSamplerOnly, left_out) is None, left_out
    assert callable(TestSamplerOnly.test_sampler_keeps_the_contract)
    assert callable(TestSamplerOnly.test_the_plugin_alone_provides_its_components)
    assert callable(AdapterSuite.test_registrar_keeps_the_contract)  # the base itself keeps them all


def test_the_adapter_helpers():
    from regpipe.testing.adapters import (
        assert_scores_on_half_the_target, moved_pair, parameter_defaults, plugin_registry)

    source, target, truth = moved_pair()
    assert moved_pair()[0] is source and not source.points.flags.writeable  # shared, read-only
    assert truth.angle_deg == pytest.approx(15.0) and len(source) < 35947
    np.testing.assert_allclose(target.points, source.transformed(truth).points)
    result = assert_scores_on_half_the_target("icp(max_iterations=30)", source, target, truth)
    assert 0.3 < result.fitness < 0.8
    assert parameter_defaults("sampler", "random") == {"n": None, "ratio": None, "seed": None}
    alone = plugin_registry("no-such-plugin")  # the built-ins only
    assert {p.distribution for p in alone.provided()} == {"regpipe"}
