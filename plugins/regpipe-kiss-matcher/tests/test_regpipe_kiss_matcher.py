"""regpipe-kiss-matcher: the registrar through the CLI, its scale handling and failures, its broken-library report."""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

import regpipe
from regpipe import InputError, PointCloud, RigidTransform, SpecError
from regpipe.testing import (
    angle_to,
    check_registrar,
    cli,
    installed_components,
    listing,
    moved_bunny_files,
    only_plugin,
    rotated,
    run_all,
    shadowing,
)

PLUGIN = "kiss-matcher"  # the entry-point name
DISTRIBUTION = "regpipe-kiss-matcher"
COMPONENTS = {("registrar", "kiss-matcher")}
TURN = 120.0  # degrees: far beyond what a local method recovers


# helpers ----------------------------------------------------------------------
def register(spec: str, source, target, initial=None):
    return regpipe.create("registrar", spec).register(source, target, initial or RigidTransform.identity(), None)


@pytest.fixture(scope="module")
def bunny() -> PointCloud:
    return regpipe.datasets.load("stanford-bunny")


@pytest.fixture(scope="module")
def cli_results(bunny, tmp_path_factory):
    """Every CLI call of this module, run side by side once."""
    folder = tmp_path_factory.mktemp("pair")
    moved_bunny_files(folder, angle_deg=TURN)
    run = ("run", "dataset:stanford-bunny", str(folder / "target.npy"), "--ground-truth", str(folder / "truth.txt"))
    return run_all({
        "run": cli(*run, "--registrar", "kiss-matcher", "--json", env=only_plugin(PLUGIN)),
        "tiny-voxel": cli(*run, "--registrar", "kiss-matcher(voxel_size=1e-9)", "--json", env=only_plugin(PLUGIN)),
        "plugins": cli("plugins", "--json", env=only_plugin(PLUGIN)),
        "broken": cli("plugins", "--json", env=shadowing(
            folder / "shadow", "kiss_matcher",
            'ImportError("libtbb.so.12: cannot open shared object file: No such file or directory")')),
    })


@pytest.fixture(scope="module")
def turned_pair(bunny):
    """Voxel-sampled bunny and its copy turned by 120 degrees, for quick in-process registrations."""
    source = regpipe.create("sampler", "voxel(size=0.003)").sample(bunny, np.random.default_rng(0))
    truth = rotated(TURN, 0.02, bunny.diagonal)
    return source, source.transformed(truth), truth


# the CLI ------------------------------------------------------------------------
def test_plugins_lists_the_registrar_ok_with_its_parameters(cli_results):
    rows = {(r["kind"], r["name"]): r for r in listing(cli_results["plugins"])}
    row = rows[("registrar", "kiss-matcher")]
    assert (row["status"], row["distribution"], row["version"], row["plugin"]) == ("ok", DISTRIBUTION, "0.1.0", PLUGIN)
    assert {q["name"]: q["default"] for q in row["parameters"]} == {
        "voxel_size": None, "voxel_size_rel": 0.01, "use_quatro": False, "thr_linearity": 1.0, "num_max_corr": 5000,
        "normal_r_gain": 3.0, "fpfh_r_gain": 5.0, "robin_noise_bound_gain": 1.0, "solver_noise_bound_gain": 0.75,
        "max_correspondence_distance": None}
    assert all(q["doc"] for q in row["parameters"])  # every parameter documented


def test_registrar_aligns_the_bunny_turned_by_120_degrees_through_the_cli(cli_results):
    done = cli_results["run"]
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)  # nothing of the library's on stdout
    assert report["rotation_error_deg"] < 2.0
    assert report["translation_error_rel"] < 0.01
    assert report["fitness"] > 0.99
    assert report["converged"] is True and report["stop_reason"] == "solved"
    assert report["iterations"] is None and report["history"] == []
    assert "feature matches" in report["notes"] and "final inliers" in report["notes"]


