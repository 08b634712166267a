"""regpipe-small-gicp: its components against regpipe's own and numpy, its registrars through the CLI."""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

import regpipe
from regpipe import InputError, PointCloud, RigidTransform, SpecError
from regpipe.testing import (
    moved_bunny_files,
    angle_to,
    check_index,
    check_registrar,
    check_sampler,
    cli,
    installed_components,
    listing,
    only_plugin,
    rotated,
    run_all,
    run_cli,
    shadowing,
)

PLUGIN = "small-gicp"  # the entry-point name
DISTRIBUTION = "regpipe-small-gicp"
REGISTRARS = ["small-gicp-icp", "small-gicp-plane", "small-gicp-gicp", "small-gicp-vgicp"]
COMPONENTS = {("registrar", name) for name in REGISTRARS} | {
    ("sampler", "small-gicp-voxel"), ("index", "small-gicp-kdtree")}


# helpers ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def bunny() -> PointCloud:
    return regpipe.datasets.load("stanford-bunny")


@pytest.fixture(scope="module")
def cli_results(bunny, tmp_path_factory):
    """Every CLI call of this module, run side by side once."""
    folder = tmp_path_factory.mktemp("pair")
    truth, _, _ = moved_bunny_files(folder)
    commands = {
        name: cli("run", "dataset:stanford-bunny", str(folder / "target.npy"), "--registrar", name,
                  "--ground-truth", str(folder / "truth.txt"), "--json", env=only_plugin(PLUGIN))
        for name in REGISTRARS
    }
    commands["plugins"] = cli("plugins", "--json", env=only_plugin(PLUGIN))
    commands["broken"] = cli("plugins", "--json", env=shadowing(
        folder / "shadow", "small_gicp", 'ImportError("small_gicp was built for another Python")'))
    return run_all(commands)


@pytest.fixture(scope="module")
def small_pair(bunny):
    """Voxel-sampled bunny and its moved copy, for quick in-process registrations."""
    source = regpipe.create("sampler", "voxel(size=0.004)").sample(bunny, np.random.default_rng(0))
    truth = rotated(15.0, 0.02, bunny.diagonal)
    return source, source.transformed(truth), truth


# the CLI ------------------------------------------------------------------------
def test_plugins_lists_every_component_ok_with_distribution_and_version(cli_results):
    rows = {(r["kind"], r["name"]): r for r in listing(cli_results["plugins"])}
    for key in COMPONENTS:
        assert rows[key]["status"] == "ok"
        assert (rows[key]["distribution"], rows[key]["version"], rows[key]["plugin"]) == (DISTRIBUTION, "0.1.0", PLUGIN)


@pytest.mark.parametrize("name", REGISTRARS)
def test_registrar_aligns_the_moved_bunny_through_the_cli(cli_results, name):
    done = cli_results[name]
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["rotation_error_deg"] < 0.5
    assert report["translation_error_rel"] < 1e-3
    assert report["converged"] and report["stop_reason"] == "small-motion"
    assert report["iterations"] >= 1 and report["fitness"] == 1.0
    assert "no per-iteration history" in report["notes"]


def test_broken_small_gicp_leaves_everything_else_loaded(cli_results):
    everything = installed_components()
    assert COMPONENTS <= everything
    rows = listing(cli_results["broken"])
    assert {(r["kind"], r["name"]) for r in rows if r["status"] == "ok"} == everything - COMPONENTS
    broken = [r for r in rows if r["status"] == "broken" and r["name"] == PLUGIN]
    assert [(r["distribution"], r["error"]) for r in broken] == [
        (DISTRIBUTION, "ImportError: small_gicp was built for another Python")]


# components in process ------------------------------------------------------------
def test_kdtree_agrees_with_regpipes_kdtree():
    rng = np.random.default_rng(3)
    targets, queries = rng.normal(size=(3000, 3)), rng.normal(size=(800, 3)) * 1.5
    ours = regpipe.create("index", "small-gicp-kdtree").build(targets)
    reference = regpipe.create("index", "kdtree").build(targets)
    for bound in (None, 0.2):
        distances, indices = ours.query(queries, max_distance=bound, hint=np.zeros(len(queries), dtype=np.int64))
        expected_distances, expected_indices = reference.query(queries, max_distance=bound)
        np.testing.assert_array_equal(indices, expected_indices)
        np.testing.assert_allclose(distances, expected_distances, rtol=1e-12)
        assert indices.dtype == np.int64 and distances.dtype == np.float64
    assert (indices == -1).any() and (indices >= 0).any()  # the bound really cut some



