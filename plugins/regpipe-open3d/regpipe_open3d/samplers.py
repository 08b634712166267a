"""Open3D's down-sampling filters as regpipe samplers: voxel, random and farthest-point."""

from __future__ import annotations

import attrs
import numpy as np
from regpipe import InputError, PointCloud
from regpipe.kit import at_least_one, open_unit_interval, positive

from regpipe_open3d._clouds import from_open3d, to_open3d
from regpipe_open3d._library import o3d

class _CountOrRatio:
    """Samplers that keep n points or a ratio of them (exactly one given)."""

    def __attrs_post_init__(self) -> None:
        if (self.n is None) == (self.ratio is None):
            raise ValueError("give exactly one of 'n' and 'ratio'")

    def _kept(self, cloud: PointCloud) -> int:
        return self.n if self.n is not None else max(1, round(self.ratio * len(cloud)))


@attrs.frozen
class Open3DVoxelSampler:
    """Open3D's voxel_down_sample: one point per occupied voxel, at the centroid (normals averaged)."""

    size: float = attrs.field(validator=positive, metadata={"doc": "voxel edge length"})

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud.require(1, "open3d-voxel sampling")
        cells = float(np.ptp(cloud.points, axis=0).max()) / self.size
        if cells > 2**31 - 1:  # Open3D counts voxels per axis in a C int and raises a bare RuntimeError beyond
            raise InputError(f"open3d-voxel: voxel size {self.size:g} is too small for a cloud of extent "
                             f"{np.ptp(cloud.points, axis=0).max():.6g} (more than 2^31 voxels along an axis)")
        out = to_open3d(cloud).voxel_down_sample(self.size)
        if out.has_normals():
            out.normalize_normals()
        return from_open3d(out)


@attrs.frozen
class Open3DRandomSampler(_CountOrRatio):
    """Open3D's random_down_sample: a uniformly random subset of n points or a ratio of them.

    Open3D draws from its own global generator; it is seeded from the
    generator the pipeline passes (or from ``seed``), so runs repeat.
    """

    n: int | None = attrs.field(default=None, validator=at_least_one, metadata={"doc": "points to keep"})
    ratio: float | None = attrs.field(
        default=None, validator=open_unit_interval, metadata={"doc": "fraction of points to keep"}
    )
    seed: int | None = attrs.field(
        default=None,
        validator=attrs.validators.optional(attrs.validators.ge(0)),
        metadata={"doc": "own seed; default: the generator the pipeline passes"},
    )

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud.require(1, "open3d-random sampling")
        count = self._kept(cloud)
        if count >= len(cloud):
            return cloud.select(np.arange(len(cloud)))
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        o3d().utility.random.seed(int(rng.integers(2**31 - 1)))
        # Open3D keeps int(ratio * N) points; the half point guards against rounding down.
        return from_open3d(to_open3d(cloud).random_down_sample((count + 0.5) / len(cloud)))


@attrs.frozen
class Open3DFarthestSampler(_CountOrRatio):
    """Open3D's farthest_point_down_sample: each next point is the one farthest from those kept."""

    n: int | None = attrs.field(default=None, validator=at_least_one, metadata={"doc": "points to keep"})
    ratio: float | None = attrs.field(
        default=None, validator=open_unit_interval, metadata={"doc": "fraction of points to keep"}
    )
    start_index: int | None = attrs.field(
        default=None,
        validator=attrs.validators.optional(attrs.validators.ge(0)),
        metadata={"doc": "row of the first point kept (None: drawn from the generator)"},
    )

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud.require(1, "open3d-farthest sampling")
        count = self._kept(cloud)
        if count >= len(cloud):
            return cloud.select(np.arange(len(cloud)))
        start = int(rng.integers(len(cloud))) if self.start_index is None else self.start_index
        if start >= len(cloud):
            raise InputError(f"open3d-farthest: start_index {start} is out of range for a cloud of {len(cloud)} points")
        return from_open3d(to_open3d(cloud).farthest_point_down_sample(count, start))
