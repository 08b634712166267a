import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import regpipe
from regpipe import InputError, Pipeline, PointCloud, RigidTransform, SpecError
from regpipe.metrics import pose_error
from regpipe.record import RunRecord

from regpipe.testing import rotated


def register(source, target, spec="icp(max_iterations=100)", initial=None, index="kdtree"):
    icp = regpipe.create("registrar", spec)
    built = regpipe.create("index", index).build(target.points)
    return icp.register(source, target, initial or RigidTransform.identity(), built)


def test_recovers_15_degree_transform_of_bunny(bunny):
    truth = rotated(15.0, 0.02, bunny.diagonal, seed=1)
    result = register(bunny, bunny.transformed(truth))
    error = pose_error(result.transform, truth, bunny.diagonal)
    assert result.converged, result.stop_reason
    assert error.rotation_deg < 1e-6
    assert error.translation_rel < 1e-8


def test_agrees_with_a_plain_reference_loop(bunny):
    """Iteration by iteration, the same transforms as a textbook ICP built from scipy parts."""
    source = bunny.select(np.arange(0, len(bunny), 7))
    truth = rotated(20.0, 0.05, bunny.diagonal, seed=4)
    target = bunny.transformed(truth)
    limit = 0.05 * bunny.diagonal
    result = register(source, target, f"icp(max_iterations=8, max_correspondence_distance={limit})")
    tree = cKDTree(target.points)
    rotation, translation = np.eye(3), np.zeros(3)
    for record in result.history[1:]:
        now = source.points @ rotation.T + translation
        d, i = tree.query(now, distance_upper_bound=limit)
        keep = np.isfinite(d)
        a, b = now[keep], target.points[i[keep]]
        step, _ = Rotation.align_vectors(b - b.mean(0), a - a.mean(0))
        step_r = step.as_matrix()
        rotation, translation = step_r @ rotation, step_r @ translation + b.mean(0) - step_r @ a.mean(0)
        np.testing.assert_allclose(record.transform.rotation, rotation, atol=1e-9)
        np.testing.assert_allclose(record.transform.translation, translation, atol=1e-9)
    assert result.iterations == 8 and result.stop_reason == "max-iterations" and not result.converged


def test_history_is_complete_and_consistent(bunny):
    truth = rotated(10.0, 0.01, bunny.diagonal, seed=1)
    result = register(bunny, bunny.transformed(truth), "icp(max_correspondence_distance=inf)")  # every pair kept
    history = result.history
    assert [h.iteration for h in history] == list(range(result.iterations + 1))
    assert history[0].transform.matrix.tolist() == np.eye(4).tolist()
    assert history[-1].transform is result.transform
    assert all(a.elapsed_s <= b.elapsed_s for a, b in zip(history, history[1:]))
    assert result.fitness == history[-1].fitness == 1.0
    assert history[0].rmse > history[-1].rmse
    assert all(h.correspondences == len(bunny) for h in history)


def test_far_from_origin_registers_as_well(bunny):
    offset = RigidTransform.from_rotvec([0, 0, 0], [1e6, -2e6, 5e5])
    far = bunny.transformed(offset)
    # the same motion as at the origin, expressed in the far frame
    truth = offset @ rotated(15.0, 0.02, bunny.diagonal, seed=1) @ offset.inverse()
    result = register(far, far.transformed(truth))
    error = pose_error(result.transform, truth, bunny.diagonal, far.points.mean(axis=0))
    assert result.converged
    assert error.rotation_deg < 1e-6
    assert error.translation_rel < 1e-6


def test_starts_from_the_initial_transform(bunny):
    truth = rotated(40.0, 0.1, bunny.diagonal, seed=1)
    result = register(bunny, bunny.transformed(truth), "icp(max_iterations=5)", initial=truth)
    assert result.history[0].rmse < 1e-12
    assert result.converged and result.iterations <= 2
    assert pose_error(result.transform, truth, 1.0).rotation_deg < 1e-9


def test_no_correspondences_stops_without_nan(bunny):
    far_away = bunny.transformed(RigidTransform.from_rotvec([0, 0, 0], [10.0, 0, 0]))
    result = register(bunny, far_away, "icp(max_correspondence_distance=0.01)")
    assert not result.converged
    assert result.stop_reason == "too-few-correspondences"
    assert result.iterations == 0 and result.fitness == 0.0
    assert np.isfinite(result.transform.matrix).all()


