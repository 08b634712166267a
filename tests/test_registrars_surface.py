"""icp-plane and gicp: exact on moved copies, accurate on real scans, robust kernels, degenerate shapes, history."""

import numpy as np
import pytest

import regpipe
from regpipe import PointCloud, RigidTransform, SpecError
from regpipe.kit.normals import pca_normals
from regpipe.testing import check_registrar, rotated

REGISTRARS = ["icp-plane", "gicp"]


def register(spec, source, target, initial=None, index="kdtree"):
    registrar = regpipe.create("registrar", spec)
    built = regpipe.create("index", index).build(target.points)
    return registrar.register(source, target, initial or RigidTransform.identity(), built)


def angle(result, truth):
    return (result.transform @ truth.inverse()).angle_deg


@pytest.fixture(scope="module")
def subset(bunny):
    return bunny.select(np.arange(0, len(bunny), 4))


@pytest.mark.parametrize("spec", REGISTRARS)
def test_exact_copies_register_exactly(spec, subset):
    truth = rotated(15.0, 0.02, subset.diagonal, seed=1)
    result = register(spec, subset, subset.transformed(truth))
    assert result.converged, result.stop_reason
    assert angle(result, truth) < 1e-4
    assert np.linalg.norm(result.transform.translation - truth.translation) < 1e-6 * subset.diagonal


@pytest.mark.parametrize("spec", REGISTRARS)
@pytest.mark.parametrize("index", ["warm-kdtree", "brute", "delaunay"])
def test_every_index_gives_the_same_answer(spec, index, subset):
    truth = rotated(10.0, 0.01, subset.diagonal, seed=1)
    target = subset.transformed(truth)
    reference = register(spec, subset, target)
    other = register(spec, subset, target, index=index)
    np.testing.assert_allclose(other.transform.matrix, reference.transform.matrix, atol=1e-9)


@pytest.mark.parametrize("spec", REGISTRARS)
@pytest.mark.slow  # real scans
def test_real_scans_register_to_a_tenth_of_a_degree(spec):
    source = regpipe.datasets.load("stanford-bunny-scans/bun045")
    target = regpipe.datasets.load("stanford-bunny-scans/bun000")
    truth = regpipe.datasets.relative_pose("bun045", "bun000")
    result = register(spec, source, target)  # lengths from the data
    assert angle(result, truth) <= 0.1
    point_to_point = register("icp(max_correspondence_distance=0.01)", source, target)
    assert angle(point_to_point, truth) > 5 * angle(result, truth)  # why these registrars exist


@pytest.mark.parametrize("spec", REGISTRARS)
def test_history_is_recorded_like_icp(spec, subset):
    truth = rotated(10.0, 0.01, subset.diagonal, seed=1)
    result = register(f"{spec}(max_iterations=4, relative_rmse=0, relative_fitness=0, min_motion_rel=0, "
                      "max_correspondence_distance=inf)", subset, subset.transformed(truth))  # every pair kept
    assert result.stop_reason == "max-iterations" and result.iterations == 4
    assert [h.iteration for h in result.history] == [0, 1, 2, 3, 4]
    elapsed = [h.elapsed_s for h in result.history]
    assert elapsed == sorted(elapsed) and elapsed[0] > 0  # iteration 0 comes after the normals: inside the time
    assert all(h.correspondences == len(subset) and h.fitness == 1.0 for h in result.history)
    assert result.history[-1].transform == result.transform
    rmse = [h.rmse for h in result.history]
    assert rmse[-1] < 1e-3 * rmse[0]


@pytest.mark.parametrize("spec", REGISTRARS)
def test_the_contract_holds(spec):
    check_registrar(spec)


@pytest.mark.parametrize("spec", REGISTRARS)
@pytest.mark.parametrize("shape", ["plane", "sphere", "line"])
def test_shapes_that_leave_a_motion_free_stop_with_a_reason(spec, shape):
    rng = np.random.default_rng(2)
    if shape == "plane":
        points = np.c_[rng.uniform(-1, 1, size=(400, 2)), np.zeros(400)]
    elif shape == "sphere":
        points = rng.normal(size=(400, 3))
        points /= np.linalg.norm(points, axis=1, keepdims=True)
    else:
        points = np.outer(np.linspace(0, 1, 400), [1.0, 2.0, 3.0])
    # the sphere with its exact normals: estimated ones from 400 points pin its rotation a little
    cloud = PointCloud(points, normals=points if shape == "sphere" else None)
    result = register(spec, cloud, cloud.transformed(RigidTransform.from_rotvec([0, 0, 0.01], [0.01, 0, 0])))
    assert result.stop_reason == "degenerate-correspondences" and not result.converged
    assert np.isfinite(result.transform.matrix).all()
    assert " free " in result.notes or "coincide" in result.notes


