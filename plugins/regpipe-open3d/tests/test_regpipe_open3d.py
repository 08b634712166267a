"""regpipe-open3d: its components against regpipe's own, its registrars through the CLI, its broken-library report."""

import json

import numpy as np
import pytest

import regpipe
from regpipe import InputError, PointCloud, RigidTransform, SpecError
from regpipe.testing import (
    angle_to,
    moved_bunny_files,
    check_index,
    check_registrar,
    check_sampler,
    cli,
    installed_components,
    listing,
    only_plugin,
    rotated,
    run_all,
    shadowing,
)

PLUGIN = "open3d"  # the entry-point name
DISTRIBUTION = "regpipe-open3d"
COMPONENTS = {
    ("registrar", "open3d-icp"), ("registrar", "open3d-icp-plane"), ("registrar", "open3d-gicp"),
    ("registrar", "open3d-fpfh-ransac"), ("registrar", "open3d-fgr"),
    ("sampler", "open3d-voxel"), ("sampler", "open3d-random"), ("sampler", "open3d-farthest"),
    ("index", "open3d-kdtree"),
}
REGISTRARS = ["open3d-icp", "open3d-icp-plane", "open3d-gicp"]
COARSE = ["open3d-fpfh-ransac", "open3d-fgr"]  # global registration: `initial` ignored
COARSE_DONE = {"open3d-fpfh-ransac": "ransac-done", "open3d-fgr": "fgr-done"}
TURN = 120.0  # degrees: far beyond what a local method recovers


# helpers ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def bunny() -> PointCloud:
    return regpipe.datasets.load("stanford-bunny")


@pytest.fixture(scope="module")
def moved_pair(bunny, tmp_path_factory):
    """The bunny moved by 15 degrees and 2% of its diagonal, written as files for the CLI."""
    return moved_bunny_files(tmp_path_factory.mktemp("pair"))


@pytest.fixture(scope="module")
def cli_results(moved_pair, tmp_path_factory):
    """Every CLI call of this module, run side by side once."""
    _, target, truth = moved_pair
    commands = {
        name: cli("run", "dataset:stanford-bunny", str(target), "--registrar", name,
                  "--ground-truth", str(truth), "--json", env=only_plugin(PLUGIN))
        for name in REGISTRARS
    }
    commands["plugins"] = cli("plugins", "--json")
    turned = tmp_path_factory.mktemp("turned")
    moved_bunny_files(turned, angle_deg=TURN)
    for name in COARSE:
        commands[name] = cli("run", "dataset:stanford-bunny", str(turned / "target.npy"), "--registrar", name,
                             "--ground-truth", str(turned / "truth.txt"), "--json", env=only_plugin(PLUGIN))
    one_thread = {**only_plugin(PLUGIN), "OMP_NUM_THREADS": "1"}  # Open3D's RANSAC repeats exactly on one thread
    for key, seed in (("seed-1", 1), ("seed-1-again", 1), ("seed-2", 2)):
        commands[key] = cli("run", "dataset:stanford-bunny", str(turned / "target.npy"),
                            "--sampler", "voxel(size=0.004)", "--registrar",
                            f"open3d-fpfh-ransac(seed={seed}, max_iteration=2000)", "--json", env=one_thread)
    broken = tmp_path_factory.mktemp("broken")
    commands["open3d-broken"] = cli("plugins", "--json", env=shadowing(
        broken / "a", "open3d", 'ImportError("libGL.so.1: cannot open shared object file: No such file or directory")'))
    commands["open3d-missing"] = cli("plugins", "--json", env=shadowing(
        broken / "b", "open3d", "ModuleNotFoundError(\"No module named 'open3d'\", name='open3d')"))
    no_libusb = shadowing(broken / "c", "libusb_package", 'ImportError("libusb_package is not installed")')
    commands["libusb-package-missing"] = cli("plugins", "--json", env=no_libusb)
    return run_all(commands)


def ok_components(rows) -> set:
    return {(r["kind"], r["name"]) for r in rows if r["status"] == "ok"}


