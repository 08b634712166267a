"""small_gicp's voxel grid as a regpipe sampler."""

from __future__ import annotations

import attrs
import numpy as np
import small_gicp
from regpipe import InputError, PointCloud
from regpipe.kit import positive

from regpipe_small_gicp._threads import resolve, threads_field


@attrs.frozen
class SmallGICPVoxelSampler:
    """small_gicp's voxelgrid_sampling: one point per occupied voxel, at the centroid of its points.

    Normals are dropped.  With more than one thread small_gicp collects the
    voxels in parallel and may return slightly more points from run to run
    (its documentation says up to 10%), so the default is one thread, which
    keeps the sampler's output repeatable.  Voxel coordinates must fit in
    21 bits: a cloud with points 2^20 voxels or more from the origin is
    refused (small_gicp would drop those points with a warning each).
    """

    size: float = attrs.field(validator=positive, metadata={"doc": "voxel edge length"})
    num_threads: int | None = threads_field("threads (None: all cores; more than 1 is not repeatable)", default=1)

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud.require(1, "small-gicp-voxel sampling")
        reach = float(np.abs(cloud.points).max()) / self.size
        if reach >= 2**20:
            raise InputError(f"small-gicp-voxel: points lie up to {reach:.3g} voxels of size {self.size:g} from the "
                             "origin; small_gicp's voxel coordinates reach 2^20 (1,048,576): use a larger size")
        out = small_gicp.voxelgrid_sampling(cloud.points, self.size, resolve(self.num_threads))
        return PointCloud(out.points()[:, :3])
