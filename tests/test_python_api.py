"""The Python side (issue 27): arrays wherever a cloud or a transform goes, ``regpipe.align``, the built-ins as
public classes, the history joined with its errors, and ``regpipe plugins --kind/--dist``."""

import json

import numpy as np
import pytest

import regpipe
from regpipe import InputError, Pipeline, PointCloud, RigidTransform, datasets
from regpipe import indexes, registrars, samplers

SCANS = "stanford-bunny-scans"


@pytest.fixture(scope="module")
def pair():
    source, target = (datasets.load(f"{SCANS}/{n}") for n in ("bun045", "bun000"))
    return source, target, datasets.ground_truth(f"{SCANS}/bun045", f"{SCANS}/bun000")


def test_arrays_give_the_result_clouds_give(pair):
    source, target, truth = pair
    from_clouds = Pipeline(sampler="voxel(size=0.004)").run(source, target, initial=truth, ground_truth=truth)
    from_arrays = Pipeline(sampler="voxel(size=0.004)").run(source.points, target.points, initial=truth.matrix,
                                                            ground_truth=truth.matrix.tolist())
    np.testing.assert_array_equal(from_arrays.result.transform.matrix, from_clouds.result.transform.matrix)
    assert from_arrays.error == from_clouds.error


def test_an_n_by_6_array_carries_normals():
    points = np.random.default_rng(0).normal(size=(50, 3))
    normals = points / np.linalg.norm(points, axis=1, keepdims=True)
    cloud = PointCloud.of(np.hstack([points, normals]))
    np.testing.assert_array_equal(cloud.points, points)
    np.testing.assert_array_equal(cloud.normals, normals)
    identity = RigidTransform.identity()
    assert PointCloud.of(cloud) is cloud and RigidTransform.of(identity) is identity


@pytest.mark.parametrize("value, fragment", [
    (np.zeros((5, 2)), "source: expected a PointCloud, or an N x 3 (x y z) or N x 6 (x y z nx ny nz) array of "
                       "numbers, got an array of shape (5, 2)"),
    (np.array([["a", "b", "c"]]), "dtype <U1"),
    ("cloud.ply", "source: expected a PointCloud, or an N x 3 or N x 6 array, got str"),
    (np.full((4, 3), np.nan), "source: points: row 0 is not finite ([nan, nan, nan])"),
])
def test_what_is_not_a_cloud_is_refused_naming_the_argument(value, fragment):
    with pytest.raises(InputError) as info:
        regpipe.align(value, np.zeros((10, 3)))
    assert fragment in str(info.value)


def test_a_matrix_that_is_not_rigid_is_refused_naming_the_argument(pair):
    source, target, _ = pair
    with pytest.raises(InputError, match=r"^initial: transform: rotation block is not orthonormal"):
        regpipe.align(source, target, initial=np.diag([2.0, 2.0, 2.0, 1.0]))


def test_align_is_the_default_pipeline_in_one_call(pair):
    source, target, truth = pair
    report = regpipe.align(source.points, target.points, coarse="fpfh-gnc", ground_truth=truth.matrix)
    again = Pipeline(coarse="fpfh-gnc").run(source, target, ground_truth=truth)
    np.testing.assert_array_equal(report.result.transform.matrix, again.result.transform.matrix)
    assert report.error.rotation_deg < 1.0


def test_history_rows_join_each_iteration_with_its_errors(pair):
    source, target, truth = pair
    report = regpipe.align(source, target, coarse="fpfh-gnc", ground_truth=truth)
    rows = report.history_rows()
    assert len(rows) == len(report.result.history) > 1
    for row, state, error in zip(rows, report.result.history, report.history_errors):
        assert (row["iteration"], row["fitness"], row["rotation_error_deg"]) == (state.iteration, state.fitness,
                                                                                 error.rotation_deg)
        assert row["transform"] == state.transform.tolist()
    json.dumps(rows)  # plain data
    blind = regpipe.align(source, target, initial=truth).history_rows()
    assert blind and all(r["rotation_error_deg"] is None for r in blind)


@pytest.mark.parametrize("module, name, spec", [
    (samplers, "Identity", "identity"), (samplers, "Random", "random(n=10)"), (samplers, "Voxel", "voxel(size=0.1)"),
    (samplers, "Surface", "surface(n=10)"), (samplers, "Lloyd", "lloyd(n=10)"),
    (indexes, "WarmKDTree", "warm-kdtree"), (indexes, "KDTree", "kdtree"), (indexes, "Delaunay", "delaunay"),
    (indexes, "Brute", "brute"),
    (registrars, "ICPPlane", "icp-plane"), (registrars, "ICP", "icp"), (registrars, "GICP", "gicp"),
    (registrars, "FPFHRansac", "fpfh-ransac"), (registrars, "FPFHGNC", "fpfh-gnc"),
])
def test_the_public_classes_are_what_the_specs_name(module, name, spec):
    kind = {samplers: "sampler", indexes: "index", registrars: "registrar"}[module]
    assert type(regpipe.create(kind, spec)) is getattr(module, name)
    assert name in module.__all__


def test_typed_components_with_keywords_run(pair):
    source, target, truth = pair
    report = regpipe.align(source, target, sampler=samplers.Voxel(size=0.004), index=indexes.WarmKDTree(leafsize=8),
                           registrar=registrars.ICPPlane(max_iterations=40), coarse=registrars.FPFHGNC(),
                           ground_truth=truth)
    assert report.error.rotation_deg < 1.0
    with pytest.raises(ValueError, match="max_iterations"):
        registrars.ICPPlane(max_iterations=0)


def _plugins(*flags):
    from regpipe.cli import main
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["plugins", "--json", *flags]) == 0
    return json.loads(out.getvalue())


def test_plugins_filter_by_kind_and_distribution():
    indexes_only = _plugins("--kind", "index")
    assert indexes_only and {r["kind"] for r in indexes_only} == {"index"}
    own = _plugins("--dist", "REGPIPE")  # compared as pip compares names
    assert {r["distribution"] for r in own} == {"regpipe"}
    assert {r["name"] for r in _plugins("--kind", "registrar", "--dist", "regpipe")} == {
        "icp", "icp-plane", "gicp", "fpfh-ransac", "fpfh-gnc"}


def test_the_plugins_table_shows_each_components_first_line(capsys):
    from regpipe.cli import main

    assert main(["plugins", "--kind", "index", "--dist", "regpipe", "--wide"]) == 0
    assert "Exact search by comparing every query with every target point" in " ".join(capsys.readouterr().out.split())