def assert_only_this_plugin_broken(cli_results, name) -> str:
    """The plugin is listed as broken and everything else still loads; returns the reason."""
    everything = installed_components()
    assert COMPONENTS <= everything
    rows = listing(cli_results[name])
    assert ok_components(rows) == everything - COMPONENTS
    broken = [r for r in rows if r["status"] == "broken"]
    assert [(r["name"], r["distribution"]) for r in broken if r["name"] == PLUGIN] == [(PLUGIN, DISTRIBUTION)]
    return next(r["error"] for r in broken if r["name"] == PLUGIN)


# the CLI ------------------------------------------------------------------------
def test_plugins_lists_every_component_ok_with_distribution_and_version(cli_results):
    rows = {(r["kind"], r["name"]): r for r in listing(cli_results["plugins"])}
    for key in COMPONENTS:
        assert rows[key]["status"] == "ok"
        assert (rows[key]["distribution"], rows[key]["version"], rows[key]["plugin"]) == (DISTRIBUTION, "0.1.0", PLUGIN)
    parameters = rows[("registrar", "open3d-icp")]["parameters"]
    assert {q["name"]: q["default"] for q in parameters} == {
        "max_correspondence_distance": None, "max_iterations": 30, "relative_rmse": 1e-6, "relative_fitness": 1e-6}
    assert all(q["doc"] for key in COMPONENTS for q in rows[key]["parameters"])  # every parameter documented
    shared = {"voxel_size": None, "voxel_size_rel": 0.01, "normal_radius": None, "normal_max_nn": 30,
              "feature_radius": None, "feature_max_nn": 100, "seed": 0, "max_correspondence_distance": None}
    assert {q["name"]: q["default"] for q in rows[("registrar", "open3d-fpfh-ransac")]["parameters"]} == {
        **shared, "mutual_filter": True, "ransac_n": 3, "edge_length": 0.9, "max_iteration": 100000,
        "confidence": 0.999}
    assert {q["name"]: q["default"] for q in rows[("registrar", "open3d-fgr")]["parameters"]} == {
        **shared, "iteration_number": 64, "tuple_scale": 0.95, "maximum_tuple_count": 1000}


@pytest.mark.parametrize("name", REGISTRARS)
def test_registrar_aligns_the_moved_bunny_through_the_cli(cli_results, name):
    done = cli_results[name]
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["rotation_error_deg"] < 0.5
    assert report["translation_error_rel"] < 1e-3
    assert report["fitness"] == 1.0  # every source point has its copy in the target
    assert report["iterations"] is None and report["stop_reason"] == "not-reported"
    assert "iteration count" in report["notes"]


@pytest.mark.parametrize("name", COARSE)
def test_coarse_registrar_aligns_the_bunny_turned_by_120_degrees_through_the_cli(cli_results, name):
    done = cli_results[name]
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["rotation_error_deg"] < 3.0
    assert report["translation_error_rel"] < 0.02
    assert report["converged"] is True and report["stop_reason"] == COARSE_DONE[name]
    assert report["iterations"] is None and report["history"] == []
    assert "inlier correspondences" in report["notes"] and "after the" in report["notes"]


def test_broken_open3d_leaves_everything_else_loaded(cli_results):
    reason = assert_only_this_plugin_broken(cli_results, "open3d-broken")
    assert "Open3D is installed but cannot be loaded" in reason and "libGL.so.1" in reason


def test_missing_open3d_says_how_to_install_it(cli_results):
    reason = assert_only_this_plugin_broken(cli_results, "open3d-missing")
    assert "regpipe-open3d needs Open3D, which is not installed: `pip install open3d`" in reason


