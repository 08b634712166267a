"""regpipe-kiss-matcher: regpipe.testing's adapter suite (listing, contract, the CLI, a broken library), then what
is this adapter's own: a global method's answers, its scale handling and failures."""

import numpy as np
import pytest

import regpipe
from regpipe import InputError, PointCloud, RigidTransform, SpecError
from regpipe.testing import angle_to, cli, only_plugin, rotated
from regpipe.testing.adapters import (
    AdapterSuite, assert_scores_on_half_the_target, bunny, moved_pair, parameter_defaults)

TURN = 120.0  # degrees: far beyond what a local method recovers


def register(spec: str, source, target, initial=None):
    return regpipe.create("registrar", spec).register(source, target, initial or RigidTransform.identity(), None)


def turned_pair():
    """Voxel-sampled bunny and its copy turned by 120 degrees, for quick in-process registrations (shared)."""
    return moved_pair("voxel(size=0.003)", TURN)


def test_the_parameters_and_their_defaults():
    assert parameter_defaults("registrar", "kiss-matcher") == {
        "voxel_size": None, "voxel_size_rel": 0.01, "use_quatro": False, "thr_linearity": 1.0, "num_max_corr": 5000,
        "normal_r_gain": 3.0, "fpfh_r_gain": 5.0, "robin_noise_bound_gain": 1.0, "solver_noise_bound_gain": 0.75,
        "max_correspondence_distance": None}


def test_turned_copy_is_recovered_whatever_the_initial_transform():
    source, target, truth = turned_pair()
    result = register("kiss-matcher", source, target)
    assert angle_to(truth, result) < 2.0 and result.converged and result.fitness > 0.99
    assert np.linalg.norm(result.transform.translation - truth.translation) < 0.01 * target.diagonal
    wrong_start = register("kiss-matcher", source, target, rotated(-40.0, 0.1, target.diagonal))
    assert angle_to(truth, wrong_start) < 2.0  # a global method: `initial` is ignored


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_any_scale_registers_the_same(scale):
    """The library refuses voxels under 5 mm and clamps noise bounds at 1 m; the adapter works in voxel units."""
    source, target, truth = turned_pair()
    small_source = PointCloud(source.points * scale)
    small_target = PointCloud(target.points * scale)
    result = register("kiss-matcher", small_source, small_target)
    expected = RigidTransform.from_rotation_translation(truth.rotation, truth.translation * scale)
    assert angle_to(expected, result) < 2.0
    assert np.linalg.norm(result.transform.translation - expected.translation) < 0.01 * small_target.diagonal


def test_fitness_and_rmse_are_measured_at_the_result_as_scipy_measures_them():
    source, target, _ = turned_pair()
    assert_scores_on_half_the_target("kiss-matcher", source, target)  # global: no initial transform needed


def test_too_few_points_fail_cleanly():
    """Where KISS-Matcher would find next to no features (it crashes the process on those), a clear failure."""
    sparse = PointCloud(np.random.default_rng(0).random((200, 3)) * 100.0)
    for source, target, spec in ((sparse, sparse, "kiss-matcher(voxel_size=1.0)"),
                                 (bunny(), bunny(), "kiss-matcher(voxel_size=0.1)")):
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


@pytest.mark.parametrize("params", ["thr_linearity=0.01", "fpfh_r_gain=1e-300", "fpfh_r_gain=0.25",
                                    "robin_noise_bound_gain=1e-50, solver_noise_bound_gain=1e-50",
                                    "solver_noise_bound_gain=1e-50"])
def test_parameters_that_crash_kiss_matcher_are_refused(params):
    # each of these crashed the process (SIGSEGV or SIGABRT) on the Bunny though the old validators accepted it
    with pytest.raises(SpecError, match=r"must be >= [0-9e.-]+ \(smaller values crash KISS-Matcher\)"):
        regpipe.create("registrar", f"kiss-matcher({params})")


@pytest.mark.parametrize("params", ["thr_linearity=0.1", "fpfh_r_gain=1.0",
                                    "robin_noise_bound_gain=1e-3, solver_noise_bound_gain=1e-3"])
def test_the_smallest_accepted_parameters_run(params):
    # in a child: were a bound too low, the crash must not take the test session with it
    import subprocess
    import sys

    code = ("import regpipe; from regpipe import datasets, Pipeline; "
            "s, t = (datasets.load(f'stanford-bunny-scans/{n}') for n in ('bun045', 'bun000')); "
            f"print(Pipeline(registrar='kiss-matcher({params})').run(s, t).result.stop_reason)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, (done.returncode, done.stderr[-500:])
    assert done.stdout.strip() in ("solved", "no-solution", "too-few-points")


def test_a_target_that_spans_no_space_is_an_input_error():
    same = PointCloud(np.ones((40, 3)))
    with pytest.raises(InputError, match="spans no space"):
        register("kiss-matcher", same, same)


# regpipe.testing's adapter suite: listing, contracts, the CLI, a broken library (last, as the contract checks were)
class TestKISSMatcherAdapter(AdapterSuite):
    plugin = "kiss-matcher"  # the entry-point name
    distribution = "regpipe-kiss-matcher"
    components = {("registrar", "kiss-matcher")}
    registrars = ["kiss-matcher"]  # exact copy recovered, degenerate clouds handled
    cli_registrars = ["kiss-matcher"]
    cli_angle_deg = TURN
    cli_rotation_limit_deg = 2.0
    cli_translation_limit_rel = 0.01
    library = ("kiss_matcher", 'ImportError("libtbb.so.12: cannot open shared object file: No such file or directory")')
    broken_error = "ImportError: libtbb.so.12: cannot open shared object file: No such file or directory"

    def extra_commands(self, folder):
        run = ("run", "dataset:stanford-bunny", str(folder / "target.npy"), "--ground-truth", str(folder / "truth.txt"))
        return {"tiny voxel": cli(*run, "--registrar", "kiss-matcher(voxel_size=1e-9)", "--json",
                                  env=only_plugin(self.plugin))}

    def check_cli_report(self, name, report):
        assert report["fitness"] > 0.99  # and nothing of the library's on stdout: the report parsed
        assert report["converged"] is True and report["stop_reason"] == "solved"
        assert report["iterations"] is None and report["history"] == []
        assert "feature matches" in report["notes"] and "final inliers" in report["notes"]

    @pytest.mark.slow
    def test_voxel_size_that_would_overflow_the_grid_is_a_one_line_error(self, cli_runs):
        done = cli_runs["tiny voxel"]  # in a process of its own: the library would crash it
        assert done.returncode == 2, (done.returncode, done.stderr[-500:])
        assert done.stdout == ""
        assert "overflow KISS-Matcher's 32-bit grid" in done.stderr and len(done.stderr.strip().splitlines()) == 1
