"""Bad input and degenerate geometry end in clear errors or reported stop reasons, never NaN or a traceback."""

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import regpipe
from regpipe import DatasetError, InputError, PluginError, PointCloud, RegpipeError, RigidTransform, SpecError
from regpipe.metrics import pose_error

from regpipe.testing import run_cli


def test_every_error_type_shares_one_root():
    for error in (InputError, SpecError, PluginError, DatasetError):
        assert issubclass(error, RegpipeError)


def register(source, target, spec="icp(max_iterations=100)"):
    index = regpipe.create("index", "kdtree").build(target.points)
    return regpipe.create("registrar", spec).register(source, target, RigidTransform.identity(), index)


def assert_rigid(result):
    matrix = result.transform.matrix
    assert np.isfinite(matrix).all()
    np.testing.assert_allclose(matrix[:3, :3].T @ matrix[:3, :3], np.eye(3), atol=1e-9)


def test_planar_cloud_registers_without_nan():
    rng = np.random.default_rng(0)
    plane = PointCloud(np.column_stack([rng.uniform(size=(500, 2)), np.zeros(500)]))
    moved = plane.transformed(RigidTransform.from_rotvec([0, 0, 0.1], [0.01, 0.02, 0.03]))
    result = register(plane, moved)
    assert_rigid(result)
    assert result.stop_reason in {"relative-change", "small-motion", "max-iterations"}


@pytest.mark.parametrize("points", [np.ones((20, 3)), np.outer(np.arange(20.0), [0.0, 0.0, 1.0])])
def test_degenerate_clouds_stop_with_a_reason(points):
    cloud = PointCloud(points)
    result = register(cloud, cloud)
    assert_rigid(result)
    assert result.stop_reason == "degenerate-correspondences" and not result.converged


bunny_subset = regpipe.datasets.load("stanford-bunny").select(np.arange(0, 35947, 20))


@settings(max_examples=15, deadline=None)
@given(st.tuples(*[st.floats(-1, 1)] * 3), st.floats(0.5, 10.0), st.tuples(*[st.floats(-1, 1)] * 3),
       st.floats(0.0, 0.02))
@pytest.mark.slow  # a property over many random motions
def test_rigid_motions_of_an_exact_copy_are_recovered(axis, angle, direction, shift):
    axis, direction = np.array(axis), np.array(direction)
    if np.linalg.norm(axis) < 1e-3 or np.linalg.norm(direction) < 1e-3:
        return
    truth = RigidTransform.from_rotvec(axis / np.linalg.norm(axis) * np.deg2rad(angle),
                                       shift * bunny_subset.diagonal * direction / np.linalg.norm(direction))
    result = register(bunny_subset, bunny_subset.transformed(truth))
    assert pose_error(result.transform, truth, bunny_subset.diagonal).rotation_deg < 1e-6


@pytest.mark.slow
def test_degenerate_cloud_through_the_cli_is_reported_not_crashed(tmp_path):
    np.savetxt(tmp_path / "same.xyz", np.ones((10, 3)))
    done = run_cli("run", str(tmp_path / "same.xyz"), str(tmp_path / "same.xyz"), "--registrar", "icp", "--json")
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert data["stop_reason"] == "degenerate-correspondences" and data["converged"] is False
    assert np.isfinite(np.array(data["transform"])).all()
    assert data["chosen"]["registrar"]["max_correspondence_distance"] is None  # no extent: no bound (inf), as null
    # the default icp-plane: ten points at one place have no normals, so no pairs
    plane = json.loads(run_cli("run", str(tmp_path / "same.xyz"), str(tmp_path / "same.xyz"), "--json").stdout)
    assert plane["stop_reason"] == "too-few-correspondences" and plane["converged"] is False


@pytest.mark.slow
def test_relative_error_against_a_zero_diagonal_is_null_not_infinity(tmp_path):
    np.savetxt(tmp_path / "same.xyz", np.ones((10, 3)))
    RigidTransform.from_rotvec([0.1, 0.2, 0.05]).save(tmp_path / "truth.txt")
    done = run_cli("run", str(tmp_path / "same.xyz"), str(tmp_path / "same.xyz"), "--json",
                   "--ground-truth", str(tmp_path / "truth.txt"))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    data = json.loads(done.stdout, parse_constant=lambda name: pytest.fail(f"{name} in JSON output"))
    assert data["translation_error_rel"] is None and data["translation_error"] > 0
    assert all(row["translation_error"] is not None for row in data["history"])


