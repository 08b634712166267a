"""`regpipe run`'s hints follow the cause of a miss, and following one helps."""

import re

import numpy as np
import pytest

import regpipe
from regpipe import PointCloud, RigidTransform

SCANS = "dataset:stanford-bunny-scans/"


def hint_lines(done) -> list[str]:
    return [line for line in done.stdout.splitlines() if line.startswith("hint: ")]


def verdict(done) -> str:
    return next(line for line in done.stdout.splitlines() if line.startswith(("OK: ", "FAILED: "))).split(":")[0]


def test_an_iteration_limit_says_raise_it_and_raising_it_succeeds(run_main):
    done = run_main("run", f"{SCANS}bun045", f"{SCANS}bun000", "--registrar", "icp(max_iterations=5)")
    assert verdict(done) == "FAILED"
    (hint,) = hint_lines(done)
    assert "iteration limit (5)" in hint and 'icp(max_iterations=10)' in hint
    moved = float(re.search(r"still moved the points by [0-9.e+-]+ \(([0-9.e+-]+) point spacings\)", hint).group(1))
    assert moved > 0.1  # still moving: the limit, not the start, stopped it
    assert "coarse" not in hint
    longer = run_main("run", f"{SCANS}bun045", f"{SCANS}bun000", "--registrar", "icp(max_iterations=200)")
    assert verdict(longer) == "OK" and not hint_lines(longer)


def test_a_far_start_says_add_a_coarse_stage(run_main):
    done = run_main("run", f"{SCANS}bun090", f"{SCANS}bun000", "--registrar", "icp-plane")
    assert verdict(done) == "FAILED"
    assert any("the start is 90.2 deg off" in h and "--coarse fpfh-gnc" in h for h in hint_lines(done))


def test_a_plane_says_which_motion_is_free(run_main, tmp_path):
    u, v = np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 40))
    plane = PointCloud(np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)]))
    regpipe.write_cloud(tmp_path / "source.ply", plane)
    regpipe.write_cloud(tmp_path / "target.ply", plane.transformed(RigidTransform.from_rotvec([0, 0, 0], [0.01, 0, 0])))
    done = run_main("run", str(tmp_path / "source.ply"), str(tmp_path / "target.ply"), "--registrar", "icp-plane")
    assert done.returncode == 0
    (hint,) = hint_lines(done)
    assert " free" in hint and re.search(r"translation along|rotation about|screw", hint), hint


def test_a_coarse_voxel_finer_than_the_points_says_so(run_main, tmp_path, bunny):
    sparse = bunny.select(np.random.default_rng(0).choice(len(bunny), 400, replace=False))  # ~6 mm apart
    regpipe.write_cloud(tmp_path / "source.ply", sparse)
    regpipe.write_cloud(tmp_path / "target.ply", sparse.transformed(RigidTransform.from_rotvec([0, 0, 1.0])))
    done = run_main("run", str(tmp_path / "source.ply"), str(tmp_path / "target.ply"),
                    "--coarse", "fpfh-gnc(voxel_size=0.0005)")
    hints = hint_lines(done)
    assert any("too few features" in h and "point spacings" in h and "voxel_size=0.001" in h for h in hints), hints
    # left to choose its voxel, the coarse stage finds its features
    chosen = run_main("run", str(tmp_path / "source.ply"), str(tmp_path / "target.ply"), "--coarse", "fpfh-gnc",
                      "--json")
    import json

    record = json.loads(chosen.stdout)
    assert record["coarse"]["stop_reason"] != "too-few-correspondences"
    assert record["chosen"]["coarse"]["voxel_size"] >= 2 * record["chosen"]["spacing"] * 0.999


@pytest.mark.parametrize("word", ["OK"])
def test_a_success_prints_no_hint(run_main, word):
    done = run_main("run", f"{SCANS}bun045", f"{SCANS}bun000", "--registrar", "icp-plane")
    assert verdict(done) == word and not hint_lines(done)
