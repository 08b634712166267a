"""The example plugin's registrar, trimmed ICP: exact on exact data, robust to partial overlap, plain ICP at 1.0.

regpipe.testing's adapter suite (at the end) checks what every distribution's components owe: found with their
distribution, version and documented parameters, the registrar contract (one test per check), and a run through
the command line.
"""

import numpy as np
import pytest

import regpipe
from regpipe import PointCloud, RigidTransform, SpecError
from regpipe.testing import angle_to, bunny_subset, rotated
from regpipe.testing.adapters import AdapterSuite
from regpipe_example_plugin.trimmed import TrimmedICP


def register(spec: str, source: PointCloud, target: PointCloud) -> regpipe.RegistrationResult:
    index = regpipe.create("index", "kdtree").build(target.points)
    return regpipe.create("registrar", spec).register(source, target, RigidTransform.identity(), index)


def partial_overlap(seed: int, outlier_fraction: float = 0.04):
    """Source: the bunny's left 70% and far outliers; target: its right 80%, moved. Also the true overlap.

    The two cuts share the middle half of the bunny; the outliers lie 0.5 to 1 diagonal away from it.
    """
    cloud = bunny_subset(5)
    points, x = cloud.points, cloud.points[:, 0]
    left, right = np.quantile(x, 0.7), np.quantile(x, 0.2)
    cut = points[x < left]
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(round(outlier_fraction * len(cut)), 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = rng.uniform(0.5, 1.0, size=(len(directions), 1)) * cloud.diagonal
    source = PointCloud(np.vstack([cut, points.mean(axis=0) + radii * directions]))
    truth = rotated(10.0, 0.02, cloud.diagonal)
    target = PointCloud(points[x > right]).transformed(truth)
    return source, target, truth, np.count_nonzero(cut[:, 0] > right) / len(source)


def test_recovers_an_exact_moved_copy():
    cloud = bunny_subset(7)
    truth = rotated(10.0, 0.02, cloud.diagonal)
    for overlap in (0.9, 1.0):  # trimming 10% of an exact copy costs nothing once the pairs are right
        result = register(f"example-trimmed-icp(overlap={overlap})", cloud, cloud.transformed(truth))
        assert result.converged, result.stop_reason
        assert angle_to(truth, result) < 1e-6
        np.testing.assert_allclose(result.transform.translation, truth.translation, atol=1e-9 * cloud.diagonal)


@pytest.mark.parametrize("seed", range(3))
def test_partial_overlap_with_outliers_is_much_more_accurate_than_plain_icp(seed):
    source, target, truth, overlap = partial_overlap(seed)
    assert 0.6 < overlap < 0.75  # what the cuts were made for
    # without a distance bound (inf): the default bound, shrinking to 3 point spacings, rejects outliers too
    plain = angle_to(truth, register("icp(max_iterations=100, max_correspondence_distance=inf)", source, target))
    # the true overlap, and an underestimate (trimming more than needed is the safe side)
    for guess in (overlap, 0.9 * overlap):
        trimmed = register(f"example-trimmed-icp(overlap={guess:.4f}, max_iterations=100, "
                           "max_correspondence_distance=inf)", source, target)
        assert trimmed.converged, trimmed.stop_reason
        error = angle_to(truth, trimmed)
        # measured (seeds 0-2): plain ICP 5.1 to 7.6 degrees off, trimmed ICP 2e-14 degrees with either overlap
        assert error < 0.01 and plain > 1.0, (error, plain)


@pytest.mark.parametrize("bound", [None, 0.01, "inf"])
def test_overlap_one_is_plain_icp(bound):
    source, target, _, _ = partial_overlap(0)
    options = f"max_iterations=100, max_correspondence_distance={bound}"
    plain = register(f"icp({options})", source, target)
    trimmed = register(f"example-trimmed-icp(overlap=1.0, {options})", source, target)
    assert (trimmed.iterations, trimmed.stop_reason) == (plain.iterations, plain.stop_reason)
    assert trimmed.iterations > 5  # a real run, not a first-step stop
    for ours, theirs in zip(trimmed.history, plain.history, strict=True):  # same pairs, same fit, every iteration
        np.testing.assert_allclose(ours.transform.matrix, theirs.transform.matrix, rtol=0, atol=1e-9)
        assert ours.correspondences == theirs.correspondences
        assert ours.rmse == pytest.approx(theirs.rmse, rel=1e-9)


@pytest.mark.parametrize("spec", [
    "example-trimmed-icp(overlap=0)", "example-trimmed-icp(overlap=1.5)", "example-trimmed-icp(overlap=-0.5)",
    "example-trimmed-icp(overlap=0.5, max_iterations=0)",  # the kit's ICPLoop checks its own parameters
])
def test_bad_parameters_are_spec_errors(spec):
    with pytest.raises(SpecError, match="overlap|max_iterations"):
        regpipe.create("registrar", spec)


def test_overlap_is_required():
    with pytest.raises(SpecError, match="overlap"):
        regpipe.create("registrar", "example-trimmed-icp")
    assert regpipe.create("registrar", "example-trimmed-icp(overlap=1)").overlap == 1.0  # an int is a float here


def test_history_records_every_iteration_with_the_kept_fraction():
    source, target, _, overlap = partial_overlap(1)
    result = register(f"example-trimmed-icp(overlap={overlap:.4f}, max_iterations=100)", source, target)
    kept = round(float(f"{overlap:.4f}") * len(source))
    assert result.iterations == len(result.history) - 1 > 0
    assert [record.iteration for record in result.history] == list(range(len(result.history)))
    assert all(record.correspondences == kept and record.fitness == kept / len(source) for record in result.history)
    assert result.fitness == result.history[-1].fitness and result.inlier_rmse == result.history[-1].rmse
    assert abs(result.fitness - overlap) <= 1 / len(source)  # fitness: the fraction kept, the overlap asked for
    elapsed = [record.elapsed_s for record in result.history]
    assert elapsed == sorted(elapsed) and elapsed[0] >= 0
    # each rmse is over the kept pairs, the closest ones, at that iteration's transform
    for record in (result.history[0], result.history[-1]):
        distances, _ = regpipe.create("index", "kdtree").build(target.points).query(
            source.transformed(record.transform).points)
        assert record.rmse == pytest.approx(np.sqrt(np.mean(np.sort(distances)[:kept] ** 2)), rel=1e-9)


def test_a_distance_bound_keeps_at_most_the_pairs_it_finds():
    source, target, _, _ = partial_overlap(2)
    result = register("example-trimmed-icp(overlap=0.95, max_correspondence_distance=0.005)", source, target)
    assert all(record.fitness <= 0.95 for record in result.history)
    assert result.history[0].fitness < 0.95  # the bound, not the trimming, limits the first pairs


# regpipe.testing's adapter suite: found with its distribution, version and documented parameters; the
# conformance checks, one test each (recovers a moved copy, result and history contracts, ...); and
# `regpipe run --json` on the moved Bunny (slow): exact, with a history of every iteration
class TestTrimmedICPPlugin(AdapterSuite):
    plugin = "example-trimmed-icp"  # the entry-point name
    distribution = "regpipe-example-plugin"
    components = {("registrar", "example-trimmed-icp")}
    registrars = ["example-trimmed-icp(overlap=0.9)", TrimmedICP(overlap=1.0)]
    each_check = True
    cli_registrars = ["regpipe-example-plugin:example-trimmed-icp(overlap=0.9, max_iterations=60)"]
    cli_rotation_limit_deg = 1e-6

    def check_cli_report(self, name, report):
        assert report["iterations"] == len(report["history"]) - 1