def test_without_libusb_package_open3d_loads_or_the_reason_names_libusb(cli_results):
    """Where Open3D needs libusb and the system has none, the reason is Open3D's own loader error plus the fix."""
    rows = listing(cli_results["libusb-package-missing"])
    if COMPONENTS <= ok_components(rows):  # this Open3D build, or this system, needs nothing from libusb-package
        return
    reason = assert_only_this_plugin_broken(cli_results, "libusb-package-missing")
    assert "libusb-1.0.so.0: cannot open shared object file" in reason
    assert "pip install libusb-package" in reason and "apt-get install libusb-1.0-0" in reason
    assert COMPONENTS <= installed_components()  # while with libusb-package installed it loads


# components in process ------------------------------------------------------------
def test_kdtree_agrees_with_regpipes_kdtree():
    rng = np.random.default_rng(3)
    targets, queries = rng.normal(size=(2000, 3)), rng.normal(size=(500, 3)) * 1.5
    ours = regpipe.create("index", "open3d-kdtree").build(targets)
    reference = regpipe.create("index", "kdtree").build(targets)
    for bound in (None, 0.2):
        distances, indices = ours.query(queries, max_distance=bound, hint=np.zeros(len(queries), dtype=np.int64))
        expected_distances, expected_indices = reference.query(queries, max_distance=bound)
        np.testing.assert_array_equal(indices, expected_indices)
        np.testing.assert_allclose(distances, expected_distances, rtol=1e-12)
    assert (indices == -1).any() and (indices >= 0).any()  # the bound really cut some



def test_kdtree_index_knn_agrees_with_regpipes_kdtree():
    rng = np.random.default_rng(5)
    targets, queries = rng.normal(size=(1500, 3)), rng.normal(size=(300, 3)) * 1.5
    targets[1000:1100] = targets[:100]  # duplicates: separate neighbours at the same distance
    ours = regpipe.create("index", "open3d-kdtree").build(targets)
    reference = regpipe.create("index", "kdtree").build(targets)
    for k in (1, 5, 20):
        for bound in (None, 0.3):
            distances, rows = ours.query_knn(queries, k, bound)
            expected, _ = reference.query_knn(queries, k, bound)
            assert distances.shape == rows.shape == (len(queries), k)
            assert distances.dtype == np.float64 and rows.dtype == np.int64
            np.testing.assert_allclose(distances, expected, rtol=1e-12)
            np.testing.assert_array_equal(rows == -1, np.isinf(expected))
            hit = rows >= 0
            np.testing.assert_allclose(np.linalg.norm(targets[np.where(hit, rows, 0)] - queries[:, None], axis=2)[hit],
                                       expected[hit], rtol=1e-12)
    small = regpipe.create("index", "open3d-kdtree").build(targets[:4])
    distances, rows = small.query_knn(queries, 6)  # k > N: (inf, -1) past the 4th
    assert (rows[:, 4:] == -1).all() and np.isinf(distances[:, 4:]).all()
    assert (np.sort(rows[:, :4], axis=1) == np.arange(4)).all()
    distances, rows = small.query_knn(np.zeros((0, 3)), 3)
    assert distances.shape == rows.shape == (0, 3)
    for k in (0, 2.5):
        with pytest.raises(InputError, match="k must be an integer"):
            small.query_knn(queries, k)

def test_kdtree_build_returns_a_new_built_index():
    index = regpipe.create("index", "open3d-kdtree")
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(200, 3)) + 5.0
    built_a, built_b = index.build(a), index.build(b)
    assert repr(index) == "Open3DKDTreeIndex()" and not hasattr(index, "query")
    assert (built_a.index, built_a.targets, built_b.targets) == (index, 300, 200)
    queries = rng.normal(size=(50, 3))
    for built, targets in ((built_a, a), (built_b, b)):
        reference = regpipe.create("index", "kdtree").build(targets).query(queries)
        np.testing.assert_array_equal(built.query(queries)[1], reference[1])


def test_kdtree_errors():
    index = regpipe.create("index", "open3d-kdtree")
    with pytest.raises(InputError, match="N x 3"):
        index.build(np.zeros((4, 2)))
    with pytest.raises(InputError, match="open3d-kdtree build: the target has no points"):
        index.build(np.zeros((0, 3)))
    with pytest.raises(InputError, match="max_distance"):
        index.build(np.zeros((4, 3))).query(np.zeros((1, 3)), max_distance=0.0)


