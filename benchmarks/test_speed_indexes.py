"""Neighbour indexes: build, and exact 1-NN of every point of a moved copy, per cloud.

Groups (CLOUD: bunny-6k, bunny-36k, dragon-438k; see conftest.py):

- ``index-build CLOUD``: regpipe's ``kdtree``, ``warm-kdtree`` and ``delaunay`` beside Open3D's KDTreeFlann (the
  tree ``registration_icp`` builds) and its batch search index (``core.nns``, nanoflann), and small_gicp's KdTree.
  Every round builds a fresh object.
- ``index-query CLOUD``: the same trees answering every query point, with the bound ``max_distance``; regpipe's
  hinted indexes also with the previous iteration's answers as hints (``+hint``).  Every entry returns the same
  thing: distances and int64 rows, inf / -1 beyond the bound.
- ``brute-pass CLOUD``: regpipe's ``brute`` index answering every query point (Bunny sizes; neither library has a
  brute-force search).
- ``index-knn CLOUD``: the KNN = 20 nearest neighbours of every target point (what normals estimation asks),
  unbounded: regpipe's ``query_knn`` on each index (``brute`` at Bunny sizes, ``delaunay`` where it builds in
  seconds) beside Open3D's batch search (``core.nns`` knn_search) and small_gicp's ``batch_knn_search``.  Every
  entry returns M x KNN distances and int64 rows.
"""

from __future__ import annotations

import numpy as np
import pytest

import regpipe

DELAUNAY_MAX_POINTS = 100_000  # Qhull takes 20 s or more on the Dragon; the Bunny builds in 1-2 s
BRUTE_MAX_POINTS = 50_000  # a full pass on the Dragon is 1.9e11 pairs, about 25 s
KNN = 20  # neighbours per point in the k-NN group, as normals estimation asks


def skip_slow_build(case, spec: str) -> None:
    if spec == "delaunay" and case.n > DELAUNAY_MAX_POINTS:
        pytest.skip(f"delaunay: Qhull's build takes more than 10 s on {case.n:,} points")


@pytest.mark.parametrize("spec", ["kdtree", "warm-kdtree", "delaunay"])
def test_build_regpipe(case, spec, benchmark, measure_fresh):
    skip_slow_build(case, spec)
    benchmark.group = f"index-build {case.name}"
    index = regpipe.create("index", spec)  # its build returns a new built index and leaves it as it was
    measure_fresh(lambda: index.build(case.target.points))


def test_build_open3d_kdtreeflann(case, o3d, benchmark, measure_fresh):
    benchmark.group = f"index-build {case.name}"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(case.target.points)))
    measure_fresh(lambda: o3d.geometry.KDTreeFlann(cloud))


def test_build_open3d_nns(case, o3d, benchmark, measure_fresh):
    benchmark.group = f"index-build {case.name}"
    points = o3d.core.Tensor(np.array(case.target.points))

    def build():
        search = o3d.core.nns.NearestNeighborSearch(points)
        assert search.knn_index()
        return search

    measure_fresh(build)


def test_build_small_gicp(case, sg, threads, benchmark, measure_fresh):
    benchmark.group = f"index-build {case.name}"
    measure_fresh(lambda: sg.KdTree(case.target.points, threads))


@pytest.mark.parametrize(
    "spec, hinted",
    [("kdtree", False), ("warm-kdtree", False), ("warm-kdtree", True), ("delaunay", False), ("delaunay", True)],
    ids=["kdtree", "warm-kdtree", "warm-kdtree+hint", "delaunay", "delaunay+hint"],
)
def test_query_regpipe(case, spec, hinted, built_index, benchmark, measure):
    skip_slow_build(case, spec)
    benchmark.group = f"index-query {case.name}"
    index = built_index(case, spec)
    measure(index.query, case.later, case.max_distance, hint=case.hint if hinted else None)


# Open3D's KDTreeFlann answers one point per Python call (search_knn_vector_3d), which measures the bindings more
# than the tree, so the query group has Open3D's batch search instead: core.nns.NearestNeighborSearch.knn_search
# (nanoflann, all cores).  Its hybrid_search would apply the bound itself, but it gathers every neighbour within the
# radius first (seconds on the Bunny at 10% of the diagonal), so the bound is applied afterwards, as for small_gicp.
def test_query_open3d_nns(case, o3d, nn_answer, benchmark, measure):
    benchmark.group = f"index-query {case.name}"
    search = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.array(case.target.points)))
    assert search.knn_index()

    def query(points):
        indices, squared = search.knn_search(o3d.core.Tensor.from_numpy(points), 1)
        return nn_answer(indices.numpy(), squared.numpy(), case.max_distance)

    measure(query, case.later)


def test_query_small_gicp(case, sg, threads, nn_answer, benchmark, measure):
    benchmark.group = f"index-query {case.name}"
    tree = sg.KdTree(case.target.points, threads)

    def query(points):
        indices, squared = tree.batch_knn_search(points, 1, threads)
        return nn_answer(indices, squared, case.max_distance)

    measure(query, case.later)


def test_brute_pass(case, built_index, benchmark, measure):
    if case.n > BRUTE_MAX_POINTS:
        pytest.skip(f"brute: a full pass on {case.n:,} points takes tens of seconds (benchmarks/indexes.py times it)")
    benchmark.group = f"brute-pass {case.name}"
    measure(built_index(case, "brute").query, case.later, case.max_distance)


@pytest.mark.parametrize("spec", ["kdtree", "warm-kdtree", "delaunay", "brute"])
def test_knn_regpipe(case, spec, built_index, benchmark, measure):
    skip_slow_build(case, spec)
    if spec == "brute" and case.n > BRUTE_MAX_POINTS:
        pytest.skip(f"brute: a k-NN pass on {case.n:,} points takes tens of seconds")
    benchmark.group = f"index-knn {case.name}"
    measure(built_index(case, spec).query_knn, case.target.points, KNN)


def test_knn_open3d_nns(case, o3d, benchmark, measure):
    benchmark.group = f"index-knn {case.name}"
    points = np.array(case.target.points)
    search = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(points))
    assert search.knn_index()

    def query(points):
        indices, squared = search.knn_search(o3d.core.Tensor.from_numpy(points), KNN)
        return np.sqrt(squared.numpy()), indices.numpy().astype(np.int64)

    measure(query, points)


def test_knn_small_gicp(case, sg, threads, benchmark, measure):
    benchmark.group = f"index-knn {case.name}"
    tree = sg.KdTree(case.target.points, threads)

    def query(points):
        indices, squared = tree.batch_knn_search(points, KNN, threads)
        return np.sqrt(squared), indices.view(np.int64)

    measure(query, case.target.points)