def test_kdtree_index_knn_agrees_with_regpipes_kdtree():
    rng = np.random.default_rng(5)
    targets, queries = rng.normal(size=(1500, 3)), rng.normal(size=(300, 3)) * 1.5
    targets[1000:1100] = targets[:100]  # duplicates: separate neighbours at the same distance
    ours = regpipe.create("index", "small-gicp-kdtree").build(targets)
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
    small = regpipe.create("index", "small-gicp-kdtree").build(targets[:4])
    distances, rows = small.query_knn(queries, 6)  # k > N: (inf, -1) past the 4th
    assert (rows[:, 4:] == -1).all() and np.isinf(distances[:, 4:]).all()
    assert (np.sort(rows[:, :4], axis=1) == np.arange(4)).all()
    distances, rows = small.query_knn(np.zeros((0, 3)), 3)
    assert distances.shape == rows.shape == (0, 3)
    for k in (0, 2.5):
        with pytest.raises(InputError, match="k must be an integer"):
            small.query_knn(queries, k)

def test_kdtree_build_returns_a_new_built_index():
    index = regpipe.create("index", "small-gicp-kdtree(num_threads=1)")
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(200, 3)) + 5.0
    built_a, built_b = index.build(a), index.build(b)
    assert repr(index) == "SmallGICPKDTreeIndex(num_threads=1)" and not hasattr(index, "query")
    assert (built_a.index, built_a.targets, built_b.targets) == (index, 300, 200)
    queries = rng.normal(size=(50, 3))
    for built, targets in ((built_a, a), (built_b, b)):
        reference = regpipe.create("index", "kdtree").build(targets).query(queries)
        np.testing.assert_array_equal(built.query(queries)[1], reference[1])


def test_kdtree_errors():
    index = regpipe.create("index", "small-gicp-kdtree(num_threads=1)")
    with pytest.raises(InputError, match="N x 3"):
        index.build(np.zeros((4, 2)))
    with pytest.raises(InputError, match="small-gicp-kdtree build: the target has no points"):
        index.build(np.zeros((0, 3)))
    with pytest.raises(InputError, match="max_distance"):
        index.build(np.zeros((4, 3))).query(np.zeros((1, 3)), max_distance=0.0)


def test_regpipe_icp_on_the_small_gicp_kdtree_matches_it_on_its_own_kdtree(small_pair):
    source, target, truth = small_pair
    ours = regpipe.Pipeline(index="small-gicp-kdtree", registrar="icp(max_iterations=100)").run(source, target)
    reference = regpipe.Pipeline(index="kdtree", registrar="icp(max_iterations=100)").run(source, target)
    assert ours.result.iterations == reference.result.iterations
    np.testing.assert_allclose(ours.result.transform.matrix, reference.result.transform.matrix, atol=1e-12)


def test_voxel_sampler_keeps_the_centroid_of_each_origin_aligned_voxel(bunny):
    size = 0.004
    out = regpipe.create("sampler", f"small-gicp-voxel(size={size})").sample(bunny, np.random.default_rng(0))
    cells = np.floor(bunny.points / size).astype(np.int64)
    _, voxel = np.unique(cells, axis=0, return_inverse=True)
    voxel = voxel.ravel()
    counts = np.bincount(voxel)
    expected = np.stack([np.bincount(voxel, weights=bunny.points[:, j]) for j in range(3)], axis=1) / counts[:, None]
    assert len(out) == len(expected)
    np.testing.assert_allclose(np.unique(out.points, axis=0), np.unique(expected, axis=0), atol=1e-12)
    again = regpipe.create("sampler", f"small-gicp-voxel(size={size})").sample(bunny, np.random.default_rng(1))
    np.testing.assert_array_equal(again.points, out.points)  # one thread by default: repeatable


def test_registrars_share_regpipes_parameter_names_and_report_iterations(small_pair):
    icp = {p.name for p in regpipe.default_registry().lookup("registrar", "icp").component.params}
    source, target, truth = small_pair
    for name in REGISTRARS:
        params = {p.name: p.default for p in regpipe.default_registry().lookup("registrar", name).component.params}
        assert {"max_correspondence_distance", "max_iterations"} <= icp & set(params)
        assert params["num_threads"] is None  # all cores
        full = regpipe.create("registrar", name).register(source, target, RigidTransform.identity(), None)
        assert angle_to(truth, full) < 0.05, name
        assert full.converged and full.stop_reason == "small-motion" and full.iterations >= 1
        one = regpipe.create("registrar", f"{name}(max_iterations=1)").register(
            source, target, RigidTransform.identity(), None)
        assert (one.iterations, one.converged, one.stop_reason) == (1, False, "max-iterations"), name
        assert angle_to(truth, one) > angle_to(truth, full)


def test_no_correspondences_within_the_bound_is_reported(small_pair):
    source, target, _ = small_pair
    for name in ("small-gicp-icp", "small-gicp-vgicp"):
        result = regpipe.create("registrar", f"{name}(max_correspondence_distance=1e-9)").register(
            source, target, RigidTransform.identity(), None)
        assert result.stop_reason == "too-few-correspondences" and not result.converged
        assert result.fitness == 0.0
        np.testing.assert_array_equal(result.transform.matrix, np.eye(4))


