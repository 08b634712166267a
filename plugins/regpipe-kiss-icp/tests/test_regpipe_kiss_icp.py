"""regpipe-kiss-icp: the registrar through the CLI, its defaults and scores, its broken-library report."""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

import regpipe
from regpipe import PointCloud, RigidTransform, SpecError
from regpipe.testing import (
    moved_bunny_files,
    angle_to,
    check_registrar,
    cli,
    installed_components,
    listing,
    only_plugin,
    rotated,
    run_all,
    shadowing,
)

PLUGIN = "kiss-icp"  # the entry-point name
DISTRIBUTION = "regpipe-kiss-icp"
COMPONENTS = {("registrar", "kiss-icp")}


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
    truth, _, _ = moved_bunny_files(folder)
    return run_all({
        "run": cli("run", "dataset:stanford-bunny", str(folder / "target.npy"), "--registrar", "kiss-icp",
                   "--ground-truth", str(folder / "truth.txt"), "--json", env=only_plugin(PLUGIN)),
        "plugins": cli("plugins", "--json", env=only_plugin(PLUGIN)),
        "broken": cli("plugins", "--json", env=shadowing(
            folder / "shadow", "kiss_icp", "ModuleNotFoundError(\"No module named 'pydantic'\", name='pydantic')")),
    })


@pytest.fixture(scope="module")
def small_pair(bunny):
    """Voxel-sampled bunny and its moved copy, for quick in-process registrations."""
    source = regpipe.create("sampler", "voxel(size=0.003)").sample(bunny, np.random.default_rng(0))
    truth = rotated(15.0, 0.02, bunny.diagonal)
    return source, source.transformed(truth), truth


# the CLI ------------------------------------------------------------------------
def test_plugins_lists_the_registrar_ok_with_its_parameters(cli_results):
    rows = {(r["kind"], r["name"]): r for r in listing(cli_results["plugins"])}
    row = rows[("registrar", "kiss-icp")]
    assert (row["status"], row["distribution"], row["version"], row["plugin"]) == ("ok", DISTRIBUTION, "0.1.0", PLUGIN)
    assert {q["name"]: q["default"] for q in row["parameters"]} == {
        "voxel_size": None, "max_points_per_voxel": 20, "max_correspondence_distance": None, "kernel": None,
        "max_iterations": 500, "convergence_criterion": 1e-4, "num_threads": None}
    assert all(q["doc"] for q in row["parameters"])  # every parameter documented


def test_registrar_aligns_the_moved_bunny_through_the_cli(cli_results):
    done = cli_results["run"]
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["rotation_error_deg"] < 0.5
    assert report["translation_error_rel"] < 1e-3
    assert report["fitness"] == 1.0
    assert report["iterations"] is None and report["stop_reason"] == "not-reported" and report["history"] == []
    assert "iteration count" in report["notes"] and "history" in report["notes"]


def test_broken_kiss_icp_leaves_everything_else_loaded(cli_results):
    everything = installed_components()
    assert COMPONENTS <= everything
    rows = listing(cli_results["broken"])
    assert {(r["kind"], r["name"]) for r in rows if r["status"] == "ok"} == everything - COMPONENTS
    broken = [r for r in rows if r["status"] == "broken" and r["name"] == PLUGIN]
    assert [(r["distribution"], r["error"]) for r in broken] == [
        (DISTRIBUTION, "ModuleNotFoundError: No module named 'pydantic'")]


# the registrar in process ------------------------------------------------------------
def test_defaults_are_the_documented_multiples_of_the_target_diagonal(small_pair):
    source, target, truth = small_pair
    voxel = 0.01 * target.diagonal
    default = register("kiss-icp(num_threads=1)", source, target)
    explicit = register(f"kiss-icp(num_threads=1, voxel_size={voxel!r}, max_correspondence_distance={6 * voxel!r}, "
                        f"kernel={2 * voxel!r})", source, target)
    np.testing.assert_array_equal(default.transform.matrix, explicit.transform.matrix)
    assert angle_to(truth, default) < 0.5
    coarser = register(f"kiss-icp(num_threads=1, voxel_size={2 * voxel!r})", source, target)
    assert not np.array_equal(default.transform.matrix, coarser.transform.matrix)


def test_max_iterations_reaches_kiss_icp(small_pair):
    source, target, truth = small_pair
    assert angle_to(truth, register("kiss-icp(max_iterations=1)", source, target)) > 1.0
    assert angle_to(truth, register("kiss-icp", source, target)) < 0.5


def test_fitness_and_rmse_are_measured_at_the_result_as_scipy_measures_them(small_pair):
    source, target, truth = small_pair
    half = target.select(np.flatnonzero(target.points[:, 0] < np.median(target.points[:, 0])))  # partial overlap
    bound = 0.004
    result = register(f"kiss-icp(max_correspondence_distance={bound})", source, half, truth)
    distances, _ = cKDTree(half.points).query(result.transform.apply(source.points), distance_upper_bound=bound)
    inliers = distances[np.isfinite(distances)]
    assert 0.3 < result.fitness < 0.8
    assert result.fitness == pytest.approx(len(inliers) / len(source), abs=1e-12)
    assert result.inlier_rmse == pytest.approx(np.sqrt(np.mean(inliers**2)), rel=1e-9)


def test_no_correspondences_within_the_bound_is_reported(small_pair):
    source, target, _ = small_pair
    far = target.transformed(RigidTransform.from_rotvec([0.0, 0.0, 0.0], [10 * target.diagonal, 0.0, 0.0]))
    result = register("kiss-icp", source, far)
    assert result.stop_reason == "too-few-correspondences" and not result.converged and result.fitness == 0.0
    np.testing.assert_array_equal(result.transform.matrix, np.eye(4))


def test_parameters_are_checked():
    with pytest.raises(SpecError, match="voxel_size"):
        regpipe.create("registrar", "kiss-icp(voxel_size=0)")
    with pytest.raises(SpecError, match="max_points_per_voxel"):
        regpipe.create("registrar", "kiss-icp(max_points_per_voxel=0)")


def test_absurd_thread_count_is_refused():
    with pytest.raises(SpecError, match="'num_threads' must be <= 1024"):
        regpipe.create("registrar", "kiss-icp(num_threads=100000)")


def test_registrar_keeps_the_contract():
    check_registrar("kiss-icp")  # regpipe.testing: exact copy recovered, degenerate clouds handled


# parameters KISS-ICP would crash on ------------------------------------------
@pytest.mark.parametrize("params, message", [
    ("voxel_size=1e-200", "overflow KISS-ICP's 32-bit grid"),  # voxel indices past int32: SIGABRT before
    ("voxel_size=1e300", "larger than the whole target"),  # one voxel: NaN pose, a Sophus abort on stdout
    ("kernel=1e300", "kernel 1e+300 is too large"),
    ("max_correspondence_distance=1e200", "max_correspondence_distance 1e+200 is too large"),
])
def test_parameters_that_would_crash_the_library_are_one_line_errors(params, message):
    scans = ["dataset:stanford-bunny-scans/bun045", "dataset:stanford-bunny-scans/bun000"]
    done = run_all({"run": cli("run", *scans, "--registrar", f"kiss-icp({params})", "--json")})["run"]
    assert done.returncode == 2, (done.returncode, done.stderr[-500:])
    assert done.stdout == ""  # nothing on stdout: --json output is never corrupted
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
