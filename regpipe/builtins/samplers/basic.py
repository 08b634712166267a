"""Built-in samplers: identity, random and voxel."""

from __future__ import annotations

import math

import attrs
import numpy as np

from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.errors import InputError
from regpipe.hookspecs import hookimpl
from regpipe.kit.validators import at_least_one, open_unit_interval, point_count, positive, seed_value


@attrs.frozen
class IdentitySampler:
    """Keep every point (faces included)."""

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        return attrs.evolve(cloud)  # a new cloud, as every sampler returns; its read-only arrays are shared, not copied


@attrs.frozen
class RandomSampler:
    """Uniformly random subset without replacement, of n points or a ratio of them."""

    n: int | None = attrs.field(default=None, validator=at_least_one, metadata={"doc": "points to keep"})
    ratio: float | None = attrs.field(
        default=None, validator=open_unit_interval, metadata={"doc": "fraction of points to keep"}
    )
    seed: int | None = attrs.field(
        default=None, validator=seed_value, metadata={"doc": "own seed; default: the generator the pipeline passes"}
    )

    def __attrs_post_init__(self) -> None:
        if (self.n is None) == (self.ratio is None):
            raise ValueError("give exactly one of 'n' and 'ratio'")

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud.require(1, "random sampling")
        count = self.n if self.n is not None else max(1, round(self.ratio * len(cloud)))
        if count >= len(cloud):
            return cloud.select(np.arange(len(cloud)))
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        chosen = np.sort(rng.choice(len(cloud), size=count, replace=False))
        return cloud.select(chosen)


@attrs.frozen
class VoxelSampler:
    """One point per occupied voxel, at the centroid of the points inside it.

    The grid starts half a voxel below the cloud's minimum corner, as Open3D's
    voxel_down_sample does, so both give the same voxels.  Normals, when
    present, are averaged per voxel and renormalised.

    Give the voxel edge (``size``) or about how many points to keep
    (``points``): the edge is then searched for, by the occupied-voxel count,
    to within ``POINTS_TOLERANCE`` of it (an edge that keeps fewer points than
    asked when the count cannot be met closer, as voxels are whole).
    """

    size: float | None = attrs.field(default=None, validator=positive, metadata={"doc": "voxel edge length"})
    points: int | None = attrs.field(default=None, validator=point_count, metadata={
        "doc": "about how many points to keep, when size is None: the edge is chosen from the cloud"})

    def __attrs_post_init__(self) -> None:
        if (self.size is None) == (self.points is None):
            raise ValueError("give exactly one of 'size' and 'points'")

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud.require(1, "voxel sampling")
        points = cloud.points
        size = self.size if self.size is not None else edge_for(points, self.points)
        if size is None:  # as many points asked for as there are: every voxel holds one
            return cloud.select(np.arange(len(cloud)))
        voxel, counts = _voxels(points, size)
        centroids = _sum_by(voxel, points, len(counts)) / counts[:, None]
        normals = None
        if cloud.normals is not None:
            sums = _sum_by(voxel, cloud.normals, len(counts))
            length = np.linalg.norm(sums, axis=1, keepdims=True)
            normals = np.divide(sums, length, out=np.zeros_like(sums), where=length > 0)
        return PointCloud(centroids, normals=normals)


#: How close to the asked-for count ``voxel(points=N)`` keeps (relative).
POINTS_TOLERANCE = 0.02


def _voxels(points: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Each point's voxel number and each voxel's point count, for edge ``size``."""
    origin = points.min(axis=0) - 0.5 * size
    # Judge the grid in floating point first: a cast of too many cells to int64 would silently wrap.
    with np.errstate(over="ignore"):
        cells_per_axis = np.ptp(points, axis=0) / size + 2.0  # + the half-voxel margin and the floor
        too_many = float(np.prod(cells_per_axis)) >= 2.0**62  # inf on overflow: also too many
    if too_many:
        raise InputError(f"voxel size {size} is too small for a cloud of extent {np.ptp(points, axis=0)}")
    cells = np.floor((points - origin) / size).astype(np.int64)
    extent = cells.max(axis=0) + 1
    keys = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    _, voxel, counts = np.unique(keys, return_inverse=True, return_counts=True)
    return voxel, counts


def edge_for(points: np.ndarray, wanted: int, steps: int = 30) -> float | None:
    """A voxel edge that keeps about ``wanted`` of ``points`` (None: keep them all, there are no more).

    Bisection on the edge's logarithm between one that keeps every distinct point and the cloud's extent
    (one voxel), stopping within POINTS_TOLERANCE; of the edges tried, the one nearest the count without
    exceeding it by more than the tolerance.
    """
    if wanted >= len(points):
        return None
    extent = float(np.max(np.ptp(points, axis=0)))
    if not extent > 0.0:  # one place: one voxel
        return 1.0
    low, high = extent * 1e-6, extent * 2.0  # high keeps one point; low (nearly) every one
    best, best_miss = high, math.inf
    for _ in range(steps):
        size = math.sqrt(low * high)
        _, counts = _voxels(points, size)
        kept = len(counts)
        miss = abs(kept - wanted) / wanted
        if kept <= wanted * (1 + POINTS_TOLERANCE) and miss < best_miss:
            best, best_miss = size, miss
        if miss <= POINTS_TOLERANCE:
            break
        low, high = (size, high) if kept > wanted else (low, size)
    return best


def _sum_by(groups: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    return np.stack([np.bincount(groups, weights=values[:, j], minlength=count) for j in range(3)], axis=1)


@hookimpl
def regpipe_components():
    return [
        Component("sampler", "identity", IdentitySampler),
        Component("sampler", "random", RandomSampler),
        Component("sampler", "voxel", VoxelSampler),
    ]
