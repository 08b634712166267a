"""Samplers on the bundled Bunny mesh (35,947 points): Lloyd resampling; voxel thinning beside Open3D and small_gicp.

Groups:

- ``lloyd-iteration bunny-36k``: ``lloyd(n=10000)`` stopped after one iteration, and after two: the first includes
  the fixed costs (density samples on the triangles, farthest-point initial sites), the difference between the two
  is what one more iteration costs.  Neither Open3D nor small_gicp has a Lloyd (CVT) resampling to stand beside it.
- ``voxel-sampling bunny-36k``: regpipe's ``voxel`` beside Open3D's ``voxel_down_sample`` and small_gicp's
  ``voxelgrid_sampling``, all three averaging the points of each voxel, edge 0.002 (about 15,900 points out).
"""

from __future__ import annotations

import numpy as np
import pytest

import regpipe

LLOYD_POINTS = 10_000
VOXEL_EDGE = 0.002


@pytest.fixture(scope="module")
def bunny() -> regpipe.PointCloud:
    return regpipe.datasets.load("stanford-bunny")


@pytest.mark.parametrize("iterations", [1, 2], ids=["1-iteration", "2-iterations"])
def test_lloyd(bunny, iterations, benchmark, measure):
    benchmark.group = "lloyd-iteration bunny-36k"
    sampler = regpipe.create("sampler", f"lloyd(n={LLOYD_POINTS}, iterations={iterations}, seed=0)")
    result = measure(sampler.sample, bunny, np.random.default_rng(0))
    assert len(result) == LLOYD_POINTS


def test_voxel_regpipe(bunny, benchmark, measure):
    benchmark.group = "voxel-sampling bunny-36k"
    sampler = regpipe.create("sampler", f"voxel(size={VOXEL_EDGE})")
    measure(sampler.sample, bunny, np.random.default_rng(0))


def test_voxel_open3d(bunny, o3d, benchmark, measure):
    benchmark.group = "voxel-sampling bunny-36k"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(bunny.points)))
    measure(cloud.voxel_down_sample, VOXEL_EDGE)


def test_voxel_small_gicp(bunny, sg, threads, benchmark, measure):
    benchmark.group = "voxel-sampling bunny-36k"
    measure(sg.voxelgrid_sampling, bunny.points, VOXEL_EDGE, threads)