def test_voxel_sampler_matches_regpipes_voxel(bunny):
    ours = regpipe.create("sampler", "open3d-voxel(size=0.004)").sample(bunny, np.random.default_rng(0))
    reference = regpipe.create("sampler", "voxel(size=0.004)").sample(bunny, np.random.default_rng(0))
    assert len(ours) == len(reference)
    np.testing.assert_allclose(np.unique(ours.points, axis=0), np.unique(reference.points, axis=0), atol=1e-12)


def test_random_sampler_is_a_repeatable_subset(bunny):
    sampler = regpipe.create("sampler", "open3d-random(n=1000)")
    first = sampler.sample(bunny, np.random.default_rng(7))
    again = sampler.sample(bunny, np.random.default_rng(7))
    other = sampler.sample(bunny, np.random.default_rng(8))
    assert len(first) == 1000
    np.testing.assert_array_equal(first.points, again.points)
    assert not np.array_equal(first.points, other.points)
    rows = {tuple(p) for p in bunny.points}
    assert all(tuple(p) in rows for p in first.points)
    assert len(regpipe.create("sampler", "open3d-random(ratio=0.25)").sample(bunny, np.random.default_rng(0))) == round(
        0.25 * len(bunny))


def test_farthest_sampler_on_a_line():
    line = PointCloud(np.c_[np.arange(11.0), np.zeros(11), np.zeros(11)])
    out = regpipe.create("sampler", "open3d-farthest(n=3, start_index=0)").sample(line, np.random.default_rng(0))
    assert sorted(out.points[:, 0]) == [0.0, 5.0, 10.0]
    with pytest.raises(InputError, match="start_index 20 is out of range"):
        regpipe.create("sampler", "open3d-farthest(n=3, start_index=20)").sample(line, np.random.default_rng(0))


def test_sampler_parameters_are_checked():
    with pytest.raises(SpecError, match="exactly one of 'n' and 'ratio'"):
        regpipe.create("sampler", "open3d-random")
    with pytest.raises(SpecError, match="ratio"):
        regpipe.create("sampler", "open3d-farthest(ratio=1.5)")
    with pytest.raises(SpecError, match="size"):
        regpipe.create("sampler", "open3d-voxel(size=0)")


@pytest.fixture(scope="module")
def small_pair(bunny):
    """Voxel-sampled bunny and its moved copy, for quick in-process registrations."""
    source = regpipe.create("sampler", "voxel(size=0.004)").sample(bunny, np.random.default_rng(0))
    truth = rotated(15.0, 0.02, bunny.diagonal)
    return source, source.transformed(truth), truth


@pytest.mark.parametrize("name", REGISTRARS)
def test_registrars_take_regpipes_icp_parameters(name, small_pair):
    icp = {p.name: p.default for p in regpipe.default_registry().lookup("registrar", "icp").component.params}
    ours = {p.name: p.default for p in regpipe.default_registry().lookup("registrar", name).component.params}
    shared = ("max_correspondence_distance", "max_iterations", "relative_rmse", "relative_fitness")
    assert {key: ours[key] for key in shared} == {key: icp[key] for key in shared}

    source, target, truth = small_pair
    one_step = regpipe.create("registrar", f"{name}(max_iterations=1)").register(
        source, target, RigidTransform.identity(), None)
    full = regpipe.create("registrar", f"{name}(max_iterations=60)").register(
        source, target, RigidTransform.identity(), None)
    assert (full.transform @ truth.inverse()).angle_deg < 0.01
    assert (one_step.transform @ truth.inverse()).angle_deg > 0.1  # max_iterations reached Open3D

    nothing_close = regpipe.create("registrar", f"{name}(max_correspondence_distance=1e-9)").register(
        source, target, RigidTransform.identity(), None)
    assert nothing_close.stop_reason == "too-few-correspondences" and not nothing_close.converged
    assert nothing_close.fitness == 0.0
    np.testing.assert_array_equal(nothing_close.transform.matrix, np.eye(4))


