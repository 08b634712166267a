"""The regpipe plugin of regpipe-open3d.

Declaring the components does not import Open3D (seconds of start-up for every
regpipe command); regpipe_check loads its native library (what fails on a new
machine: a tenth of the import's time), before the first component is built and
when `regpipe plugins` lists plugins. The components import Open3D when first used.
"""

from __future__ import annotations

from regpipe import Component, hookimpl

from regpipe_open3d._library import check
from regpipe_open3d.coarse import Open3DFGR, Open3DFPFHRansac
from regpipe_open3d.indexes import Open3DKDTreeIndex
from regpipe_open3d.registrars import Open3DGeneralizedICP, Open3DPointToPlaneICP, Open3DPointToPointICP
from regpipe_open3d.samplers import Open3DFarthestSampler, Open3DRandomSampler, Open3DVoxelSampler


@hookimpl
def regpipe_components():
    return [
        Component("registrar", "open3d-icp", Open3DPointToPointICP),
        Component("registrar", "open3d-icp-plane", Open3DPointToPlaneICP),
        Component("registrar", "open3d-gicp", Open3DGeneralizedICP),
        Component("registrar", "open3d-fpfh-ransac", Open3DFPFHRansac),
        Component("registrar", "open3d-fgr", Open3DFGR),
        Component("sampler", "open3d-voxel", Open3DVoxelSampler),
        Component("sampler", "open3d-random", Open3DRandomSampler),
        Component("sampler", "open3d-farthest", Open3DFarthestSampler),
        Component("index", "open3d-kdtree", Open3DKDTreeIndex),
    ]


@hookimpl
def regpipe_check():
    check()
