import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import regpipe

from regpipe.testing import run_cli

BUNNY = "dataset:stanford-bunny"
QUICK = str(Path(__file__).parents[1] / "examples" / "quick.toml")


@pytest.mark.slow
def test_run_with_a_coarse_stage_reports_both(moved_bunny):
    folder, truth = moved_bunny
    done = run_cli("run", BUNNY, str(folder / "moved.ply"), "--coarse", "icp(max_iterations=2)",
                   "--registrar", "icp(max_iterations=100)", "--ground-truth", str(folder / "truth.txt"), "--json")
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    coarse = data["coarse"]
    assert coarse["stop_reason"] == "max-iterations" and coarse["rotation_error_deg"] > data["rotation_error_deg"]
    assert data["rotation_error_deg"] < 1e-4 and data["timings"]["coarse_s"] > 0
    total = sum(data["timings"][k] for k in ("sample_s", "index_build_s", "scale_s", "coarse_s", "register_s"))
    assert data["timings"]["total_s"] == pytest.approx(total, rel=1e-6, abs=1e-6)
    # the fine registrar started where the coarse stage ended
    start = np.array(data["history"][0]["rotation_error_deg"])
    assert start == pytest.approx(coarse["rotation_error_deg"], rel=1e-9)
    table = run_cli("run", BUNNY, str(folder / "moved.ply"), "--coarse", "icp(max_iterations=2)",
                    "--ground-truth", str(folder / "truth.txt"))
    assert "coarse stage" in table.stdout and "sample / index / coarse / register / total" in table.stdout


def test_an_unknown_coarse_registrar_is_a_user_error(moved_bunny, run_main):
    folder, _ = moved_bunny
    bad = run_main("run", BUNNY, str(folder / "moved.ply"), "--coarse", "voxl")
    assert bad.returncode == 2 and "coarse: unknown registrar 'voxl'" in bad.stderr


@pytest.mark.slow
def test_run_recovers_a_known_transform(moved_bunny, tmp_path):
    folder, truth = moved_bunny
    aligned = tmp_path / "aligned.ply"
    done = run_cli("run", BUNNY, str(folder / "moved.ply"), "--registrar", "icp(max_iterations=100)",
                   "--ground-truth", str(folder / "truth.txt"), "--output", str(aligned), "--json")
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert {"transform", "converged", "iterations", "stop_reason", "fitness", "inlier_rmse", "rotation_error_deg",
            "translation_error", "translation_error_rel", "timings", "history"} <= set(data)
    assert set(data["timings"]) == {"sample_s", "index_build_s", "register_s", "total_s", "warmup_s", "coarse_s",
                                    "scale_s"}
    assert data["timings"]["coarse_s"] is None and data["coarse"] is None  # no coarse stage
    assert data["rotation_error_deg"] < 1e-4
    assert data["converged"] is True
    np.testing.assert_allclose(np.array(data["transform"]), truth.matrix, atol=1e-9)
    assert len(data["history"]) == data["iterations"] + 1
    first = data["history"][0]
    assert set(first) == {"iteration", "elapsed_s", "rmse", "fitness", "correspondences",
                          "rotation_error_deg", "translation_error", "translation_error_rel"}
    assert first["rotation_error_deg"] == pytest.approx(15.0)
    target = regpipe.read_cloud(folder / "moved.ply")
    np.testing.assert_allclose(regpipe.read_cloud(aligned).points, target.points, atol=1e-9)


@pytest.mark.slow
def test_run_on_bunny_scans_uses_bun_conf():
    done = run_cli("run", "dataset:stanford-bunny-scans/bun045", "dataset:stanford-bunny-scans/bun000",
                   "--sampler", "voxel(size=0.003)", "--registrar", "icp(max_correspondence_distance=0.01)",
                   "--json")
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    # ground truth came from bun.conf: the initial error is the scans' 34 degree relative pose
    assert data["history"][0]["rotation_error_deg"] == pytest.approx(
        regpipe.datasets.relative_pose("bun045", "bun000").angle_deg)
    assert data["rotation_error_deg"] < data["history"][0]["rotation_error_deg"]


@pytest.mark.slow
def test_run_without_ground_truth_reports_nulls_and_a_table(moved_bunny):
    folder, _ = moved_bunny
    done = run_cli("run", BUNNY, str(folder / "moved.ply"), "--sampler", "random(n=2000)", "--json")
    data = json.loads(done.stdout)
    assert data["rotation_error_deg"] is None and data["translation_error_rel"] is None
    assert data["history"][0]["rotation_error_deg"] is None  # the same keys as with ground truth
    table = run_cli("run", BUNNY, str(folder / "moved.ply"), "--sampler", "random(n=2000)")
    assert table.returncode == 0 and "stop reason" in table.stdout and "fitness" in table.stdout


@pytest.mark.slow
def test_init_file_is_the_starting_point(moved_bunny):
    folder, truth = moved_bunny
    done = run_cli("run", BUNNY, str(folder / "moved.ply"), "--init", str(folder / "truth.txt"),
                   "--ground-truth", str(folder / "truth.txt"), "--json")
    data = json.loads(done.stdout)
    assert data["history"][0]["rotation_error_deg"] < 1e-9


