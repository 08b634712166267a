"""Lengths from the data (regpipe.kit.scale): the spacing measured, the parameters chosen from it, the scores."""

import math

import numpy as np
import pytest

import regpipe
from regpipe import PointCloud, RigidTransform
from regpipe.kit.kdtree import KDTreeIndex
from regpipe.kit.scale import BOUND_SPACINGS, DataScale, chosen_values, point_spacing
from regpipe.record import RunRecord
from regpipe.testing import rotated


def grid(step: float, n: int = 40) -> np.ndarray:
    """A square n x n grid in the z = 0 plane: every point's nearest neighbour is ``step`` away."""
    u, v = np.meshgrid(np.arange(n) * step, np.arange(n) * step)
    return np.column_stack([u.ravel(), v.ravel(), np.zeros(n * n)])


@pytest.mark.parametrize("step", [1e-3, 0.25, 7.0])
def test_spacing_of_a_grid_is_its_step(step):
    points = grid(step)
    assert point_spacing(points, KDTreeIndex().build(points)) == pytest.approx(step, rel=1e-12)


@pytest.mark.parametrize("index", ["kdtree", "warm-kdtree", "brute", "delaunay"])
def test_spacing_is_the_same_through_every_index(index, bunny):
    points = bunny.points[::5]
    reference = point_spacing(points, KDTreeIndex().build(points))
    assert point_spacing(points, regpipe.create("index", index).build(points)) == pytest.approx(reference, rel=1e-12)


def test_coincident_points_are_skipped_and_a_point_has_no_spacing():
    points = np.repeat(grid(0.5, 10), 2, axis=0)  # every point twice
    assert point_spacing(points, KDTreeIndex().build(points)) == pytest.approx(0.5)
    one = np.zeros((1, 3))
    assert point_spacing(one, KDTreeIndex().build(one)) == 0.0
    scale = DataScale(0.0, 0.0, 0.0)
    assert scale.length(3) == math.inf  # no extent: no length is too short or too long
    assert DataScale(0.0, 0.0, 2.0).length(3) == pytest.approx(3 * 2e-3)  # coincident: a thousandth of the diagonal


def test_icp_chooses_its_bounds_from_the_spacing_and_keeps_given_ones():
    scale = DataScale(spacing=0.002, source_spacing=0.001, diagonal=1.0)
    icp = regpipe.create("registrar", "icp")
    chosen = icp.scaled(scale)
    assert chosen.max_correspondence_distance == pytest.approx(BOUND_SPACINGS * 0.002)  # the coarser cloud's
    assert chosen.initial_correspondence_distance == pytest.approx(0.1 * 1.0)
    assert chosen_values(icp, chosen) == {"max_correspondence_distance": pytest.approx(0.006),
                                          "initial_correspondence_distance": pytest.approx(0.1)}
    given = regpipe.create("registrar", "icp(max_correspondence_distance=0.01)")
    assert given.scaled(scale) == given  # a bound given alone is a fixed bound: nothing chosen
    start = regpipe.create("registrar", "icp(initial_correspondence_distance=0.5)").scaled(scale)
    assert (start.initial_correspondence_distance, start.max_correspondence_distance) == (0.5, pytest.approx(0.006))


@pytest.mark.parametrize("spec", ["icp-plane", "gicp"])
def test_surface_registrars_choose_a_normal_radius(spec):
    scale = DataScale(spacing=0.002, source_spacing=0.002, diagonal=1.0)
    chosen = regpipe.create("registrar", spec).scaled(scale)
    assert chosen.normal_radius == pytest.approx(2.5 * 0.002)
    assert regpipe.create("registrar", f"{spec}(normal_radius=0.3)").scaled(scale).normal_radius == 0.3


@pytest.mark.parametrize("spec", ["fpfh-ransac", "fpfh-gnc"])
def test_the_coarse_voxel_holds_points_of_a_sparse_cloud(spec):
    sparse = DataScale(spacing=0.006, source_spacing=0.006, diagonal=0.25)  # PCL's bun0: 1% would be 2.5 mm
    assert regpipe.create("registrar", spec).scaled(sparse).voxel_size == pytest.approx(2 * 0.006)
    dense = DataScale(spacing=0.006, source_spacing=0.006, diagonal=4.5)  # a 3DMatch fragment: 1% of it
    assert regpipe.create("registrar", spec).scaled(dense).voxel_size == pytest.approx(0.045)
    given = regpipe.create("registrar", f"{spec}(voxel_size=0.01)")
    assert given.scaled(sparse) is given


