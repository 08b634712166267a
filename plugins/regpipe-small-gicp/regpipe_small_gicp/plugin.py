"""The regpipe plugin of regpipe-small-gicp: importing it imports small_gicp."""

from __future__ import annotations

from regpipe import Component, hookimpl

from regpipe_small_gicp.indexes import SmallGICPKDTreeIndex
from regpipe_small_gicp.registrars import (
    SmallGICPGeneralizedICP,
    SmallGICPPointToPlaneICP,
    SmallGICPPointToPointICP,
    SmallGICPVoxelizedGICP,
)
from regpipe_small_gicp.samplers import SmallGICPVoxelSampler


@hookimpl
def regpipe_components():
    return [
        Component("registrar", "small-gicp-icp", SmallGICPPointToPointICP),
        Component("registrar", "small-gicp-plane", SmallGICPPointToPlaneICP),
        Component("registrar", "small-gicp-gicp", SmallGICPGeneralizedICP),
        Component("registrar", "small-gicp-vgicp", SmallGICPVoxelizedGICP),
        Component("sampler", "small-gicp-voxel", SmallGICPVoxelSampler),
        Component("index", "small-gicp-kdtree", SmallGICPKDTreeIndex),
    ]