@pytest.mark.slow
def test_sample_writes_the_resampled_cloud(tmp_path):
    out = tmp_path / "voxel.ply"
    done = run_cli("sample", BUNNY, "--sampler", "voxel(size=0.005)", "--output", str(out), "--json")
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert data["input_points"] == 35947
    assert data["output_points"] == len(regpipe.read_cloud(out)) < 35947
    assert data["elapsed_s"] >= 0


@pytest.mark.slow
def test_datasets_lists_bundled_ones():
    done = run_cli("datasets", "--json")
    rows = {r["name"]: r for r in json.loads(done.stdout)}
    assert rows["stanford-bunny"]["available"] and rows["stanford-bunny"]["points"] == 35947
    assert len([n for n in rows if n.startswith("stanford-bunny-scans/")]) == 10
    assert rows["stanford-dragon"]["downloadable"]


@pytest.mark.slow
def test_plugins_lists_builtins_ok():
    rows = json.loads(run_cli("plugins", "--json").stdout)
    ok = {(r["kind"], r["name"]) for r in rows if r["status"] == "ok" and r["distribution"] == "regpipe"}
    assert {("sampler", "identity"), ("sampler", "random"), ("sampler", "voxel"), ("index", "kdtree"),
            ("index", "brute"), ("registrar", "icp")} <= ok


@pytest.mark.parametrize(
    "args, message",
    [
        (["run", BUNNY, BUNNY, "--index", "kdtre"], "unknown index 'kdtre'; known index names: brute, "),
        (["run", BUNNY, BUNNY, "--registrar", "icp(max_iteration=3)"],
         "has no parameter 'max_iteration'; accepted parameters: max_correspondence_distance"),
        (["run", BUNNY, BUNNY, "--sampler", "voxel(size=-1.0)"], "'size' must be a finite number > 0"),
        (["run", BUNNY, BUNNY, "--sampler", "voxel(size=eval('1'))"], "not a Python literal"),
        (["run", "missing.ply", BUNNY], "missing.ply: no such file"),
        (["run", "dataset:nope", BUNNY], "unknown dataset 'nope'; known datasets: stanford-bunny"),
        (["run", BUNNY, BUNNY, "--init", "missing.txt"], "missing.txt"),
        (["sample", BUNNY, "--sampler", "voxel(size=1.0)"], "--output"),
        (["frobnicate"], "invalid choice"),
        (["run", BUNNY, BUNNY, "--seed", "-1"], "argument --seed: must be >= 0"),
        (["bench", "examples/quick.toml", "--out", "q", "--workers", "0"], "argument --workers: must be >= 1"),
        (["sample", BUNNY, "--sampler", "random(n=5, seed=-1)", "--output", "o.ply"],
         "'seed' must be a non-negative integer or None, got -1"),
        (["sample", BUNNY, "--sampler", "random(n={[1]: 2})", "--output", "o.ply"], "not a Python literal"),
        (["sample", BUNNY, "--sampler", "surface(n=1000000000)", "--output", "o.ply"],
         "'n' must lie in [1, 100,000,000], got 1000000000"),
        (["sample", BUNNY, "--sampler", "voxel(size=1e-300)", "--output", "o.ply"], "voxel size 1e-300 is too small"),
        (["sample", BUNNY, "--sampler", "identity", "--output", "o.obj"], "o.obj: unknown cloud format '.obj'"),
        (["bench", QUICK, "--out", "q", "--scheduler", ""], "--scheduler needs --executor dask"),
        (["run", BUNNY, BUNNY, "--index", "kdtree(workers=0)"], "'workers' must be -1 (all cores) or 1..1024, got 0"),
        (["run", BUNNY, BUNNY, "--index", "delaunay(flat_tolerance=0.5)"], "'flat_tolerance' must be <= 0.001"),
    ],
)
def test_user_errors_exit_2_with_one_line(args, message, tmp_path, run_main):
    done = run_main(*args, cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("regpipe: error: ")
    assert message in lines[0]
    assert "Traceback" not in done.stderr


@pytest.mark.slow
def test_a_user_error_exits_2_with_one_line_from_the_process_too(tmp_path):
    """The exit status and the one line as the shell sees them (the cases above run in this process)."""
    done = run_cli("run", BUNNY, BUNNY, "--index", "kdtre", cwd=tmp_path)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.startswith("regpipe: error: unknown index 'kdtre'") and done.stderr.count("\n") == 1


def test_non_rigid_transform_file_is_a_user_error(tmp_path, run_main):
    np.savetxt(tmp_path / "scaled.txt", np.diag([2.0, 2.0, 2.0, 1.0]))
    done = run_main("run", BUNNY, BUNNY, "--ground-truth", str(tmp_path / "scaled.txt"))
    assert done.returncode == 2 and "not orthonormal" in done.stderr


def test_unwritable_output_is_a_user_error(tmp_path, run_main):
    done = run_main("sample", BUNNY, "--sampler", "identity", "--output", str(tmp_path))
    assert done.returncode == 2 and "cannot write" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("suffix", [".xyz", ".npy", ".csv"])
def test_sample_writes_the_format_its_output_suffix_names(tmp_path, suffix, run_main):
    out = tmp_path / f"some{suffix}"
    done = run_main("sample", BUNNY, "--sampler", "random(n=100)", "--output", str(out))
    assert done.returncode == 0, done.stderr
    assert len(regpipe.read_cloud(out)) == 100 and not out.read_bytes().startswith(b"ply")


def test_console_script_is_installed():
    script = shutil.which("regpipe")
    assert script is not None