def test_voxel_size_that_would_overflow_the_grid_is_a_one_line_error(cli_results):
    done = cli_results["tiny-voxel"]
    assert done.returncode == 2, (done.returncode, done.stderr[-500:])
    assert done.stdout == ""
    assert "overflow KISS-Matcher's 32-bit grid" in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_broken_kiss_matcher_leaves_everything_else_loaded(cli_results):
    everything = installed_components()
    assert COMPONENTS <= everything
    rows = listing(cli_results["broken"])
    assert {(r["kind"], r["name"]) for r in rows if r["status"] == "ok"} == everything - COMPONENTS
    broken = [r for r in rows if r["status"] == "broken" and r["name"] == PLUGIN]
    assert [(r["distribution"], r["error"]) for r in broken] == [
        (DISTRIBUTION, "ImportError: libtbb.so.12: cannot open shared object file: No such file or directory")]


# the registrar in process ------------------------------------------------------------
def test_turned_copy_is_recovered_whatever_the_initial_transform(turned_pair):
    source, target, truth = turned_pair
    result = register("kiss-matcher", source, target)
    assert angle_to(truth, result) < 2.0 and result.converged and result.fitness > 0.99
    assert np.linalg.norm(result.transform.translation - truth.translation) < 0.01 * target.diagonal
    wrong_start = register("kiss-matcher", source, target, rotated(-40.0, 0.1, target.diagonal))
    assert angle_to(truth, wrong_start) < 2.0  # a global method: `initial` is ignored


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_any_scale_registers_the_same(turned_pair, scale):
    """The library refuses voxels under 5 mm and clamps noise bounds at 1 m; the adapter works in voxel units."""
    source, target, truth = turned_pair
    small_source = PointCloud(source.points * scale)
    small_target = PointCloud(target.points * scale)
    result = register("kiss-matcher", small_source, small_target)
    expected = RigidTransform.from_rotation_translation(truth.rotation, truth.translation * scale)
    assert angle_to(expected, result) < 2.0
    assert np.linalg.norm(result.transform.translation - expected.translation) < 0.01 * small_target.diagonal


def test_fitness_and_rmse_are_measured_at_the_result_as_scipy_measures_them(turned_pair):
    source, target, truth = turned_pair
    half = target.select(np.flatnonzero(target.points[:, 0] < np.median(target.points[:, 0])))  # partial overlap
    bound = 0.004
    result = register(f"kiss-matcher(max_correspondence_distance={bound})", source, half)
    distances, _ = cKDTree(half.points).query(result.transform.apply(source.points), distance_upper_bound=bound)
    inliers = distances[np.isfinite(distances)]
    assert result.fitness == pytest.approx(len(inliers) / len(source), abs=1e-12)
    assert result.inlier_rmse == pytest.approx(np.sqrt(np.mean(inliers**2)), rel=1e-9)


def test_too_few_points_fail_cleanly(bunny):
    """Where KISS-Matcher would find next to no features (it crashes the process on those), a clear failure."""
    sparse = PointCloud(np.random.default_rng(0).random((200, 3)) * 100.0)
    for source, target, spec in ((sparse, sparse, "kiss-matcher(voxel_size=1.0)"),
                                 (bunny, bunny, "kiss-matcher(voxel_size=0.1)")):
        result = register(spec, source, target, rotated(10.0, 0.0, 1.0))
        assert result.stop_reason == "too-few-points" and not result.converged and result.fitness == 0.0
        np.testing.assert_array_equal(result.transform.matrix, np.eye(4))
        assert "needs at least 10" in result.notes


def test_parameters_are_checked():
    with pytest.raises(SpecError, match="voxel_size"):
        regpipe.create("registrar", "kiss-matcher(voxel_size=0)")
    with pytest.raises(SpecError, match="voxel_size_rel"):
        regpipe.create("registrar", "kiss-matcher(voxel_size_rel=2)")
    with pytest.raises(SpecError, match="must be <= robin_noise_bound_gain"):
        regpipe.create("registrar", "kiss-matcher(solver_noise_bound_gain=1.5)")
    with pytest.raises(SpecError, match="num_max_corr"):
        regpipe.create("registrar", "kiss-matcher(num_max_corr=0)")


def test_a_target_that_spans_no_space_is_an_input_error():
    same = PointCloud(np.ones((40, 3)))
    with pytest.raises(InputError, match="spans no space"):
        register("kiss-matcher", same, same)


def test_registrar_keeps_the_contract():
    check_registrar("kiss-matcher")  # regpipe.testing: exact copy recovered, degenerate clouds handled
