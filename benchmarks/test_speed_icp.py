"""One point-to-point ICP iteration, per cloud: regpipe's ``icp`` beside Open3D's and small_gicp's.

The source is the target moved by 15 degrees / 2% of its diagonal, the correspondence bound 10% of the diagonal for
all three, one iteration by each library's own count (regpipe and Open3D search before and after their one update,
to score it).  Groups (CLOUD as in conftest.py):

- ``icp-iteration CLOUD``: build the target's tree, then one iteration; a fresh tree every round.  Open3D's
  ``registration_icp`` always builds its own KDTreeFlann, so this is the group where all three stand side by side.
- ``icp-iteration-prebuilt CLOUD``: the iteration alone, on a tree built beforehand (regpipe's index, small_gicp's
  KdTree).  Open3D cannot take a prebuilt tree, so it is absent here.
"""

from __future__ import annotations

import numpy as np
import pytest

import regpipe

PREBUILT = pytest.mark.parametrize("prebuilt", [False, True], ids=["with-build", "prebuilt"])


def group(case, prebuilt: bool) -> str:
    return f"icp-iteration{'-prebuilt' if prebuilt else ''} {case.name}"


def one_iteration_icp(case):
    return regpipe.create(
        "registrar",
        f"icp(max_iterations=1, max_correspondence_distance={case.max_distance!r}, "
        "relative_rmse=0.0, relative_fitness=0.0, min_motion_rel=0.0)",
    )


@PREBUILT
@pytest.mark.parametrize("spec", ["kdtree", "warm-kdtree"])
def test_icp_regpipe(case, spec, prebuilt, built_index, benchmark, measure, measure_fresh):
    benchmark.group = group(case, prebuilt)
    icp, start = one_iteration_icp(case), regpipe.RigidTransform.identity()
    if prebuilt:
        result = measure(icp.register, case.source, case.target, start, built_index(case, spec))
    else:
        index = regpipe.create("index", spec)  # each build returns a new built index
        result = measure_fresh(lambda: icp.register(case.source, case.target, start, index.build(case.target.points)))
    assert result.iterations == 1


def test_icp_open3d(case, o3d, benchmark, measure_fresh):
    benchmark.group = group(case, False)
    registration = o3d.pipelines.registration
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(case.source.points)))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(case.target.points)))
    estimation = registration.TransformationEstimationPointToPoint()
    criteria = registration.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0, max_iteration=1)
    result = measure_fresh(
        lambda: registration.registration_icp(source, target, case.max_distance, np.eye(4), estimation, criteria)
    )
    assert result.fitness > 0.5


@PREBUILT
def test_icp_small_gicp(case, sg, threads, prebuilt, benchmark, measure, measure_fresh):
    benchmark.group = group(case, prebuilt)
    source, target = sg.PointCloud(case.source.points), sg.PointCloud(case.target.points)

    def align(tree):
        return sg.align(
            target, source, tree, init_T_target_source=np.eye(4), registration_type="ICP",
            max_correspondence_distance=case.max_distance, num_threads=threads, max_iterations=1,
        )

    if prebuilt:
        result = measure(align, sg.KdTree(target, threads))
    else:
        result = measure_fresh(lambda: align(sg.KdTree(target, threads)))
    assert result.iterations == 0  # the 0-based index of its last iteration