def test_collinear_correspondences_stop_as_degenerate():
    line = PointCloud(np.outer(np.linspace(0, 1, 50), [1.0, 1.0, 0.0]))
    result = register(line, line.transformed(RigidTransform.from_rotvec([0, 0, 0], [0.01, 0, 0])))
    assert result.stop_reason == "degenerate-correspondences" and not result.converged
    assert "collinear" in result.notes
    assert np.isfinite(result.transform.matrix).all()


def test_identical_points_stop_as_degenerate():
    blob = PointCloud(np.ones((10, 3)))
    result = register(blob, blob)
    assert result.stop_reason == "degenerate-correspondences"


def test_called_directly_it_builds_its_own_index_and_needs_enough_points(bunny):
    icp = regpipe.create("registrar", "icp")
    truth = RigidTransform.from_rotvec([0.0, 0.0, 0.05])
    moved = bunny.transformed(truth)
    direct = icp.register(bunny.points, moved.points)  # arrays, no start, no index: the identity and a k-d tree
    piped = icp.register(bunny, moved, RigidTransform.identity(), regpipe.create("index", "kdtree").build(moved.points))
    np.testing.assert_array_equal(direct.transform.matrix, piped.transform.matrix)
    two = PointCloud(np.eye(3)[:2])
    with pytest.raises(InputError, match="at least 3"):
        register(two, bunny)


@pytest.mark.parametrize("spec", ["icp(max_iterations=0)", "icp(max_correspondence_distance=-1.0)",
                                  "icp(relative_rmse=-1e-3)", "icp(max_iterations=1.5)"])
def test_bad_parameters(spec):
    with pytest.raises(SpecError):
        regpipe.create("registrar", spec)


def test_brute_and_kdtree_give_the_same_registration(bunny):
    small = bunny.select(np.arange(0, len(bunny), 10))
    truth = rotated(15.0, 0.02, small.diagonal, seed=1)
    target = small.transformed(truth)
    a = register(small, target, "icp(max_iterations=15)", index="kdtree")
    b = register(small, target, "icp(max_iterations=15)", index="brute")
    np.testing.assert_allclose(a.transform.matrix, b.transform.matrix, atol=1e-12)


def test_pipeline_scores_against_ground_truth(bunny):
    truth = rotated(15.0, 0.02, bunny.diagonal, seed=1)
    report = Pipeline(registrar="icp(max_iterations=100)").run(bunny, bunny.transformed(truth), ground_truth=truth)
    assert report.error.rotation_deg < 1e-6
    assert report.history_errors[0].rotation_deg == pytest.approx(15.0)
    data = RunRecord.of(report).to_dict()
    assert data["rotation_error_deg"] == report.error.rotation_deg
    assert data["history"][0]["rotation_error_deg"] == pytest.approx(15.0)
    t = report.timings
    assert t.total_s >= t.register_s >= 0 and t.total_s >= t.sample_s + t.index_build_s


class StallingIndex:
    """A kd-tree whose query number ``stall_at`` (0 = the first) sleeps ``delay`` seconds first."""

    def __init__(self, points, stall_at, delay):
        self.inner = regpipe.create("index", "kdtree").build(points)
        self.stall_at, self.delay, self.queries = stall_at, delay, 0

    def query(self, points, max_distance=None, hint=None):
        import time

        if self.queries == self.stall_at:
            time.sleep(self.delay)
        self.queries += 1
        return self.inner.query(points, max_distance)


def test_time_budget_stops_after_the_iteration_that_passes_it(bunny):
    # Queries 0 and 1 take milliseconds, query 2 (iteration 2) sleeps past the budget: the stop comes
    # right after it, however loaded the machine (unless two small queries take over a second).
    source = bunny.select(np.arange(0, len(bunny), 10))
    target = source.transformed(rotated(20.0, 0.05, bunny.diagonal, seed=1))
    icp = regpipe.create("registrar", "icp(max_iterations=100, max_time_s=1.0)")
    result = icp.register(source, target, RigidTransform.identity(), StallingIndex(target.points, 2, 1.2))
    assert result.stop_reason == "time-budget" and not result.converged
    assert result.iterations == 2
    assert result.history[-1].elapsed_s >= 1.0 > result.history[-2].elapsed_s


def test_time_budget_must_be_positive():
    with pytest.raises(SpecError, match="max_time_s"):
        regpipe.create("registrar", "icp(max_time_s=0)")
