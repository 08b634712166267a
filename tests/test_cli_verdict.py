"""`regpipe run` with ground truth says whether the estimate met the success thresholds (bench.success's)."""

import json

import pytest

import regpipe
from regpipe.bench.config import Success
from regpipe.cli.parser import build_parser
from regpipe.cli.run import _shown

from regpipe.testing import run_cli

BUNNY = "dataset:stanford-bunny"
SCANS = "dataset:stanford-bunny-scans/"
CHEAP = ("--sampler", "random(n=2000)", "--registrar", "icp(max_iterations=3)")  # a local registrar, a few ms


@pytest.mark.slow
def test_a_recovered_transform_is_ok(moved_bunny):
    folder, _ = moved_bunny
    args = ("run", BUNNY, str(folder / "moved.ply"), "--registrar", "icp(max_iterations=100)",
            "--ground-truth", str(folder / "truth.txt"))
    done = run_cli(*args, "--fail-on-miss")
    assert done.returncode == 0, done.stderr
    verdict = [line for line in done.stdout.splitlines() if line.startswith(("OK", "FAILED"))]
    assert len(verdict) == 1 and verdict[0].startswith("OK: rotation error ")
    assert "deg < 1 deg (started 15 deg off)" in verdict[0] and "% < 1% of the diagonal" in verdict[0]
    assert "hint" not in done.stdout
    data = json.loads(run_cli(*args, "--json").stdout)
    assert data["success"] is True and data["time_to_accuracy_s"] is not None
    assert data["initial_rotation_deg"] == pytest.approx(15.0)
    assert data["overlap"] is None


@pytest.mark.slow
def test_a_far_start_fails_with_a_hint_and_exits_0_unless_asked():
    args = ("run", SCANS + "bun180", SCANS + "bun000", *CHEAP)
    done = run_cli(*args)
    assert done.returncode == 0, done.stderr  # a registration that misses is a result, not an error
    lines = done.stdout.splitlines()
    start = regpipe.datasets.relative_pose("bun180", "bun000").angle_deg
    failed = next(line for line in lines if line.startswith("FAILED"))
    assert failed.startswith("FAILED: rotation error ") and "(limit 1 deg, started 180 deg off)" in failed
    assert "% of the diagonal (limit 1%)" in failed
    hint = next(line for line in lines if line.startswith("hint:"))  # the start first: more iterations won't do
    assert hint == ("hint: the start is 180 deg off; a local registrar needs a start near the answer: "
                    "add a coarse stage (--coarse fpfh-gnc) or give --init")
    done = run_cli(*args, "--json", "--fail-on-miss")
    assert done.returncode == 1, done.stderr
    data = json.loads(done.stdout)  # the record is still written
    assert data["success"] is False and data["time_to_accuracy_s"] is None
    assert data["initial_rotation_deg"] == pytest.approx(start)
    assert run_cli(*args, "--fail-on-miss").returncode == 1


@pytest.mark.slow
def test_the_threshold_flags_decide():
    done = run_cli("run", SCANS + "bun180", SCANS + "bun000", *CHEAP, "--success-rotation-deg", "179.99",
                   "--success-translation-rel", "1", "--fail-on-miss")
    assert done.returncode == 0, done.stderr
    assert "OK: rotation error " in done.stdout and "deg < 179.99 deg" in done.stdout
    assert "% < 100% of the diagonal" in done.stdout and "hint" not in done.stdout


@pytest.mark.slow
def test_no_ground_truth_no_verdict(moved_bunny):
    folder, _ = moved_bunny
    args = ("run", BUNNY, str(folder / "moved.ply"), *CHEAP)
    done = run_cli(*args)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert not any(line.startswith(("OK", "FAILED")) for line in lines)
    # what the run itself shows may still be hinted at (its iteration limit), not what needs the truth (the start)
    hints = [line for line in lines if line.startswith("hint")]
    assert all("iteration limit" in h for h in hints) and not any("deg off" in h for h in hints)
    data = json.loads(run_cli(*args, "--json").stdout)
    assert data["success"] is None and data["initial_rotation_deg"] is None and data["time_to_accuracy_s"] is None


def test_fail_on_miss_without_ground_truth_is_a_user_error(moved_bunny, run_main):
    folder, _ = moved_bunny
    refused = run_main("run", BUNNY, str(folder / "moved.ply"), *CHEAP, "--fail-on-miss")
    assert refused.returncode == 2 and refused.stdout == ""
    assert refused.stderr.startswith("regpipe: error: --fail-on-miss needs ground truth")


@pytest.mark.slow
def test_init_is_the_start_the_verdict_reports(moved_bunny):
    folder, _ = moved_bunny
    done = run_cli("run", BUNNY, str(folder / "moved.ply"), *CHEAP, "--init", str(folder / "truth.txt"),
                   "--ground-truth", str(folder / "truth.txt"), "--json")
    data = json.loads(done.stdout)
    assert data["initial_rotation_deg"] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.slow
def test_a_coarse_stage_shows_its_own_error_and_no_hint():
    done = run_cli("run", SCANS + "bun045", SCANS + "bun000", "--sampler", "voxel(size=0.003)",
                   "--coarse", "fpfh-gnc", "--registrar", "icp(max_correspondence_distance=0.01)")
    assert done.returncode == 0, done.stderr
    verdict = next(line for line in done.stdout.splitlines() if line.startswith(("OK", "FAILED")))
    assert "started 34.3 deg off, " in verdict and "% after the coarse stage)" in verdict
    assert "hint" not in done.stdout


@pytest.mark.parametrize("flag", ["--success-rotation-deg", "--success-translation-rel"])
@pytest.mark.parametrize("value, reason", [("0", "must be a finite number > 0, got 0"),
                                           ("-1", "must be a finite number > 0, got -1"),
                                           ("inf", "must be a finite number > 0, got inf"),
                                           ("nan", "must be a finite number > 0, got nan"),
                                           ("one", "expected a number, got 'one'")])
def test_bad_thresholds_are_usage_errors_naming_the_flag(flag, value, reason, tmp_path, run_main):
    done = run_main("run", BUNNY, BUNNY, flag, value, cwd=tmp_path)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [f"regpipe: error: argument {flag}: {reason} (see `regpipe run --help`)"]


def test_the_defaults_are_bench_success():
    args = build_parser().parse_args(["run", "a.ply", "b.ply"])
    assert (args.success_rotation_deg, args.success_translation_rel) == (Success().rotation_deg,
                                                                        Success().translation_rel)


@pytest.mark.parametrize("value, limit, text", [(0.0654, 1.0, "0.0654"), (170.2, 1.0, "170"),
                                                (0.99996, 1.0, "0.99996"), (1.00004, 1.0, "1.00004"),
                                                (1.0, 1.0, "1")])
def test_numbers_are_shown_on_their_side_of_the_limit(value, limit, text):
    assert _shown(value, limit) == text