def test_fitness_and_rmse_are_measured_at_the_result_as_scipy_measures_them(small_pair):
    source, target, truth = small_pair
    half = target.select(np.flatnonzero(target.points[:, 0] < np.median(target.points[:, 0])))  # partial overlap
    bound = 0.004
    result = regpipe.create("registrar", f"small-gicp-gicp(max_correspondence_distance={bound})").register(
        source, half, truth, None)
    distances, _ = cKDTree(half.points).query(result.transform.apply(source.points), distance_upper_bound=bound)
    inliers = distances[np.isfinite(distances)]
    assert 0.3 < result.fitness < 0.8
    assert result.fitness == pytest.approx(len(inliers) / len(source), abs=1e-12)
    assert result.inlier_rmse == pytest.approx(np.sqrt(np.mean(inliers**2)), rel=1e-9)


def test_vgicp_default_voxel_is_two_percent_of_the_target_diagonal(small_pair):
    source, target, _ = small_pair
    default = regpipe.create("registrar", "small-gicp-vgicp(num_threads=1)").register(
        source, target, RigidTransform.identity(), None)
    explicit = regpipe.create(
        "registrar", f"small-gicp-vgicp(num_threads=1, voxel_resolution={0.02 * target.diagonal!r})"
    ).register(source, target, RigidTransform.identity(), None)
    other = regpipe.create(
        "registrar", f"small-gicp-vgicp(num_threads=1, voxel_resolution={0.03 * target.diagonal!r})"
    ).register(source, target, RigidTransform.identity(), None)
    np.testing.assert_array_equal(default.transform.matrix, explicit.transform.matrix)
    assert not np.array_equal(default.transform.matrix, other.transform.matrix)


@pytest.mark.parametrize("spec", ["small-gicp-kdtree(num_threads=1000000)", "small-gicp-icp(num_threads=2000)",
                                  "small-gicp-voxel(size=1, num_threads=1025)"])
def test_absurd_thread_counts_are_refused_before_small_gicp_sees_them(spec):
    kind = "index" if "kdtree" in spec else "sampler" if "voxel" in spec else "registrar"
    with pytest.raises(SpecError, match="'num_threads' must be <= 1024"):
        regpipe.create(kind, spec)


def test_voxel_grid_beyond_small_gicps_coordinate_range_is_refused():
    cloud = PointCloud(np.random.default_rng(0).random((50, 3)) * 1e7)
    with pytest.raises(InputError, match=r"small_gicp's voxel coordinates reach 2\^20"):
        regpipe.create("sampler", "small-gicp-voxel(size=1.0)").sample(cloud, np.random.default_rng(0))


# the role contracts (regpipe.testing) ----------------------------------------------------------------------
@pytest.mark.parametrize("spec", REGISTRARS)
def test_registrars_keep_the_contract(spec):
    check_registrar(spec)


def test_sampler_and_index_keep_the_contract():
    check_sampler("small-gicp-voxel(size=0.004)")
    check_index("small-gicp-kdtree")


def test_small_gicps_own_warnings_go_to_notes_not_to_stderr(tmp_path):
    np.savetxt(tmp_path / "four.xyz", np.random.default_rng(0).random((4, 3)))
    done = run_cli("run", str(tmp_path / "four.xyz"), str(tmp_path / "four.xyz"), "--registrar", "small-gicp-gicp",
                   "--json", env=only_plugin(PLUGIN))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    notes = json.loads(done.stdout)["notes"]
    assert "small_gicp said: warning: target point cloud is too small. |target|=4" in notes


def test_vgicp_far_apart_clouds_are_not_converged():
    """No voxel of the map near the source: small_gicp pairs nothing and says 'converged'; the adapter does not."""
    cloud = regpipe.datasets.load("stanford-bunny").select(np.arange(0, 35947, 5))
    far = cloud.transformed(RigidTransform.from_rotvec([0, 0, 0], [1e5, 0, 0]))
    result = regpipe.create("registrar", "small-gicp-vgicp").register(cloud, far, RigidTransform.identity(), None)
    assert result.stop_reason == "too-few-correspondences" and not result.converged
    assert np.array_equal(result.transform.matrix, np.eye(4))


def test_vgicp_voxels_too_fine_for_the_coordinates_are_refused():
    cloud = regpipe.datasets.load("stanford-bunny").select(np.arange(0, 35947, 5))
    with pytest.raises(regpipe.InputError, match="overflow small_gicp's 32-bit grid"):
        regpipe.create("registrar", "small-gicp-vgicp(voxel_resolution=1e-300)").register(
            cloud, cloud, RigidTransform.identity(), None)