def test_point_to_plane_uses_the_targets_normals_when_it_has_them(small_pair):
    source, target, truth = small_pair
    registrar = regpipe.create("registrar", "open3d-icp-plane(max_iterations=60)")
    estimated = registrar.register(source, target, RigidTransform.identity(), None)
    assert (estimated.transform @ truth.inverse()).angle_deg < 0.01
    # One normal for every point constrains motion along one axis only: the result must show it was used.
    flat = PointCloud(target.points, normals=np.tile([0.0, 0.0, 1.0], (len(target), 1)))
    given = registrar.register(source, flat, RigidTransform.identity(), None)
    assert (given.transform @ truth.inverse()).angle_deg > 1.0


def test_regpipe_icp_on_the_open3d_kdtree_matches_it_on_its_own_kdtree(small_pair):
    source, target, truth = small_pair
    ours = regpipe.Pipeline(index="open3d-kdtree", registrar="icp(max_iterations=100)").run(source, target)
    reference = regpipe.Pipeline(index="kdtree", registrar="icp(max_iterations=100)").run(source, target)
    assert ours.result.iterations == reference.result.iterations
    np.testing.assert_allclose(ours.result.transform.matrix, reference.result.transform.matrix, atol=1e-12)
    assert (ours.result.transform @ truth.inverse()).angle_deg < 0.01


def test_pipeline_builds_no_index_for_open3d_registrars(small_pair):
    source, target, _ = small_pair

    class NeverQueried:
        def query(self, points, max_distance=None, hint=None):
            raise AssertionError("not used")

    class CountingIndex:
        builds = 0

        def build(self, points):
            CountingIndex.builds += 1
            return NeverQueried()

    report = regpipe.Pipeline(index=CountingIndex(), registrar="open3d-icp").run(source, target)
    assert CountingIndex.builds == 0 and report.result.fitness == 1.0


def test_voxel_size_too_small_for_open3d_is_an_input_error():
    cloud = PointCloud(np.random.default_rng(0).random((50, 3)) * 1e12)
    with pytest.raises(InputError, match="more than 2\\^31 voxels along an axis"):
        regpipe.create("sampler", "open3d-voxel(size=1e-3)").sample(cloud, np.random.default_rng(0))


def test_negative_seed_is_refused():
    with pytest.raises(SpecError, match="'seed' must be >= 0"):
        regpipe.create("sampler", "open3d-random(n=5, seed=-1)")


# coarse (global) registration -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def turned_pair(bunny):
    """Voxel-sampled bunny and its copy turned by 120 degrees."""
    source = regpipe.create("sampler", "voxel(size=0.003)").sample(bunny, np.random.default_rng(0))
    truth = rotated(TURN, 0.02, bunny.diagonal)
    return source, source.transformed(truth), truth


@pytest.mark.parametrize("name", COARSE)
def test_coarse_registrars_recover_a_large_turn_whatever_the_initial_transform(name, turned_pair):
    source, target, truth = turned_pair
    registrar = regpipe.create("registrar", name)
    assert registrar.uses_index is False
    result = registrar.register(source, target, RigidTransform.identity(), None)
    assert angle_to(truth, result) < 3.0 and result.converged and result.stop_reason == COARSE_DONE[name]
    assert np.linalg.norm(result.transform.translation - truth.translation) < 0.02 * target.diagonal
    assert 0.5 < result.fitness <= 1.0 and result.inlier_rmse > 0.0
    again = registrar.register(source, target, rotated(-40.0, 0.1, target.diagonal), None)  # `initial` ignored
    assert angle_to(truth, again) < 3.0