@pytest.mark.parametrize("spec", REGISTRARS)
@pytest.mark.parametrize("kernel", ["huber", "cauchy", "geman-mcclure", "tukey"])
def test_robust_kernels_discount_points_without_a_counterpart(spec, kernel, subset):
    truth = rotated(3.0, 0.005, subset.diagonal, seed=1)
    target = subset.transformed(truth)
    source_points = subset.points.copy()
    far = np.random.default_rng(3).choice(len(subset), len(subset) // 5, replace=False)
    source_points[far] += 0.03 * subset.diagonal * np.array([0.3, 0.9, -0.3])  # a fifth of the source displaced
    source = PointCloud(source_points)
    plain = register(spec, source, target)
    robust = register(f"{spec}(kernel={kernel!r}, kernel_scale={0.002 * subset.diagonal!r})", source, target)
    assert angle(robust, truth) < 0.5 * angle(plain, truth)
    assert angle(robust, truth) < 0.05


@pytest.mark.parametrize("spec", REGISTRARS)
def test_a_kernel_without_a_scale_follows_the_bound(spec):
    registrar = regpipe.create("registrar", f"{spec}(kernel='huber')")
    assert registrar._kernel(0.3) == (registrar._kernel(0.6)[0], pytest.approx(0.1))  # a third of the bound
    assert regpipe.create("registrar", f"{spec}(kernel='huber', kernel_scale=0.5)")._kernel(0.3)[1] == 0.5
    with pytest.raises(SpecError, match="kernel"):
        regpipe.create("registrar", f"{spec}(kernel='welsch', kernel_scale=1.0)")


@pytest.mark.parametrize("spec", REGISTRARS)
def test_a_clouds_own_normals_are_used(spec, subset):
    truth = rotated(10.0, 0.01, subset.diagonal, seed=1)
    target = subset.transformed(truth)
    _, rows = regpipe.create("index", "kdtree").build(target.points).query_knn(target.points, 20)
    normals, _ = pca_normals(target.points, rows)
    same = register(spec, subset, PointCloud(target.points, normals=normals))
    estimated = register(spec, subset, target)
    np.testing.assert_allclose(same.transform.matrix, estimated.transform.matrix, atol=1e-9)
    wrong = PointCloud(target.points, normals=np.tile([0.0, 0.0, 1.0], (len(target), 1)))
    assert not np.allclose(register(spec + "(max_iterations=3)", subset, wrong).transform.matrix,
                           estimated.transform.matrix, atol=1e-6)


@pytest.mark.parametrize("spec", REGISTRARS)
def test_listed_with_documented_parameters(spec):
    component = regpipe.default_registry().lookup("registrar", spec).component
    params = {p.name: p for p in component.params}
    assert {"kernel", "kernel_scale", "normal_neighbours", "normal_radius", "max_time_s", "max_iterations"} <= set(params)
    assert all(p.doc for p in params.values())
    assert params["normal_neighbours"].default == 20


@pytest.mark.parametrize("spec", REGISTRARS)
def test_a_normal_radius_keeps_far_points_out_of_the_normals(spec, subset):
    truth = rotated(10.0, 0.01, subset.diagonal, seed=1)
    target = subset.transformed(truth)
    wide = register(f"{spec}(normal_radius={10 * subset.diagonal!r})", subset, target)  # every neighbour within it
    plain = register(f"{spec}(normal_radius=inf)", subset, target)
    np.testing.assert_allclose(wide.transform.matrix, plain.transform.matrix, atol=1e-12)
    # no point has 3 neighbours within it, and no floor adds any
    tight = register(f"{spec}(normal_radius={1e-6 * subset.diagonal!r}, normal_min_neighbours=1)", subset, target)
    assert tight.stop_reason == "too-few-correspondences" and tight.fitness == 0.0
    with pytest.raises(SpecError, match="normal_radius"):
        regpipe.create("registrar", f"{spec}(normal_radius=0.0)")


def test_gicp_source_normals_are_the_same_on_scipys_tree_where_the_kernels_are_not_built(monkeypatch):
    """own_normals searches a warm-kdtree of the source, or scipy's k-d tree without regpipe's compiled kernels:
    the same neighbourhoods (no ties in a random cloud), so the same normals."""
    import regpipe
    import regpipe.builtins.indexes.warm_kdtree as warm
    from regpipe.builtins.registrars.gicp import own_normals

    rng = np.random.default_rng(8)
    cloud = regpipe.PointCloud(np.c_[rng.uniform(0, 1, (3000, 2)), rng.normal(0, 1e-3, 3000)])
    compiled = own_normals(cloud, 20, 0.05, 10)
    monkeypatch.setattr(warm, "kernels", None)
    fallback = own_normals(cloud, 20, 0.05, 10)
    np.testing.assert_array_equal(compiled.valid, fallback.valid)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", compiled.vectors, fallback.vectors)), 1.0, atol=1e-12)