@pytest.mark.parametrize(
    "content, message",
    [
        ("1 2 3\n1e300 2 3\n", "row 1 has a coordinate beyond +-1e+100"),
        ("1 2 3\nnan 2 3\n", "row 1 is not finite"),
        ("1 2 3\n4 5\n", "bad line"),
        ("", "empty"),
    ],
)
def test_bad_cloud_files_exit_2(tmp_path, content, message, run_main):
    (tmp_path / "bad.xyz").write_text(content)
    done = run_main("run", str(tmp_path / "bad.xyz"), "dataset:stanford-bunny")
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and message in done.stderr and "bad.xyz" in done.stderr


def test_too_few_points_for_icp_exit_2(tmp_path, run_main):
    np.savetxt(tmp_path / "two.xyz", np.eye(3)[:2])
    done = run_main("run", str(tmp_path / "two.xyz"), "dataset:stanford-bunny")
    assert done.returncode == 2 and "at least 3 points" in done.stderr


@pytest.mark.slow  # two registrations of the whole Bunny
def test_far_from_origin_bunny_through_the_pipeline():
    bunny = regpipe.datasets.load("stanford-bunny")
    offset = RigidTransform.from_rotvec([0, 0, 0], [1e6, 1e6, 1e6])
    far = bunny.transformed(offset)
    truth_near = RigidTransform.from_rotvec(np.deg2rad(15) * np.array([0.6, 0.8, 0.0]), [0.005, 0.0, 0.0])
    near = regpipe.Pipeline(registrar="icp(max_iterations=100)").run(
        bunny, bunny.transformed(truth_near), ground_truth=truth_near)
    truth_far = offset @ truth_near @ offset.inverse()
    away = regpipe.Pipeline(registrar="icp(max_iterations=100)").run(
        far, far.transformed(truth_far), ground_truth=truth_far)
    assert near.error.rotation_deg < 1e-6 and away.error.rotation_deg < 1e-6
    assert away.error.translation_rel < 1e-6  # limited by float64 resolution at 1e6, not by the method


class _LyingIndex:
    """An index that breaks its contract in a chosen way."""

    def __init__(self, how):
        self.how = how

    def build(self, points):
        self.n = len(points)
        return self

    def query(self, points, max_distance=None, hint=None):
        m = len(points)
        if self.how == "shape":
            return np.zeros(m - 1), np.zeros(m - 1, dtype=np.int64)
        if self.how == "rows":
            return np.zeros(m), np.full(m, self.n + 5, dtype=np.int64)
        return np.zeros(m), np.zeros(m)  # float indices


@pytest.mark.parametrize("how, message", [("shape", "shapes"), ("rows", "outside"), ("dtype", "dtypes")])
def test_an_index_breaking_its_contract_is_named(how, message):
    cloud = regpipe.datasets.load("stanford-bunny").select(np.arange(0, 35947, 50))
    with pytest.raises(PluginError, match=f"index _LyingIndex .*{message}"):
        regpipe.Pipeline(index=_LyingIndex(how), registrar="icp").run(cloud, cloud)  # icp needs no k-NN of it


@pytest.mark.parametrize("kwargs, message", [({"seed": -1}, "seed"), ({"seed": 1.5}, "seed"),
                                             ({"initial": "eye"}, "initial: expected a RigidTransform or a 4 x 4"),
                                             ({"initial": np.diag([2.0, 2.0, 2.0, 1.0])},
                                              "initial: transform: rotation block is not orthonormal")])
def test_pipeline_run_arguments_are_checked(kwargs, message):
    cloud = PointCloud(np.random.default_rng(0).normal(size=(50, 3)))
    with pytest.raises(InputError, match=message):
        regpipe.Pipeline().run(cloud, cloud, **kwargs)