def test_the_seed_makes_open3ds_ransac_repeat_on_one_thread(cli_results):
    transforms = {}
    for key in ("seed-1", "seed-1-again", "seed-2"):
        assert cli_results[key].returncode == 0, cli_results[key].stderr
        transforms[key] = json.loads(cli_results[key].stdout)["transform"]
    assert transforms["seed-1"] == transforms["seed-1-again"]
    assert transforms["seed-1"] != transforms["seed-2"]


@pytest.mark.parametrize("name", COARSE)
def test_coarse_lengths_default_to_multiples_of_the_voxel(name, turned_pair):
    source, target, _ = turned_pair
    voxel = 0.01 * target.diagonal
    factor = {"open3d-fpfh-ransac": 1.5, "open3d-fgr": 0.5}[name]
    default = regpipe.create("registrar", name).register(source, target, RigidTransform.identity(), None)
    explicit = regpipe.create("registrar", f"{name}(voxel_size={voxel!r}, normal_radius={2 * voxel!r}, "
                                           f"feature_radius={5 * voxel!r}, "
                                           f"max_correspondence_distance={factor * voxel!r})").register(
        source, target, RigidTransform.identity(), None)
    assert default.notes.split(";")[0] == explicit.notes.split(";")[0]  # the same voxel grid
    assert f"within {factor * voxel:.3g}" in default.notes and f"within {factor * voxel:.3g}" in explicit.notes
    if name == "open3d-fgr":  # sequential and seeded: the same answer (RANSAC's threads draw in varying order)
        np.testing.assert_array_equal(default.transform.matrix, explicit.transform.matrix)
    assert (default.transform @ explicit.transform.inverse()).angle_deg < 1.0


@pytest.mark.parametrize("name", COARSE)
def test_coarse_registrars_fail_cleanly_on_too_few_points(name, bunny):
    few = PointCloud(np.random.default_rng(0).random((5, 3)))
    coarse_grid = regpipe.create("registrar", f"{name}(voxel_size=1.0)")  # the whole bunny in one voxel
    for result in (regpipe.create("registrar", name).register(few, few, RigidTransform.identity(), None),
                   coarse_grid.register(bunny, bunny, rotated(10.0, 0.0, 1.0), None)):
        assert result.stop_reason == "too-few-points" and not result.converged
        assert result.fitness == 0.0 and result.inlier_rmse == 0.0
        np.testing.assert_array_equal(result.transform.matrix, np.eye(4))
        assert "at least 6 each are needed" in result.notes
    same = PointCloud(np.ones((40, 3)))
    with pytest.raises(InputError, match="spans no space"):
        regpipe.create("registrar", name).register(same, same, RigidTransform.identity(), None)


def test_coarse_parameters_are_checked():
    for spec, name in [("open3d-fpfh-ransac(voxel_size=0)", "voxel_size"),
                       ("open3d-fgr(voxel_size_rel=1.5)", "voxel_size_rel"),
                       ("open3d-fpfh-ransac(ransac_n=2)", "ransac_n"),
                       ("open3d-fpfh-ransac(edge_length=1.0)", "edge_length"),
                       ("open3d-fpfh-ransac(confidence=0)", "confidence"),
                       ("open3d-fpfh-ransac(seed=-1)", "seed"),
                       ("open3d-fgr(tuple_scale=1.2)", "tuple_scale"),
                       ("open3d-fgr(normal_max_nn=2)", "normal_max_nn")]:
        with pytest.raises(SpecError, match=name):
            regpipe.create("registrar", spec)


# the role contracts (regpipe.testing) ----------------------------------------------------------------------
@pytest.mark.parametrize("spec", ["open3d-icp(max_iterations=100)", "open3d-icp-plane", "open3d-gicp",
                                  "open3d-fpfh-ransac", "open3d-fgr"])
def test_registrars_keep_the_contract(spec):
    check_registrar(spec)


@pytest.mark.parametrize("spec", ["open3d-voxel(size=0.004)", "open3d-random(ratio=0.5)", "open3d-farthest(n=300)"])
def test_samplers_keep_the_contract(spec):
    check_sampler(spec)


def test_index_keeps_the_contract():
    check_index("open3d-kdtree")