def test_the_pipeline_records_what_it_chose(bunny):
    truth = rotated(10.0, 0.01, bunny.diagonal, seed=1)
    report = regpipe.Pipeline().run(bunny, bunny.transformed(truth), ground_truth=truth)
    spacing = point_spacing(bunny.points, KDTreeIndex().build(bunny.points))
    assert report.chosen.scale.spacing == pytest.approx(spacing, rel=1e-12)
    assert report.chosen.registrar["max_correspondence_distance"] == pytest.approx(BOUND_SPACINGS * spacing)
    record = RunRecord.of(report).to_dict()
    assert record["chosen"]["registrar"] == report.chosen.registrar and record["chosen"]["coarse"] == {}
    assert RunRecord.from_dict(record, task=False).chosen == record["chosen"]
    assert report.error.rotation_deg < 1e-6
    timings = report.timings
    assert timings.total_s == pytest.approx(timings.sample_s + timings.index_build_s + timings.scale_s
                                            + timings.register_s)


def test_a_far_miss_cannot_score_fitness_one(bunny):
    """With no bound every point pairs: the registrar reports fitness 1 however far off it ends; the pipeline's
    score counts only pairs within 3 point spacings."""
    cloud = bunny.select(np.arange(0, len(bunny), 4))
    truth = RigidTransform.from_rotvec([0.0, 0.0, np.deg2rad(160.0)])
    report = regpipe.Pipeline(registrar="icp(max_correspondence_distance=inf)").run(
        cloud, cloud.transformed(truth), ground_truth=truth)
    assert report.error.rotation_deg > 90  # a local registrar cannot turn that far
    assert report.result.fitness == 1.0  # the registrar's own figure, unbounded
    assert report.score.derived and report.score.bound == pytest.approx(BOUND_SPACINGS * report.chosen.scale.spacing)
    assert report.score.fitness < 0.5
    record = RunRecord.of(report)
    assert record.fitness == report.score.fitness and record.fitness_bound == report.score.bound


def test_a_given_bound_scores_within_itself(bunny):
    truth = rotated(5.0, 0.01, bunny.diagonal, seed=2)
    report = regpipe.Pipeline(registrar="icp(max_correspondence_distance=0.01)").run(bunny, bunny.transformed(truth))
    assert not report.score.derived and report.score.bound == 0.01
    assert report.score.fitness == pytest.approx(report.result.fitness)  # the same pairs, measured again


def test_the_bound_shrinks_from_its_start_to_its_end(bunny):
    truth = rotated(10.0, 0.01, bunny.diagonal, seed=1)
    target = bunny.transformed(truth)
    built = KDTreeIndex().build(target.points)
    icp = regpipe.create("registrar", "icp(initial_correspondence_distance=0.02, max_correspondence_distance=0.001)")
    result = icp.register(bunny, target, RigidTransform.identity(), built)
    assert result.converged and "bound 0.02 shrunk" in result.notes and "to 0.001" in result.notes
    assert result.history[-1].rmse < 1e-9
    fixed = regpipe.create("registrar", "icp(max_correspondence_distance=0.001, max_iterations=1)")
    tight = fixed.register(bunny, target, RigidTransform.identity(), built)
    # at the start, 2 cm pairs what 1 mm does not: the wide start is what brings a 10 degree start in
    assert tight.history[0].correspondences < result.history[0].correspondences


def test_a_registrar_used_on_its_own_measures_the_scale_itself(bunny):
    truth = rotated(10.0, 0.01, bunny.diagonal, seed=1)
    target = bunny.transformed(truth)
    alone = regpipe.create("registrar", "icp").register(bunny, target, RigidTransform.identity(),
                                                        KDTreeIndex().build(target.points))
    piped = regpipe.Pipeline(index="kdtree").run(bunny, target).result
    np.testing.assert_allclose(alone.transform.matrix, piped.transform.matrix, atol=1e-12)


@pytest.mark.parametrize("wanted", [500, 3000, 20000])
def test_voxel_sampler_keeps_about_as_many_points_as_asked(wanted, bunny):
    out = regpipe.create("sampler", f"voxel(points={wanted})").sample(bunny, np.random.default_rng(0))
    assert abs(len(out) - wanted) <= 0.02 * wanted
    assert len(regpipe.create("sampler", f"voxel(points={len(bunny) + 1})").sample(bunny, None)) == len(bunny)


def test_voxel_sampler_needs_one_of_size_and_points():
    for spec in ("voxel", "voxel(size=0.01, points=100)"):
        with pytest.raises(regpipe.errors.SpecError, match="exactly one of 'size' and 'points'"):
            regpipe.create("sampler", spec)


def test_inf_is_taken_only_where_a_parameter_says_so():
    assert regpipe.create("registrar", "icp(max_correspondence_distance=inf)").max_correspondence_distance == math.inf
    with pytest.raises(regpipe.errors.SpecError, match="max_iterations"):
        regpipe.create("registrar", "icp(max_iterations=inf)")
    with pytest.raises(regpipe.errors.SpecError, match="kernel_scale"):
        regpipe.create("registrar", "icp-plane(kernel='huber', kernel_scale=inf)")
